"""The blow-up guard: a run whose state goes non-finite or absurdly fast stops at the last good frame.

Once per frame, after the frame's kernels and before anything of the frame is written, one
kernel (``kernels/health.py``) folds the live water and foam particles into four numbers: the
largest water and foam speeds and a non-finite flag for each (NaN or infinite position or
velocity, or water acceleration: the quantity the cache stores for a foam re-run). They come back with the frame's statistics. The run stops (:class:`BlowUp`, exit code
3 on the command line) when a flag is set or a speed exceeds the **speed bound**

    ``SPEED_FACTOR * max(L * fps, MAX_SUBSTEPS * cfl * dx / step_dt, emitter speeds, solid speeds, sqrt(2 |g| L))``

with ``L`` the domain's diagonal (m): the speed of crossing the whole domain in one frame, the
fastest water the substep cap still resolves, the fastest emitter, the fastest point of a
solid's bounding box over the scene's frames, and the speed of a fall from the domain's height.
Water driven faster than ten times the largest of these is not a result but a blow-up (a force
field far too strong, a solver diverging). Force fields are left out of the bound on purpose:
one that drives water past the substep cap is the blow-up this guard is for.

A frame whose every step ran at the substep cap (``MAX_SUBSTEPS``: the CFL limit is no longer
met) is reported once per run with a ``RuntimeWarning``.
"""
from __future__ import annotations

import math
import warnings

import numpy as np

from .kernels import health as health_kernels
from .sim.solver import MAX_SUBSTEPS
from .statistics import Health

SPEED_FACTOR = 10.0
QUANTITIES = {"water": "positions, velocities or accelerations", "foam": "positions or velocities"}
"""What the non-finite flag of each particle set covers."""


class BlowUp(RuntimeError):
    """The state of ``frame`` is non-finite or beyond the speed bound; ``quantity`` names what."""

    def __init__(self, frame: int, quantity: str, message: str):
        super().__init__(message)
        self.frame = frame
        self.quantity = quantity


def speed_bound(scene, solver, frame_dt: float, step_dt: float) -> tuple[float, dict[str, float]]:
    """The speed bound (m/s) of the module docstring and the terms it is the largest of."""
    grid = solver.grid
    diag = float(np.linalg.norm(np.asarray(grid.upper) - np.asarray(grid.lower)))
    g = float(np.linalg.norm(solver.gravity))
    terms = {
        "domain_per_frame": diag / frame_dt,
        "substep_cap": MAX_SUBSTEPS * float(scene.time.cfl) * grid.dx / step_dt,
        "emitters": max((float(np.linalg.norm(e.velocity)) for e in scene.emitters), default=0.0),
        "solids": _solid_speed(solver.solids, scene.time.frames, frame_dt),
        "fall": math.sqrt(2.0 * g * diag),
    }
    return SPEED_FACTOR * max(terms.values()), terms


def _solid_speed(solids, frames: int, frame_dt: float, samples: int = 1000) -> float:
    """Largest rigid speed of a solid's bounding-box corners at the frame times (at most
    ``samples`` of them, evenly spread; rigid velocity is affine in the point, so its largest norm
    over the box is at a corner)."""
    best = 0.0
    times = np.unique(np.linspace(0, frames, min(frames, samples) + 1).round()) * frame_dt
    for i in range(solids.count):
        points = np.asarray(solids.mesh(i)[0], np.float64)
        lo, hi = points.min(axis=0), points.max(axis=0)
        corners = np.array([[(lo, hi)[b >> k & 1][k] for k in range(3)] for b in range(8)])
        motion = solids.motions[i]
        for t in times:
            t = float(t)
            m = motion.matrix(t)
            for c in corners @ m[:3, :3].T + m[:3, 3]:
                best = max(best, float(np.linalg.norm(motion.velocity_at(t, c))))
    return best


class BlowUpGuard:
    """Measures (:meth:`measure`, device only) and checks (:meth:`check`) each frame's health."""

    def __init__(self, scene, solver, foam, frame_dt: float, step_dt: float, accelerations=None):
        """``accelerations``: the water's (capacity,) vec3 accelerations (``FoamWater``), checked
        for non-finite values with the water's positions and velocities; None: not checked."""
        self.solver = solver
        self.foam = foam
        self.accelerations = accelerations
        self.bound, self.terms = speed_bound(scene, solver, frame_dt, step_dt)
        self.readback = solver.readback
        self.health = self.readback.zeros(4, float)
        self._cap_reported = False

    def measure(self) -> None:
        """Queues the health reduction of the current state (no readback)."""
        self.health.zero_()
        w = self.solver.water
        health_kernels.particle_health(w.particle_x, w.particle_v, w.particle_count, 0, self.health)
        if self.accelerations is not None:
            health_kernels.nonfinite_flag(self.accelerations, w.particle_count, 1, self.health)
        if self.foam is not None:
            f = self.foam.foam
            health_kernels.particle_health(f.foam_x, f.foam_v, f.foam_count, 2, self.health)
        self.readback.mark()

    def read(self) -> Health:
        """The measured health, from the frame's one readback copy (``solver.readback``) when it
        was taken after :meth:`measure`; otherwise one copy now (a synchronisation point)."""
        self.readback.fetch()
        return Health.from_host(self.readback.host(self.health))

    def check(self, record: dict) -> None:
        """Raises :class:`BlowUp` for a frame ``record`` (with :meth:`read`'s keys) that blew up;
        warns once when a frame sat at the substep cap for all its steps."""
        frame = int(record["frame"])
        for kind in ("water", "foam"):
            if record.get(f"{kind}_nonfinite"):
                raise BlowUp(frame, f"{kind} state",
                             f"frame {frame}: the {kind} particles' {QUANTITIES[kind]} are not finite "
                             "(NaN or infinite); the run stopped, the cache ends at the frame before")
            speed = record.get(f"max_{kind}_speed", 0.0)
            if speed > self.bound:
                top = max(self.terms, key=self.terms.get)
                raise BlowUp(frame, f"{kind} speed",
                             f"frame {frame}: {kind} speed {speed:.3g} m/s exceeds the blow-up bound "
                             f"{self.bound:.3g} m/s ({SPEED_FACTOR:g} x {top} {self.terms[top]:.3g} m/s); "
                             "the run stopped, the cache ends at the frame before")
        substeps = record.get("substeps") or []
        if substeps and min(substeps) >= MAX_SUBSTEPS and not self._cap_reported:
            self._cap_reported = True
            warnings.warn(f"frame {frame}: every step ran at the substep cap ({MAX_SUBSTEPS} substeps): the water "
                          f"is faster than time.cfl allows (largest speed {record.get('max_water_speed', 0):.3g} m/s); "
                          "lower time.dt or check forces and emitters (reported once)", RuntimeWarning, stacklevel=2)
