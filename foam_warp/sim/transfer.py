"""Particle-to-grid transfer of the water: the scatter on the CPU, sort and gather on CUDA.

``kernels/p2g.py`` describes both. The CPU keeps the serial atomic scatter: it is deterministic
there and the gather's re-reading of neighbour cells would cost the one-thread CPU kernels several
times the scatter. On CUDA the sort (histogram, scan, radix sort, copy in cell order) and the
atomic-free gather run every substep, so a shuffled particle order costs the same as a sorted
one except for the sort's copy. Both give the same face velocities up to float rounding.
"""
from __future__ import annotations

from ..kernels import p2g
from .grid import Grid
from .state import GridState, TransferState, WaterState

METHODS = ("scatter", "gather")


def default_method(device) -> str:
    return "gather" if device.is_cuda else "scatter"


def particles_to_grid(grid: Grid, water: WaterState, fields: GridState, scratch: TransferState, apic: bool,
                      method: str | None = None) -> None:
    """P2G of the live particles onto ``fields.face_*`` (and the copy in ``scratch.face_*_old``).

    ``method`` "scatter" or "gather"; None picks by device (``default_method``)."""
    w, f, s = water, fields, scratch
    method = default_method(w.particle_x.device) if method is None else method
    if method == "scatter":
        p2g.p2g_scatter(
            w.particle_x, w.particle_v, w.particle_affine, w.particle_count, grid.lower, grid.dx, apic,
            f.face_u, f.face_v, f.face_w, s.face_u_weight, s.face_v_weight, s.face_w_weight,
            s.face_u_old, s.face_v_old, s.face_w_old,
        )
    elif method == "gather":
        p2g.sort_by_cell(
            w.particle_x, w.particle_v, w.particle_affine, w.particle_count, grid.lower, grid.dx, grid.shape, apic,
            s.sort_key, s.sort_index, s.cell_count, s.cell_start, s.sorted_x, s.sorted_v, s.sorted_affine,
        )
        p2g.p2g_gather(
            s.sorted_x, s.sorted_v, s.sorted_affine, s.cell_start, grid.shape, grid.lower, grid.dx, apic,
            f.face_u, f.face_v, f.face_w, s.face_u_old, s.face_v_old, s.face_w_old,
        )
    else:
        raise ValueError(f"P2G method must be one of {METHODS}, got {method!r}")
