"""``SimState``: the declared fields of everything a frame carries over to the next (docs/design.md#checkpoints).

Every array that evolves from frame to frame is declared once here, in ``SECTIONS``: its name,
its dtype, the rule that gives its shape from the scene's sizes (``Sizes``), and, for a particle
array, the count whose live head it is cut to. A checkpoint is these fields and the host clocks
(``HOST``), serialised by name (foam_warp/checkpoint.py), so the file format is this list and
nothing else: an array that is not declared is scratch and is not saved.

``SimState.of(sim)`` binds the declarations to a ``Simulation``'s arrays and checks that each
allocation is what its declaration says, so a declaration cannot drift from the code that
allocates it. Sections are present when their stage is (the foam with ``foam.enabled``, the
denoiser's previous maps with a temporal network).

What is not declared, and why: ``FoamWater`` (its accelerations, rebuilt fields, D and clocks are
rewritten from the water and the step index before a frame reads them), the transfer and solver
scratch, and the solids (analytic paths of time). Randomness is counter-based.
"""
from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np
import warp as wp

from .kernels.marching_squares import triangle_capacity

FORMAT = "foam_warp.checkpoint/2"
"""The checkpoint format this code writes and reads (the ``format`` entry of the file)."""
FOAM_KINDS = ["spray", "surface_foam", "bubble"]
"""The foam kinds; ``foam.foam_kind`` holds indices into them (kernels/foam_advect.py)."""


@dataclass(frozen=True)
class Sizes:
    """The scene's sizes the shape rules read."""

    water: int                      # water particle capacity
    grid: tuple[int, int, int]      # cells
    emitters: int                   # emitter slots (at least 1)
    pressure_records: int           # solve records per frame (PressureSolver.stats_capacity)
    foam: int                       # foam particle capacity (foam.max_particles)
    maps: tuple[int, int]           # (Ny, Nx) map nodes

    def face(self, axis: int) -> tuple[int, int, int]:
        return tuple(n + (a == axis) for a, n in enumerate(self.grid))

    @property
    def cells(self) -> int:
        return int(np.prod(self.grid))

    @property
    def triangles(self) -> int:
        ny, nx = self.maps
        return triangle_capacity(nx, ny)

    @property
    def map_cells(self) -> int:
        ny, nx = self.maps
        return max(nx - 1, 0) * max(ny - 1, 0)


@dataclass(frozen=True)
class Field:
    """One declared array. ``values``: "finite" (every float finite), "depth" (``+inf`` marks an
    uncovered node), "any" (not checked: rewritten before it is read), "kinds" (indices into
    ``FOAM_KINDS``). ``live``: the count (a declared field) whose head of this array is live and
    saved. ``bounds``: for a count, the field whose first dimension is its capacity."""

    name: str
    dtype: type
    shape: Callable[[Sizes], tuple]
    live: str | None = None
    values: str = "finite"
    bounds: str | None = None

    @property
    def attr(self) -> str:
        return self.name.split(".", 1)[1]

    def host_layout(self, sizes: Sizes) -> tuple[tuple, np.dtype]:
        """The shape and dtype of the array on the host (a vector's components last)."""
        shape = tuple(self.shape(sizes)) + tuple(getattr(self.dtype, "_shape_", ()))
        return shape, np.dtype(wp.dtype_to_numpy(getattr(self.dtype, "_wp_scalar_type_", self.dtype)))


@dataclass(frozen=True)
class Section:
    """Fields that live on one object of the simulation (``owner``); ``stage``: present only with
    the foam (``"foam"``) or a temporal denoiser network (``"temporal"``)."""

    prefix: str
    owner: Callable
    fields: tuple[Field, ...]
    stage: str | None = None

    def present(self, sim) -> bool:
        if self.stage == "foam":
            return sim.foam is not None
        if self.stage == "temporal":
            return getattr(sim.denoiser, "temporal", None) is not None
        return True

    def bytes(self, sizes: Sizes) -> int:
        """Bytes of the section's arrays, whole (a checkpoint's host copy is sized so)."""
        total = 0
        for f in self.fields:
            shape, dtype = f.host_layout(sizes)
            total += int(np.prod(shape)) * dtype.itemsize
        return total


def _fields(prefix: str, specs) -> tuple[Field, ...]:
    return tuple(Field(f"{prefix}.{name}", *rest) if isinstance(rest, tuple) else Field(f"{prefix}.{name}", **rest)
                 for name, rest in specs)


def _one(s: Sizes) -> tuple:
    return (1,)


def _water(s):
    return (s.water,)


def _foam(s):
    return (s.foam,)


def _emitters(s):
    return (s.emitters,)


