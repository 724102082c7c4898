"""The FLIP water solver: steps 1-4 of the paper's Algorithm 1 (docs/design.md#the-frame).

One step of ``dt`` runs ``n`` equal substeps, ``n = ceil(dt * max_speed / (cfl * dx))`` clamped to
[1, 64], decided on the device (``kernels/substeps.py``) from a device reduction of the particle
speeds. Each substep is a flat list of stages::

    emit -> P2G -> mark cells -> body forces -> solid faces -> pressure -> extrapolate
         -> solid faces -> G2P -> advect -> clock -> push out of solids

Everything a substep reads (its length ``substep_dt``, the clock ``sim_time``, the emitters'
state) lives in device arrays and the substeps run as a ``wp.capture_while`` loop on a device
counter, so on CUDA a whole step (plan, every substep, the caller's ``after`` work such as the
water accelerations the foam stage reads) is captured once as one CUDA graph (``GraphCache``) and replayed with one launch and
no host read. The CPU runs the same stages uncaptured, the loop reading its counter on the host.
"""
from __future__ import annotations

import math
import warnings
from pathlib import Path
from typing import Callable

import numpy as np
import warp as wp

from ..kernels import advect, frame_stats, g2p, substeps
from ..statistics import WaterStats
from ..workspace import Workspace
from .emitters import EmitterSet, seed_blocks
from .forces import BodyForces
from .graph import GraphCache
from .grid import Grid
from .pressure import PressureSolver
from .readback import Readback
from .solids import SolidSet
from .state import GridState, WaterState
from .transfer import extrapolate_faces, mark_cells, particles_to_grid

MAX_SUBSTEPS = 64
STEP_RECORD = 1024
"""Steps whose substep counts one frame's statistics can hold (the device record's size)."""


def water_capacity(scene, grid, solids, emitters) -> tuple[int, np.ndarray]:
    """The water's slots (the seeded particles plus ``EmitterSet.max_particles`` over the scene's
    duration) and the seeded positions ((n, 3) float32)."""
    fluid = scene.fluid
    seeded = np.asarray(seed_blocks(fluid.blocks, grid, fluid.particles_per_cell, scene.seed, solids), np.float32)
    return len(seeded) + int(emitters.max_particles(scene.duration())), seeded


