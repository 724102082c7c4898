"""A frame's statistics as typed structures with named fields (docs/design.md#graphs-and-readbacks).

The water's counters, the blow-up guard's health and the foam's counters come back in the frame's
one readback copy (foam_warp/sim/readback.py), each packed by its kernel in the order its layout
declares (``kernels/frame_stats.py``: ``HEADER_KEYS``; ``kernels/foam_advect.py``:
``STATS_KEYS``), and are unpacked here by name. ``FrameStats`` puts a frame together and gives
the record ``frames.jsonl`` holds (``record``; docs/design.md#run-records). Each structure also
reads as a mapping of its fields, so code that indexes a record by key reads it unchanged.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass


class _Fields(Mapping):
    """The mapping view of a dataclass: its fields by name (equal to a dict of the same items)."""

    def __getitem__(self, key: str):
        if key not in self._keys():
            raise KeyError(key)
        return getattr(self, key)

    def __iter__(self):
        return iter(self._keys())

    def __len__(self) -> int:
        return len(self._keys())

    def _keys(self) -> tuple[str, ...]:
        return tuple(f.name for f in dataclasses.fields(self))


@dataclass(frozen=True, eq=False)
class WaterStats(_Fields):
    """The water step's statistics since the last readback (``FlipSolver.frame_stats``)."""

    time: float                       # the solver's host clock, s
    particle_count: int
    capacity: int
    substeps: list[int]               # per step
    pressure_iterations: list[int]    # per solve
    pressure_residuals: list[float]   # per solve, relative residual
    failed_solves: int                # solves that missed the tolerance
    emitted: int                      # emitter totals since the start
    dropped: int                      # particles refused at capacity, since the start


@dataclass(frozen=True, eq=False)
class Health(_Fields):
    """The blow-up guard's measures of a frame (``BlowUpGuard.read``; kernels/health.py)."""

    max_water_speed: float            # m/s
    water_nonfinite: bool
    max_foam_speed: float             # m/s
    foam_nonfinite: bool

    @classmethod
    def from_host(cls, h) -> "Health":
        return cls(float(h[0]), bool(h[1] > 0), float(h[2]), bool(h[3] > 0))


@dataclass(frozen=True, eq=False)
class FoamStats(_Fields):
    """The foam's counters of a frame (``FoamSystem.frame_stats``; ``foam_advect.STATS_KEYS``)."""

    foam_count: int
    foam_triangles: int
    foam_requested: int               # of the last emission
    foam_emitted: int                 # of the last emission
    foam_dropped_total: int
    foam_emitted_total: int
    foam_expired_total: int
    foam_spray: int
    foam_surface: int
    foam_bubble: int

    @classmethod
    def from_host(cls, keys, values) -> "FoamStats":
        stats = dict(zip(keys, (int(v) for v in values)))
        return cls(**stats)


@dataclass(frozen=True, eq=False)
class FrameStats(_Fields):
    """One frame: its clock and timings, and the water's, the guard's and the foam's statistics."""

    frame: int
    time: float                       # s
    wall_ms: float
    ms_per_step: float
    flip_ms_per_step: float           # the water step alone (steps 1-4)
    water: WaterStats
    health: Health
    foam: FoamStats | None

    def record(self) -> dict:
        """The frame's record, as ``frames.jsonl`` holds it."""
        w = self.water
        out = {"frame": self.frame, "time": self.time, "wall_ms": self.wall_ms, "ms_per_step": self.ms_per_step,
               "flip_ms_per_step": self.flip_ms_per_step, "particles": int(w.particle_count),
               "substeps": w.substeps, "pressure_iterations": [int(i) for i in w.pressure_iterations],
               "pressure_residuals": [float(r) for r in w.pressure_residuals],
               "pressure_failures": int(w.failed_solves), "emitted": int(w.emitted), "dropped": int(w.dropped),
               **dict(self.health)}
        if self.foam is not None:
            out["foam"] = dict(self.foam)
        return out
