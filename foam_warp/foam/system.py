"""The foam stage of the frame loop (docs/design.md#the-frame, steps 8-12; Kim & Kim 2022, Eq 9-12).

``emit`` turns the denoised screen maps into foam particles: candidate weights C* (Eq 12 as
physical ramps, kernels/marching_squares.py), marching squares over C* > 0, 3D triangles
(Eq 9-10), emission at a rate per m^2 and second weighted by C* and the Weber number
(kernels/foam_emit.py gives the formula). ``advance`` moves the foam with the water's grid velocity as spray, surface foam or
bubbles, pushes it out of solids, ages, expires and compacts it (kernels/foam_advect.py). Both
run on the device with no host readback and, on CUDA, fixed launch sizes (the capacities), so
they can be captured in a graph; ``frame_stats`` is the once-per-frame readback (the writer
snapshots the foam itself, foam_warp/io/frame_output.py; ``host_arrays`` is a synchronous copy for
scripts and tests). On the CPU, where a launch is a serial loop over every slot and reading a device
counter costs nothing, the kernels launch over the live particles and triangles instead
(``_launch_size``), which gives the same results.
"""
from __future__ import annotations

import numpy as np
import warp as wp

from foam_warp.foam.state import FoamState, TriangleState
from foam_warp.kernels import foam_advect, foam_emit, marching_squares
from foam_warp.statistics import FoamStats

AIR_DRAG = 1.0
"""Linear drag rate of spray against still air, 1/s (terminal speed |g| / AIR_DRAG, 9.8 m/s)."""
BUBBLE_RISE = 0.25
"""Buoyant rise speed of a bubble relative to the liquid, m/s (millimetre air bubbles in water)."""
BUBBLE_DRAG = 5.0
"""Rate at which a bubble's velocity relaxes to the liquid's plus its rise, 1/s."""


def foam_scales(age: np.ndarray, lifetime: np.ndarray) -> np.ndarray:
    """USD instance scales of foam particles: 1 - age/lifetime in [0, 1], float32 (shrinking from
    1 at birth to 0 when the particle expires)."""
    return np.clip(1.0 - age / np.maximum(lifetime, 1e-12), 0.0, 1.0).astype(np.float32)


def _head(a, n: int):
    """The first ``n`` entries of ``a`` along its first axis, as a view (``a`` itself if whole)."""
    return a if n == a.shape[0] else a[:n]


