"""The FLIP water solver: steps 1-4 of the paper's Algorithm 1 (DESIGN.md section 1).

One step of ``dt`` runs ``n`` equal substeps, ``n = ceil(dt * max_speed / (cfl * dx))`` clamped to
[1, 64], decided once per step from a device reduction of the particle speeds (the step's one
host readback). Each substep is a flat list of stages::

    emit -> P2G -> mark cells -> body forces -> solid faces -> pressure -> extrapolate
         -> solid faces -> G2P -> advect -> clock -> push out of solids

The substep length and the clock live in device arrays, so on CUDA one substep is captured as a
CUDA graph (after one warm-up substep) and replayed ``n`` times; the CPU runs the same stages
uncaptured.
"""
from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import warp as wp

from ..kernels import advect, extrapolate, g2p, p2g
from .emitters import EmitterSet, seed_blocks
from .forces import BodyForces
from .grid import Grid
from .pressure import PressureSolver
from .solids import SolidSet
from .state import GridState, TransferState, WaterState
from .transfer import particles_to_grid

MAX_SUBSTEPS = 64
EXTRAPOLATION_LAYERS = 4


class FlipSolver:
    """FLIP / PIC / APIC liquid on a MAC grid, built from a validated ``Scene``.

    Attributes: ``grid`` (Grid), ``water`` (WaterState), ``fields`` (GridState), ``scratch``
    (TransferState), ``solids`` (SolidSet), ``emitters`` (EmitterSet), ``pressure``
    (PressureSolver), ``forces`` (BodyForces), ``time`` (host clock, s), ``sim_time`` ((1,) device
    clock, s), ``substep_dt`` ((1,) device array, s).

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
        seeded = np.asarray(seed_blocks(fluid.blocks, self.grid, fluid.particles_per_cell, scene.seed, self.solids), np.float32)
        n = len(seeded)
        if capacity is None:
            capacity = n + int(self.emitters.max_particles(scene.duration()))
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
        self.scratch = TransferState.allocate(self.grid, capacity, self.device)
        self.pressure = PressureSolver(self.grid, scene.pressure, self.device)
        self.forces = BodyForces(fluid.gravity, scene.forces, self.grid, self.device)

        self.time = 0.0
        self.sim_time = wp.zeros(1, dtype=float, device=self.device)
        self.substep_dt = wp.zeros(1, dtype=float, device=self.device)
        self._max_speed = wp.zeros(1, dtype=float, device=self.device)
        # Emitted water enters at its emitter's speed before the particles can report it.
        self._emitter_speed = max((float(np.linalg.norm(e.velocity)) for e in scene.emitters), default=0.0)

        self.timing = bool(timing)
        self.stage_times: dict[str, list[float]] = {}
        # The pressure solve's convergence loop is captured as conditional graph nodes.
        self.use_graph = self.device.is_cuda and wp.is_conditional_graph_supported()
        self._graphs: dict[float, wp.Graph] = {}
        self._warm = False
        self._step_substeps: list[int] = []

    def substep_count(self, dt: float) -> int:
        """Substeps for a step of ``dt`` s from the current particle speeds.

        Synchronisation point: the one host readback of a step (the device max-speed reduction)."""
        advect.max_speed(self.water.particle_v, self.water.particle_count, self._max_speed)
        speed = float(self._max_speed.numpy()[0])
        # Bound on the speed reached during the step: gravity acts for dt, emitters inject their speed.
        speed = max(speed, self._emitter_speed) + math.sqrt(sum(g * g for g in self.gravity)) * dt
        n = math.ceil(dt * speed / (self.cfl * self.grid.dx))
        return int(min(max(n, 1), MAX_SUBSTEPS))

    def step(self, dt: float) -> None:
        """Advances the water by ``dt`` s in CFL-limited substeps and sets ``particle_dv``."""
        n = self.substep_count(dt)
        h = dt / n
        self.sim_time.fill_(self.time)
        self.substep_dt.fill_(h)
        self.scratch.particle_dv_sum.zero_()
        if self.use_graph and not self.timing:
            self._replay(h, n)
        else:
            for _ in range(n):
                self._substep(h)
        g2p.dv_magnitude(self.scratch.particle_dv_sum, self.water.particle_count, self.water.particle_dv)
        self.time += dt
        self._step_substeps.append(n)

    def _replay(self, h: float, n: int) -> None:
        """Runs ``n`` substeps of ``h`` s as replays of a graph captured once per substep length
        (the emitters take ``h`` as a host value, so each length has its own graph)."""
        graph = self._graphs.get(h)
        if graph is None:
            if not self._warm:
                self._substep(h)  # warm-up: loads every module the substep uses before capturing
                self._warm = True
                n -= 1
            with wp.ScopedCapture(device=self.device, force_module_load=False) as capture:
                self._substep(h)
            graph = self._graphs[h] = capture.graph
        for _ in range(n):
            wp.capture_launch(graph)

    def _substep(self, h: float) -> None:
        """One substep of ``h`` s (``substep_dt`` holds ``h`` on the device)."""
        w, f = self.water, self.fields
        stage = self._stage
        stage("emit", self.emitters.emit, self.sim_time, h, w)
        stage("p2g", self._p2g)
        stage("mark_cells", self._mark_cells)
        stage("forces", self.forces.apply, self.substep_dt, f.face_u, f.face_v, f.face_w)
        stage("boundary", self.solids.set_boundary_faces, self.sim_time, f.cell_type, f.face_u, f.face_v, f.face_w)
        stage("pressure", self.pressure.project, f.cell_type, f.face_u, f.face_v, f.face_w)
        stage("extrapolate", self._extrapolate)
        stage("boundary", self.solids.set_boundary_faces, self.sim_time, f.cell_type, f.face_u, f.face_v, f.face_w)
        stage("g2p", self._g2p)
        stage("advect", self._advect)
        stage("clock", advect.advance_clock, self.substep_dt, self.sim_time)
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
        f = self.fields
        p2g.clear_cells(f.cell_type)
        self.solids.mark_cells(self.sim_time, f.cell_type)
        p2g.mark_fluid(self.water.particle_x, self.water.particle_count, self.grid.lower, self.grid.dx, f.cell_type)

    def _extrapolate(self) -> None:
        f, s = self.fields, self.scratch
        for axis, c in enumerate("uvw"):
            extrapolate.extrapolate_velocity(
                f.cell_type, axis, EXTRAPOLATION_LAYERS, getattr(f, f"face_{c}"),
                getattr(s, f"face_{c}_tmp"), getattr(s, f"face_{c}_valid_a"), getattr(s, f"face_{c}_valid_b"),
            )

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

    def frame_stats(self) -> dict:
        """Statistics since the last call. Synchronisation point (once per frame): reads the
        particle count and the pressure solves' records back to the host.

        Keys: ``time`` (s), ``particle_count``, ``capacity``, ``substeps`` (per step),
        ``pressure_iterations`` and ``pressure_residuals`` (per solve, relative residual),
        ``failed_solves`` (solves that missed the tolerance), ``emitted`` and ``dropped`` (emitter
        totals since the start; dropped: particles refused at capacity)."""
        count = int(self.water.particle_count.numpy()[0])
        solves = self.pressure.read_stats()
        emitters = self.emitters.read_stats()
        stats = {
            "time": self.time,
            "particle_count": count,
            "capacity": self.water.capacity,
            "substeps": list(self._step_substeps),
            "pressure_iterations": [s["iterations"] for s in solves],
            "pressure_residuals": [s["residual"] for s in solves],
            "failed_solves": sum(1 for s in solves if not s["converged"]),
            "emitted": emitters["emitted"],
            "dropped": emitters["dropped"],
        }
        self._step_substeps = []
        return stats