def _map(s):
    return s.maps


WATER_COUNT, FOAM_COUNT = "water.particle_count", "foam.foam_count"
W = {"live": WATER_COUNT}
F = {"live": FOAM_COUNT}

SECTIONS: tuple[Section, ...] = (
    Section("water", lambda sim: sim.solver.water, _fields("water", [
        ("particle_x", dict(dtype=wp.vec3, shape=_water, **W)),
        ("particle_v", dict(dtype=wp.vec3, shape=_water, **W)),
        ("particle_affine", dict(dtype=wp.mat33, shape=_water, **W)),
        ("particle_id", dict(dtype=wp.int64, shape=_water, **W)),
        ("particle_count", dict(dtype=wp.int32, shape=_one, bounds="water.particle_x")),
        ("next_id", (wp.int64, _one)),
    ])),
    Section("fields", lambda sim: sim.solver.fields, _fields("fields", [
        ("face_u", (wp.float32, lambda s: s.face(0))),
        ("face_v", (wp.float32, lambda s: s.face(1))),
        ("face_w", (wp.float32, lambda s: s.face(2))),
        ("cell_type", (wp.int32, lambda s: s.grid)),
    ])),
    Section("clock", lambda sim: sim.solver, _fields("clock", [
        ("sim_time", (wp.float32, _one)),
        ("substep_dt", (wp.float32, _one)),
    ])),
    Section("emitters", lambda sim: sim.solver.emitters, _fields("emitters", [
        ("carry", (wp.float64, _emitters)),
        ("emit_n", (wp.int32, _emitters)),
        ("emit_base", (wp.int32, _emitters)),
        ("emit_id", (wp.int64, _emitters)),
        ("emit_t0", (wp.float32, _emitters)),
        ("emit_t1", (wp.float32, _emitters)),
        ("emit_step", (wp.int32, _one)),
        ("emit_dropped", (wp.int64, _one)),
        ("emit_total", (wp.int64, _one)),
    ])),
    Section("pressure", lambda sim: sim.solver.pressure, _fields("pressure", [
        ("pressure", (wp.float32, lambda s: s.grid)),
        ("level_type", (wp.uint8, lambda s: (s.cells,))),
        ("level_diag", (wp.uint8, lambda s: (s.cells,))),
        ("level_rows", (wp.uint8, lambda s: (s.grid[0] * s.grid[1],))),
        # solves since the record's last read: at most the record's length when a frame ends
        ("stats_count", dict(dtype=wp.int32, shape=_one, bounds="pressure.stats_iterations")),
        ("stats_missed", dict(dtype=wp.int32, shape=_one, bounds="pressure.stats_iterations")),
        ("stats_iterations", (wp.int32, lambda s: (s.pressure_records,))),
        # the record of the last solves (a diverged one's residual is NaN), rewritten before it is read
        ("stats_residual", (wp.float32, lambda s: (s.pressure_records,), None, "any")),
        ("stats_converged", (wp.int32, lambda s: (s.pressure_records,))),
    ])),
    Section("maps", lambda sim: sim.screen.maps, _fields("maps", [
        ("depth", (wp.float32, _map, None, "depth")),
        ("accel", (wp.float32, _map)),
        ("mask", (wp.float32, _map)),
        ("depth_f", (wp.float32, _map, None, "depth")),
        ("accel_f", (wp.float32, _map)),
        ("curvature", (wp.float32, _map)),
        ("candidate", (wp.float32, _map)),
    ])),
    Section("foam", lambda sim: sim.foam.foam, _fields("foam", [
        ("foam_x", dict(dtype=wp.vec3, shape=_foam, **F)),
        ("foam_v", dict(dtype=wp.vec3, shape=_foam, **F)),
        ("foam_age", dict(dtype=wp.float32, shape=_foam, **F)),
        ("foam_lifetime", dict(dtype=wp.float32, shape=_foam, **F)),
        ("foam_kind", dict(dtype=wp.int32, shape=_foam, values="kinds", **F)),
        ("foam_id", dict(dtype=wp.int64, shape=_foam, **F)),
        ("foam_count", dict(dtype=wp.int32, shape=_one, bounds="foam.foam_x")),
        ("next_id", (wp.int64, _one)),
    ]), stage="foam"),
    Section("triangles", lambda sim: sim.foam.triangles, _fields("triangles", [
        ("tri_xy", (wp.vec2, lambda s: (s.triangles, 3))),
        ("tri_world", (wp.vec3, lambda s: (s.triangles, 3))),
        ("tri_count", dict(dtype=wp.int32, shape=_one, bounds="triangles.tri_xy")),
        ("tri_expected", (wp.float32, lambda s: (s.triangles,))),
        ("tri_emit", (wp.int32, lambda s: (s.triangles,))),
        ("tri_offset", (wp.int32, lambda s: (s.triangles,))),
        ("cell_tris", (wp.int32, lambda s: (s.map_cells,))),
        ("cell_offset", (wp.int32, lambda s: (s.map_cells,))),
    ]), stage="foam"),
    Section("foam_totals", lambda sim: sim.foam, _fields("foam_totals", [
        ("emission_stats", (wp.int64, lambda s: (4,))),
        ("expired_total", (wp.int64, _one)),
    ]), stage="foam"),
    Section("denoiser", lambda sim: sim.denoiser.temporal, _fields("denoiser", [
        ("prev_D", (wp.float32, _map)),
        ("prev_Z", (wp.float32, _map, None, "depth")),
        ("valid", (wp.float32, _one)),
    ]), stage="temporal"),
)

