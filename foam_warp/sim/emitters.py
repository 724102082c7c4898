"""Liquid sources of a scene: the initial fluid blocks and the continuous emitters.

``seed_blocks`` fills the ``fluid.blocks`` once at build time (NumPy, jittered), leaving out what
lies inside a solid and saying so in one warning; ``EmitterSet`` wraps the device emitters of
``kernels/emitters.py`` (``EmitterConfig`` of docs/scenes.md).
"""
from __future__ import annotations

import math
import warnings

import numpy as np
import warp as wp

from foam_warp.kernels import emitters as kemit
from foam_warp.kernels.solid_index import solid_index
from foam_warp.sim.grid import Grid
from foam_warp.sim.motion import HostMotion, cfg_get, motion_params, object_center, unit

EMITTER_SHAPES = {"box": 0, "sphere": 1, "nozzle": 2}


def _window(start: float, stop: float, t0: float, t1: float) -> float:
    return max(0.0, min(stop, t1) - max(start, t0))


class EmitterSet:
    """The scene's continuous emitters on one device.

    An emitter of rate ``Q`` m^3/s emits ``Q * particles_per_cell / dx^3`` particles per second
    while ``start <= t < stop`` (``stop`` None: forever). Device counters: ``emit_total`` (1,)
    int64 particles emitted, ``emit_dropped`` (1,) int64 particles dropped at capacity,
    ``emit_step`` (1,) int32 emission steps so far.
    """

    def __init__(self, configs, grid: Grid, particles_per_cell: int, seed: int, device):
        self.grid = grid
        self.device = wp.get_device(device)
        self.count = len(configs)
        self.seed = int(seed)
        cell_volume = grid.dx**3
        shapes, sizes, directions, velocities, rates, starts, stops = [], [], [], [], [], [], []
        self.motions: list[HostMotion] = []
        for c in configs:
            shape = cfg_get(c, "shape")
            if shape not in EMITTER_SHAPES:
                raise ValueError(f"unknown emitter shape {shape!r}")
            velocity = np.asarray(cfg_get(c, "velocity", (0.0, 0.0, 0.0)), dtype=np.float64)
            size = np.zeros(3)
            direction = np.array([0.0, 1.0, 0.0])
            if shape == "box":
                size = 0.5 * np.asarray(cfg_get(c, "size"), dtype=np.float64)
            else:
                size[0] = float(cfg_get(c, "radius"))
            if shape == "nozzle":
                given = cfg_get(c, "direction")
                direction = unit(velocity if given is None else given, "nozzle direction (or its velocity)")
            center = object_center(c)
            shapes.append(EMITTER_SHAPES[shape])
            sizes.append(size)
            directions.append(direction)
            velocities.append(velocity)
            rates.append(float(cfg_get(c, "rate")) * particles_per_cell / cell_volume)
            starts.append(float(cfg_get(c, "start", 0.0)))
            stops.append(float(cfg_get(c, "stop", math.inf)))
            self.motions.append(HostMotion.from_config(cfg_get(c, "motion"), center))
        self.rates = np.asarray(rates, dtype=np.float64)
        self.starts = np.asarray(starts, dtype=np.float64)
        self.stops = np.asarray(stops, dtype=np.float64)

        def arr(values, dtype, np_dtype, width=None):
            values = np.asarray(values, dtype=np_dtype)
            if width:
                values = values.reshape(-1, width)
            if len(values) == 0:
                values = np.zeros((1,) + values.shape[1:], np_dtype)
            return wp.array(values, dtype=dtype, device=self.device)

        p = kemit.EmitterParams()
        p.count = self.count
        p.shape = arr(shapes, wp.int32, np.int32)
        p.size = arr(sizes, wp.vec3, np.float32, 3)
        p.direction = arr(directions, wp.vec3, np.float32, 3)
        p.velocity = arr(velocities, wp.vec3, np.float32, 3)
        p.rate = arr(rates, wp.float64, np.float64)
        p.start = arr(starts, float, np.float32)
        p.stop = arr(stops, float, np.float32)
        p.motion = motion_params(self.motions, self.device)
        self.params = p

        n = max(self.count, 1)
        self.carry = wp.zeros(n, dtype=wp.float64, device=self.device)
        self.emit_n = wp.zeros(n, dtype=wp.int32, device=self.device)
        self.emit_base = wp.zeros(n, dtype=wp.int32, device=self.device)
        self.emit_id = wp.zeros(n, dtype=wp.int64, device=self.device)
        self.emit_t0 = wp.zeros(n, dtype=float, device=self.device)
        self.emit_t1 = wp.zeros(n, dtype=float, device=self.device)
        self.emit_step = wp.zeros(1, dtype=wp.int32, device=self.device)
        self.emit_dropped = wp.zeros(1, dtype=wp.int64, device=self.device)
        self.emit_total = wp.zeros(1, dtype=wp.int64, device=self.device)

    def max_per_step(self, dt: float) -> int:
        """Upper bound of one emitter's particles in a step of ``dt`` s (the write launch size)."""
        if self.count == 0:
            return 0
        return int(math.ceil(float(self.rates.max()) * dt)) + 1

    def emit(self, sim_time, substep_dt, max_dt: float, water) -> None:
        """Appends the particles emitted during [sim_time[0], sim_time[0] + substep_dt[0]] (device
        arrays) to ``water`` (a WaterState: particle_x/v/affine/id, particle_count, next_id);
        ``max_dt`` (s, host) bounds ``substep_dt[0]`` and sizes the launch."""
        kemit.emit_particles(
            self.params, sim_time, substep_dt, self.seed, self.max_per_step(max_dt), self,
            water.particle_count, water.next_id,
            water.particle_x, water.particle_v, water.particle_affine, water.particle_id,
        )

    def max_particles(self, duration: float) -> int:
        """Upper bound of the particles all emitters add over [0, duration] s (capacity planning)."""
        total = 0
        for rate, start, stop in zip(self.rates, self.starts, self.stops):
            total += int(math.ceil(rate * _window(start, stop, 0.0, duration) * (1.0 + 1e-6))) + 2
        return total if self.count else 0