class FlipSolver:
    """FLIP / PIC / APIC liquid on a MAC grid, built from a validated ``Scene``.

    Attributes: ``grid`` (Grid), ``water`` (WaterState), ``fields`` (GridState), ``workspace``
    (Workspace) and its ``scratch`` (TransferState), ``solids`` (SolidSet), ``emitters`` (EmitterSet), ``pressure``
    (PressureSolver), ``forces`` (BodyForces), ``time`` (host clock, s), ``step_clock`` ((1,)
    float64 device clock of the step, s, equal to ``time``), ``sim_time`` ((1,) float32 device
    clock of the substep, s), ``substep_dt`` ((1,) device array, s), ``substep_n`` ((1,) int32, the
    last step's substep count).

    ``capacity`` defaults to the seeded particles plus ``EmitterSet.max_particles`` over the
    scene's duration. ``scene_dir`` resolves relative mesh paths. With ``timing`` the stages run
    uncaptured and synchronised, each timed with ``wp.ScopedTimer`` into ``stage_times``
    (stage name -> list of ms, one entry per call).
    """

    def __init__(self, scene, device, capacity: int | None = None, scene_dir: Path | str = ".", timing: bool = False):
        self.scene = scene
        self.device = wp.get_device(device)
        self.grid = Grid.from_domain(scene.domain.lower, scene.domain.upper, scene.domain.resolution)
        fluid = scene.fluid
        self.transfer = fluid.transfer
        self.flip_ratio = float(fluid.flip_ratio)
        self.cfl = float(scene.time.cfl)
        self.gravity = tuple(float(g) for g in fluid.gravity)

        self.solids = SolidSet(scene.solids, self.grid, self.device, scene_dir)
        self.emitters = EmitterSet(scene.emitters, self.grid, fluid.particles_per_cell, scene.seed, self.device)
        default_capacity, seeded = water_capacity(scene, self.grid, self.solids, self.emitters)
        n = len(seeded)
        if capacity is None:
            capacity = default_capacity
        if capacity < n:
            raise ValueError(f"capacity {capacity} is below the {n} seeded particles")

        self.water = WaterState.allocate(capacity, self.device)
        if n:
            x = np.zeros((capacity, 3), np.float32)
            x[:n] = seeded
            ids = np.zeros(capacity, np.int64)
            ids[:n] = np.arange(n)
            self.water.particle_x.assign(x)
            self.water.particle_id.assign(ids)
        self.water.particle_count.fill_(n)
        self.water.next_id.fill_(n)
        self.fields = GridState.allocate(self.grid, self.device)
        self.workspace = Workspace.allocate(self.grid, capacity, self.device)
        """The scratch this solver shares with the foam's field rebuild (foam_warp/workspace.py)."""
        self.scratch = self.workspace.transfer
        self.pressure = PressureSolver(self.grid, scene.pressure, self.device)
        self.forces = BodyForces(fluid.gravity, scene.forces, self.grid, self.device)

        d = self.device
        self.step_clock = wp.zeros(1, dtype=wp.float64, device=d)
        self._time = 0.0
        self.sim_time = wp.zeros(1, dtype=float, device=d)
        self.substep_dt = wp.zeros(1, dtype=float, device=d)
        self.substep_n = wp.zeros(1, dtype=wp.int32, device=d)
        self._substeps_left = wp.zeros(1, dtype=wp.int32, device=d)
        self._max_speed = wp.zeros(1, dtype=float, device=d)
        self._record_count = wp.zeros(1, dtype=wp.int32, device=d)
        self._record = wp.zeros(STEP_RECORD, dtype=wp.int32, device=d)
        self.readback = Readback(d)
        """The frame's statistics, this solver's and the guard's and foam's, read in one copy."""
        self._stats = self.readback.zeros(frame_stats.size(STEP_RECORD, self.pressure.stats_capacity), wp.float64)
        # Emitted water enters at its emitter's speed before the particles can report it.
        self._emitter_speed = max((float(np.linalg.norm(e.velocity)) for e in scene.emitters), default=0.0)
        self._gravity_norm = math.sqrt(sum(g * g for g in self.gravity))

        self.stage_times: dict[str, list[float]] = {}
        self.graphs = GraphCache(d)
        self.timing = timing

    @property
    def time(self) -> float:
        """The simulated time, s (host mirror of ``step_clock``; setting it sets both)."""
        return self._time

    @time.setter
    def time(self, t: float) -> None:
        self._time = float(t)
        self.step_clock.fill_(self._time)

    @property
    def timing(self) -> bool:
        """Whether the stages run eagerly, each synchronised and timed into ``stage_times``."""
        return self._timing

    @timing.setter
    def timing(self, on: bool) -> None:
        self._timing = bool(on)
        self.graphs.enabled = self.graphs.supported and not self._timing

    def _plan(self, dt: float) -> None:
        """``substep_n``, the loop counter and ``substep_dt`` for a step of ``dt`` s, on the device."""
        advect.max_speed(self.water.particle_v, self.water.particle_count, self._max_speed)
        # Bound on the speed reached during the step: gravity acts for dt, emitters inject their speed.
        substeps.plan_substeps(self._max_speed, self._emitter_speed, self._gravity_norm * dt, dt,
                               self.cfl * self.grid.dx, MAX_SUBSTEPS, self.substep_n, self._substeps_left,
                               self.substep_dt)

    def substep_count(self, dt: float) -> int:
        """Substeps a step of ``dt`` s would take from the current particle speeds (a host readback)."""
        self._plan(dt)
        return int(self.substep_n.numpy()[0])

    def step(self, dt: float, after: Callable[[], None] | None = None) -> None:
        """Advances the water by ``dt`` s in CFL-limited substeps (summing each particle's velocity
        change in ``scratch.particle_dv_sum``), then runs
        ``after()`` (device work to include in the step's graph: it must be capturable and the same
        object every step). On CUDA the whole step is one graph launch (one graph per ``dt`` and
        ``after``); no host read."""
        self.graphs.run(("step", float(dt), after), lambda: self._step(dt, after))
        self._time += dt

    def _step(self, dt: float, after) -> None:
        self._plan(dt)
        substeps.begin_step(dt, self.substep_n, self.step_clock, self.sim_time, self._record_count, self._record)
        self.scratch.particle_dv_sum.zero_()
        wp.capture_while(self._substeps_left, self._substep, max_dt=dt)
        if after is not None:
            after()

    def _substep(self, max_dt: float) -> None:
        """One substep of ``substep_dt[0]`` s (at most ``max_dt``), counting the loop down."""
        w, f = self.water, self.fields
        stage = self._stage
        stage("emit", self.emitters.emit, self.sim_time, self.substep_dt, max_dt, w)
        stage("p2g", self._p2g)
        stage("mark_cells", self._mark_cells)
        stage("forces", self.forces.apply, self.substep_dt, f.face_u, f.face_v, f.face_w)
        stage("boundary", self.solids.set_boundary_faces, self.sim_time, f.cell_type, f.face_u, f.face_v, f.face_w)
        stage("pressure", self.pressure.project, f.cell_type, f.face_u, f.face_v, f.face_w)
        stage("extrapolate", self._extrapolate)
        stage("boundary", self.solids.set_boundary_faces, self.sim_time, f.cell_type, f.face_u, f.face_v, f.face_w)
        stage("g2p", self._g2p)
        stage("advect", self._advect)
        stage("clock", substeps.finish_substep, self.substep_dt, self.sim_time, self._substeps_left)
        stage("push_out", self.solids.push_out, self.sim_time, w.particle_x, w.particle_v, w.particle_count)

    def _stage(self, name: str, fn, *args) -> None:
        if self.timing:
            with wp.ScopedTimer(name, print=False, synchronize=True, dict=self.stage_times):
                fn(*args)
        else:
            fn(*args)

    def _p2g(self) -> None:
        particles_to_grid(self.grid, self.water, self.fields, self.scratch, self.transfer == "apic")

    def _mark_cells(self) -> None:
        mark_cells(self.grid, self.water, self.solids, self.sim_time, self.fields.cell_type)

    def _extrapolate(self) -> None:
        extrapolate_faces(self.fields, self.scratch)

    def _g2p(self) -> None:
        w, f, s = self.water, self.fields, self.scratch
        g2p.g2p(
            w.particle_x, w.particle_count, f.face_u, f.face_v, f.face_w, s.face_u_old, s.face_v_old, s.face_w_old,
            self.grid.lower, self.grid.dx, self.transfer, self.flip_ratio, w.particle_v, w.particle_affine, s.particle_dv_sum,
        )

    def _advect(self) -> None:
        w, f = self.water, self.fields
        advect.advect_rk2(
            w.particle_count, f.face_u, f.face_v, f.face_w, self.grid.lower, self.grid.upper, self.grid.dx,
            self.solids.wall_margin, self.substep_dt, w.particle_x,
        )

    def frame_stats(self) -> WaterStats:
        """Statistics since the last call. Synchronisation point (once per frame): the particle
        count, the emitter totals, the substep and pressure records are gathered on the device
        (``kernels/frame_stats.py``) and read back in one copy of ``readback``, which brings
        whatever else was gathered into it (the guard's health, the foam's counters) along.

        The fields are ``statistics.WaterStats``."""
        w, e, p = self.water, self.emitters, self.pressure
        frame_stats.gather(w.particle_count, e.emit_total, e.emit_dropped, self._record_count, self._record,
                           p.stats_count, p.stats_missed, p.stats_iterations, p.stats_residual, p.stats_converged,
                           self._stats)
        self.readback.read()
        got = frame_stats.unpack(self.readback.host(self._stats), STEP_RECORD, p.stats_capacity)
        self._record_count.zero_()
        steps = got["steps"]
        if steps > STEP_RECORD:
            warnings.warn(f"flip: {steps} steps since the last statistics, substep counts kept for the first "
                          f"{STEP_RECORD}", RuntimeWarning, stacklevel=2)
        solves = p.stats_from_host(got["solves"], got["missed"], got["iterations"], got["residuals"], got["converged"])
        return WaterStats(
            time=self.time, particle_count=got["particle_count"], capacity=self.water.capacity,
            substeps=[int(n) for n in got["substeps"][:min(steps, STEP_RECORD)]],
            pressure_iterations=[s["iterations"] for s in solves],
            pressure_residuals=[s["residual"] for s in solves],
            failed_solves=sum(1 for s in solves if not s["converged"]),
            emitted=got["emitted"], dropped=got["dropped"],
        )