HOST = {"host.frame": "iu", "host.solver_time": "iuf"}
"""The host scalars of the state: the frame done and the solver's host clock (s)."""
RECORD_COUNTS = {WATER_COUNT: ("particles",), FOAM_COUNT: ("foam", "foam_count")}
"""Where a frame record holds each live count (a checkpoint's particle arrays are cut to it)."""


def sizes_of(sim) -> Sizes:
    """The sizes of ``sim``'s scene."""
    s = sim.solver
    nx, ny = (int(n) for n in sim.camera.nodes)
    return Sizes(water=int(s.water.capacity), grid=tuple(int(n) for n in s.grid.shape),
                 emitters=max(int(s.emitters.count), 1), pressure_records=int(s.pressure.stats_capacity),
                 foam=int(sim.scene.foam.max_particles), maps=(ny, nx))


def scene_sizes(scene, water: int) -> Sizes:
    """The sizes of ``scene`` before anything is built, ``water`` particle slots (the memory check)."""
    from .sim.pressure import PressureSolver

    nx, ny = (int(n) for n in scene.screen.resolution)
    return Sizes(water=int(water), grid=tuple(int(n) for n in scene.grid().shape),
                 emitters=max(len(scene.emitters), 1), pressure_records=int(PressureSolver.stats_capacity),
                 foam=int(scene.foam.max_particles), maps=(ny, nx))


def state_bytes(sizes: Sizes, foam: bool, temporal: bool) -> int:
    """Bytes of the declared state at ``sizes``, with or without the foam and a temporal denoiser's maps."""
    stages = {None, *(("foam",) if foam else ()), *(("temporal",) if temporal else ())}
    return sum(section.bytes(sizes) for section in SECTIONS if section.stage in stages)


class SimState:
    """The declared fields of a ``Simulation``, bound to its arrays: ``fields`` and ``arrays`` by name."""

    def __init__(self, sim):
        self.sizes = sizes_of(sim)
        self.fields: dict[str, Field] = {}
        self.arrays: dict[str, wp.array] = {}
        for section in SECTIONS:
            if not section.present(sim):
                continue
            owner = section.owner(sim)
            for f in section.fields:
                a = getattr(owner, f.attr)
                if a.dtype is not f.dtype or tuple(a.shape) != tuple(f.shape(self.sizes)):
                    raise RuntimeError(f"the declaration of {f.name} ({f.dtype.__name__} {f.shape(self.sizes)}) "
                                       f"does not match its array ({a.dtype.__name__} {tuple(a.shape)})")
                self.fields[f.name] = f
                self.arrays[f.name] = a
        self.frame_of = lambda: int(sim.frame)
        self.solver_time_of = lambda: float(sim.solver.time)

    def live_counts(self, record: dict) -> dict[str, int]:
        """The particle arrays' live counts (name -> count) at the frame of ``record``."""
        out = {}
        for name, f in self.fields.items():
            if f.live is not None:
                count = record
                for key in RECORD_COUNTS[f.live]:
                    count = count[key]
                out[name] = int(count)
        return out

    def numpy(self) -> dict[str, np.ndarray]:
        """A synchronous host copy of the whole state as a checkpoint holds it (scripts and tests;
        the run snapshots asynchronously, foam_warp/io/frame_output.py)."""
        out = {}
        for name, a in self.arrays.items():
            live = self.fields[name].live
            out[name] = a.numpy()[:int(self.arrays[live].numpy()[0])] if live else a.numpy()
        return out | self.host()

    def host(self) -> dict[str, np.ndarray]:
        """The host scalars and the format entry of a checkpoint of this state now."""
        return {"format": np.array(FORMAT), "host.frame": np.int64(self.frame_of()),
                "host.solver_time": np.float64(self.solver_time_of())}