def _block_bounds(block):
    shape = cfg_get(block, "shape", "box")
    if shape == "box":
        return np.asarray(cfg_get(block, "lower"), np.float64), np.asarray(cfg_get(block, "upper"), np.float64)
    if shape == "sphere":
        c = np.asarray(cfg_get(block, "center"), np.float64)
        r = float(cfg_get(block, "radius"))
        return c - r, c + r
    raise ValueError(f"unknown fluid block shape {shape!r}")


def _inside(block, points, tol: float) -> np.ndarray:
    lo, hi = _block_bounds(block)
    if cfg_get(block, "shape", "box") == "box":
        return np.all((points >= lo - tol) & (points <= hi + tol), axis=1)
    c = 0.5 * (lo + hi)
    r = 0.5 * (hi[0] - lo[0])
    return np.sum((points - c) ** 2, axis=1) <= (r + tol) ** 2


def seed_blocks(blocks, grid: Grid, particles_per_cell: int, seed: int, solids=None, chunk_cells: int = 1 << 18) -> np.ndarray:
    """Jittered particle positions (N, 3) float32 filling the union of ``blocks`` (box: lower/upper;
    sphere: center/radius), skipping points inside ``solids`` at t = 0 (a SolidSet or None); when
    it skips any, one RuntimeWarning says how many of which block lay inside which solids.

    Every cell touching a block gets ``particles_per_cell`` candidates: stratified (one jittered
    point in each of k^3 sub-cells) when ppc = k^3 (1, 8, 27, ...), uniform in the cell otherwise;
    candidates inside a block are kept (a point in several blocks counts for the first).
    A grid-aligned box block gets exactly ppc points per cell. Deterministic for a given seed and grid.
    """
    lower = np.asarray(grid.lower, np.float64)
    dx = grid.dx
    mask = np.zeros(grid.shape, dtype=bool)
    for b in blocks:
        lo, hi = _block_bounds(b)
        i0 = np.clip(np.floor((lo - lower) / dx + 1e-6).astype(int), 0, grid.shape)
        i1 = np.clip(np.ceil((hi - lower) / dx - 1e-6).astype(int), 0, grid.shape)
        mask[i0[0] : i1[0], i0[1] : i1[1], i0[2] : i1[2]] = True
    cells = np.argwhere(mask)
    ppc = int(particles_per_cell)
    k = round(ppc ** (1.0 / 3.0))
    stratified = k**3 == ppc
    if stratified:
        sub = np.stack(np.meshgrid(*(np.arange(k),) * 3, indexing="ij"), axis=-1).reshape(-1, 3).astype(np.float64)
    rng = np.random.default_rng(seed)
    tol = 1e-6 * dx
    clip = solids is not None and solids.count > 0
    seeded = np.zeros(len(blocks), np.int64)
    removed = np.zeros((len(blocks), solids.count if clip else 0), np.int64)   # block x solid
    out = []
    for start in range(0, len(cells), chunk_cells):
        c = cells[start : start + chunk_cells].astype(np.float64)
        u = rng.random((len(c), ppc, 3))
        local = (sub[None] + u) / k if stratified else u
        pts = (lower + dx * (c[:, None, :] + local)).reshape(-1, 3)
        owner = np.full(len(pts), -1)
        for i, b in enumerate(blocks):
            owner[(owner < 0) & _inside(b, pts, tol)] = i
        pts, owner = pts[owner >= 0], owner[owner >= 0]
        seeded += np.bincount(owner, minlength=len(blocks))
        if clip and len(pts):
            held = solid_index(solids.params, 0.0, pts, solids.device)
            np.add.at(removed, (owner[held >= 0], held[held >= 0]), 1)
            pts = pts[held < 0]
        out.append(pts.astype(np.float32))
    if removed.any():
        warnings.warn(clipped_message(seeded, removed), RuntimeWarning, stacklevel=2)
    return np.concatenate(out) if out else np.zeros((0, 3), np.float32)


def clipped_message(seeded: np.ndarray, removed: np.ndarray) -> str:
    """``fluid.blocks[0]: 1,441 of 5,317 particles lie inside solids[0] and were removed`` for
    every block that lost particles (``seeded``: per block; ``removed``: per block and solid)."""
    parts = []
    for b in np.flatnonzero(removed.sum(axis=1)):
        names = [f"solids[{s}]" for s in np.flatnonzero(removed[b])]
        where = names[0] if len(names) == 1 else ", ".join(names[:-1]) + " and " + names[-1]
        parts.append(f"fluid.blocks[{b}]: {int(removed[b].sum()):,} of {int(seeded[b]):,} particles lie inside "
                     f"{where} and were removed")
    return "; ".join(parts)
