"""The simulation grid: derived from ``domain`` of the scene file."""
from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Grid:
    """A MAC grid of ``shape = (nx, ny, nz)`` cells of edge ``dx`` (m) from ``lower`` (m).

    ``domain.resolution`` cells lie along the longest axis; the other axes get
    ``max(1, round(extent / dx))`` cells (at least 2 so trilinear stencils exist).
    The grid's ``upper`` is ``lower + dx * shape`` and may differ from the scene's by
    less than half a cell. See ``kernels/common.py`` for where faces sit.
    """

    lower: tuple[float, float, float]
    dx: float
    shape: tuple[int, int, int]

    @staticmethod
    def from_domain(lower, upper, resolution: int) -> "Grid":
        lo = np.asarray(lower, dtype=np.float64)
        ext = np.asarray(upper, dtype=np.float64) - lo
        dx = float(ext.max() / resolution)
        shape = tuple(int(max(2, round(e / dx))) for e in ext)
        return Grid(tuple(float(v) for v in lo), dx, shape)

    @property
    def upper(self) -> tuple[float, float, float]:
        return tuple(self.lower[a] + self.dx * self.shape[a] for a in range(3))

    @property
    def cell_count(self) -> int:
        nx, ny, nz = self.shape
        return nx * ny * nz

    @property
    def u_shape(self):
        nx, ny, nz = self.shape
        return (nx + 1, ny, nz)

    @property
    def v_shape(self):
        nx, ny, nz = self.shape
        return (nx, ny + 1, nz)

    @property
    def w_shape(self):
        nx, ny, nz = self.shape
        return (nx, ny, nz + 1)