class FoamSystem:
    """Foam particles born from the screen maps and advected in 3D.

    ``config`` is the scene's FoamConfig (read: enabled, rate, acceleration, curvature, weber,
    max_particles, lifetime [min, max]); ``grid`` the simulation Grid;
    ``camera`` the screen Camera (width, height in pixels, nodes (Nx, Ny), spacing h, Q_wp);
    ``seed`` the scene seed; ``gravity`` (m/s^2) drives spray and sets the bubbles' up direction.
    All device memory is allocated here: ``max_particles`` foam particles (twice, for compaction)
    and 4 (Nx - 1)(Ny - 1) triangles.
    """

    def __init__(
        self,
        config,
        grid,
        camera,
        seed: int,
        device,
        *,
        gravity=(0.0, -9.81, 0.0),
        air_drag: float = AIR_DRAG,
        bubble_rise: float = BUBBLE_RISE,
        bubble_drag: float = BUBBLE_DRAG,
        readback=None,
    ):
        self.config = config
        self.grid = grid
        self.camera = camera
        self.seed = int(seed)
        self.device = wp.get_device(device)
        self.enabled = bool(getattr(config, "enabled", True))
        self.rate = float(config.rate)
        self.acceleration = tuple(float(a) for a in config.acceleration)
        self.curvature = tuple(float(k) for k in config.curvature)
        self.weber = tuple(float(w) for w in config.weber)
        self.lifetime = (float(config.lifetime[0]), float(config.lifetime[1]))
        self.gravity = tuple(float(g) for g in gravity)
        self.air_drag = float(air_drag)
        self.bubble_rise = float(bubble_rise)
        self.bubble_drag = float(bubble_drag)

        nx, ny = (int(n) for n in camera.nodes)
        capacity = int(config.max_particles)
        self.foam = FoamState.allocate(capacity, self.device)
        self._scratch = FoamState.allocate(capacity, self.device).particle_arrays()
        self._alive = wp.zeros(capacity, dtype=wp.int32, device=self.device)
        self._slot = wp.zeros(capacity, dtype=wp.int32, device=self.device)
        self.triangles = TriangleState.allocate(nx, ny, self.device)
        self.emission_stats = wp.zeros(4, dtype=wp.int64, device=self.device)
        self.expired_total = wp.zeros(1, dtype=wp.int64, device=self.device)
        from ..sim.readback import Readback

        self.readback = readback if readback is not None else Readback(self.device)
        self._stats = self.readback.zeros(len(foam_advect.STATS_KEYS), wp.int64)
        self._gathered = False

    def emit(self, maps, fields, frame: int, elapsed: float, accel_dt: float, solids=None, sim_time=None) -> None:
        """Steps 8-11: C* from the maps, triangles, 3D triangles, new foam particles, then every
        foam particle pushed out of ``solids`` (a SolidSet, or None) at the device clock
        ``sim_time``: a triangle of the depth map can pass through a solid, and the frame is
        written right after, so fresh foam must not start inside one.

        ``frame``: the emission's key in the random streams (distinct per emission); ``elapsed``:
        seconds since the last emission (what the rate is multiplied by); ``accel_dt``: the step
        length (s) the maps' D was measured over."""
        if not self.enabled:
            return
        self.find_candidates(maps, accel_dt)
        self.triangulate(maps.candidate)
        self.lift(maps.depth_f, maps.mask)
        self.emit_on_triangles(fields, maps.candidate, frame, elapsed)
        if solids is not None:
            self.push_out(solids, sim_time)

    def push_out(self, solids, sim_time) -> None:
        """Live foam out of every solid (the water's ``SolidSet.push_out``: at the solid's surface,
        no velocity into it relative to the solid, so spray landing on a solid slides along it)."""
        f = self.foam
        n = self._launch_size(f.foam_count, f.foam_x.shape[0])
        solids.push_out(sim_time, _head(f.foam_x, n), _head(f.foam_v, n), f.foam_count)

    def find_candidates(self, maps, accel_dt: float) -> None:
        """C* = M ramp(D*/accel_dt) ramp(k) (Eq 12, k the curvature of Z* at a crest's scale) into
        ``maps.candidate``."""
        marching_squares.compute_candidates(maps.mask, maps.accel_f, maps.depth_f, self.camera,
                                            accel_dt, self.acceleration, self.curvature, maps.candidate)

    def triangulate(self, candidate) -> None:
        """Marching squares over C* into ``triangles.tri_xy`` / ``tri_count``."""
        t = self.triangles
        marching_squares.marching_squares(
            candidate, float(self.camera.spacing), t.cell_tris, t.cell_offset, t.tri_xy, t.tri_count
        )

    def _launch_size(self, count, capacity: int) -> int:
        """Threads for a kernel over the ``count[0]`` live items of ``capacity`` slots: the capacity
        on CUDA (fixed sizes keep the step capturable), the live count on the CPU (at least 1, so
        the kernels that reset per-call counters still run)."""
        if self.device.is_cuda or capacity == 0:
            return capacity
        return max(1, min(int(count.numpy()[0]), capacity))

    def lift(self, depth_f, mask) -> None:
        """Screen triangles to world space with their Z* depths (Eq 9-10)."""
        t = self.triangles
        n = self._launch_size(t.tri_count, t.tri_xy.shape[0])
        foam_emit.lift_triangles(
            _head(t.tri_xy, n), t.tri_count, depth_f, mask, float(self.camera.spacing), self.camera.Q_wp,
            float(self.camera.width), float(self.camera.height), _head(t.tri_world, n),
        )

    def emit_on_triangles(self, fields, candidate, frame: int, elapsed: float) -> None:
        """Counts per world triangle from the rate over ``elapsed`` s, weighted by ``candidate``
        (C*) and the Weber number, then the new particles (capped by capacity)."""
        t = self.triangles
        f = self.foam
        g = self.grid
        n = self._launch_size(t.tri_count, t.tri_world.shape[0])
        tri_world, tri_emit, tri_offset = _head(t.tri_world, n), _head(t.tri_emit, n), _head(t.tri_offset, n)
        foam_emit.emission_counts(
            _head(t.tri_xy, n), tri_world, t.tri_count, candidate, float(self.camera.spacing),
            self.camera.position, fields.face_u, fields.face_v, fields.face_w, fields.cell_type, g.lower, g.dx,
            self.rate, elapsed, self.weber,
            self.seed, frame, _head(t.tri_expected, n), tri_emit,
        )
        foam_emit.write_foam(
            tri_world, tri_emit, tri_offset, fields.face_u, fields.face_v, fields.face_w, fields.cell_type,
            g.lower, g.dx, self.lifetime, self.seed, frame,
            f.foam_x, f.foam_v, f.foam_age, f.foam_lifetime, f.foam_kind, f.foam_id, f.foam_count, f.next_id,
            self.emission_stats,
        )

    def advance(self, dt: float, fields, solids, sim_time) -> None:
        """Step 12: classify and advect, push out of ``solids`` (a SolidSet, or None), age,
        expire and compact the foam; ``sim_time`` is the device clock the solids' motion reads."""
        if not self.enabled:
            return
        f = self.foam
        g = self.grid
        n = self._launch_size(f.foam_count, f.foam_x.shape[0])
        x, v = _head(f.foam_x, n), _head(f.foam_v, n)
        foam_advect.advect_foam(
            x, v, _head(f.foam_age, n), _head(f.foam_lifetime, n), _head(f.foam_kind, n), f.foam_count,
            fields.face_u, fields.face_v, fields.face_w, fields.cell_type,
            g.lower, g.upper, g.dx, self.gravity, self.air_drag, self.bubble_rise, self.bubble_drag, float(dt),
            _head(self._alive, n),
        )
        if solids is not None:
            self.push_out(solids, sim_time)
        foam_advect.compact_foam(
            _head(self._alive, n), _head(self._slot, n), tuple(_head(a, n) for a in f.particle_arrays()),
            tuple(_head(a, n) for a in self._scratch), f.foam_count, self.expired_total,
        )

    def gather_stats(self) -> None:
        """Queues the gathering of the foam counters into ``readback`` (no readback)."""
        f = self.foam
        n = self._launch_size(f.foam_count, f.foam_kind.shape[0])
        foam_advect.gather_stats(
            f.foam_count, _head(f.foam_kind, n), self.triangles.tri_count, self.emission_stats, self.expired_total,
            self._stats,
        )
        self.readback.mark()
        self._gathered = True

    def frame_stats(self) -> FoamStats:
        """Foam counters of the frame (see ``foam_advect.STATS_KEYS``), gathered now unless
        :meth:`gather_stats` ran since the last call. Synchronisation point: one readback copy,
        none when the frame's copy (``Solver.frame_stats``, sharing ``readback``) came after the gathering."""
        if not self._gathered:
            self.gather_stats()
        self.readback.fetch()
        self._gathered = False
        return FoamStats.from_host(foam_advect.STATS_KEYS, self.readback.host(self._stats))

    def host_arrays(self) -> dict:
        """Live foam as NumPy arrays, for scripts and tests (the frame loop's writer takes its own
        snapshots). Synchronisation point (readback).

        positions, velocities: (N, 3) float32, m and m/s; ids: (N,) int64; kinds: (N,) int32
        (0 spray, 1 surface foam, 2 bubble, the prototype index); scales: (N,) float32,
        1 - age/lifetime, shrinking the particle from 1 at birth to 0 when it expires.
        """
        f = self.foam
        n = int(f.foam_count.numpy()[0])
        age = f.foam_age[:n].numpy()
        lifetime = f.foam_lifetime[:n].numpy()
        scales = foam_scales(age, lifetime)
        # .numpy() of a CPU array is a view of the device memory: copy so later steps leave it alone
        return {
            "positions": f.foam_x[:n].numpy().reshape(n, 3).copy(),
            "velocities": f.foam_v[:n].numpy().reshape(n, 3).copy(),
            "ids": f.foam_id[:n].numpy().copy(),
            "kinds": f.foam_kind[:n].numpy().copy(),
            "scales": scales,
        }
