"""Restart checkpoints (``output.checkpoint_every``) and ``--resume`` (docs/design.md#checkpoints).

A checkpoint is the whole state the next frame reads, as one ``checkpoints/NNNN.npz`` (NumPy's
uncompressed zip of arrays, written atomically, NNNN = the last frame it includes):

- every ``wp.array`` of the components :func:`components` names, found generically by
  :func:`state_arrays` (a dataclass's array fields; an object's public array attributes and the
  array fields of its public dataclass attributes): water particles, grid faces and cell types,
  the device clocks, the emitters' carry and counters (their random streams are counter-based:
  hash of the seed and the emission step counter), the pressure solver's arrays, the screen maps,
  and all of the foam system's public state (particles, counters; arrays the foam stage adds
  later are picked up as they are), and a temporal denoiser's previous-frame maps. Private (``_``-prefixed) attributes are scratch and not saved;
  so is ``FoamWater`` (the foam's view of the water, foam_warp/foam/water.py): its accelerations,
  rebuilt fields, speed changes and clocks are all rewritten from the water and the step index
  before they are read in a frame, so none carries over from the frame before;
- the host scalars: the frame and the host clock.

Solids move along analytic paths of the time (``HostMotion``) and hold no state; foam and
emitter randomness is a hash of (seed, frame or step counter, index): nothing else to save.
The arrays are copied into preallocated host memory (pinned on CUDA, asynchronously) and saved
by a thread of their own, after every frame up to the checkpoint is complete on disk
(``foam_warp.io.frame_output``). Only the newest checkpoint is kept: the previous one is removed
after the new one is renamed into place. Particle arrays are saved up to their live count (:func:`live_counts`), the rest whole: a
checkpoint is about the size of the live state (at paper scale, two_boxes at 150^3 with 1.6M
water, a few hundred foam particles and 400x300 maps: about 0.18 GB).

:func:`restore` checks a checkpoint whole before anything is copied into the simulation, since
kernels trust what they read (a particle count past the arrays' capacity reads and writes out
of bounds): the names, shapes and dtypes of its arrays against the simulation's, each live head
as long as its count, the counts within their capacity (``LIVE_SETS``, ``BOUNDED_COUNTS``),
the foam kinds within the kinds, the floats finite (but for the ``+inf`` of ``MAY_BE_INFINITE``),
and the frame within ``[0, time.frames]`` and the one the file's name says. A failing check is
one UserError: ``<file>: <array>: <reason>``.
"""
from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np
import warp as wp

from .io.atomic import atomic_write
from .scene.errors import UserError

CHECKPOINT_DIR = "checkpoints"
_NAME_RE = re.compile(r"^(\d{4,})\.npz$")
_HOST = ("host.frame", "host.solver_time")


def state_arrays(component, prefix: str) -> dict[str, wp.array]:
    """``prefix.name -> wp.array`` of ``component``'s state (see the module docstring)."""
    out: dict[str, wp.array] = {}
    if component is None:
        return out
    if dataclasses.is_dataclass(component):
        items = [(f.name, getattr(component, f.name)) for f in dataclasses.fields(component)]
    else:
        items = [(k, v) for k, v in vars(component).items() if not k.startswith("_")]
    for name, value in items:
        if isinstance(value, wp.array):
            out[f"{prefix}.{name}"] = value
        elif dataclasses.is_dataclass(value) and not isinstance(value, type) and not dataclasses.is_dataclass(component):
            out.update(state_arrays(value, f"{prefix}.{name}"))
    return out


def components(sim) -> dict[str, object]:
    """The stateful components of a ``Simulation``, by checkpoint prefix."""
    s = sim.solver
    return {"water": s.water, "fields": s.fields, "clock": _Clock(s), "emitters": s.emitters,
            "pressure": s.pressure, "maps": sim.screen.maps, "foam": sim.foam,
            "denoiser": getattr(sim.denoiser, "temporal", None)}


class _Clock:
    """The solver's device clock arrays, as a component."""

    def __init__(self, solver):
        self.sim_time = solver.sim_time
        self.substep_dt = solver.substep_dt


def simulation_arrays(sim) -> dict[str, wp.array]:
    out: dict[str, wp.array] = {}
    for prefix, comp in components(sim).items():
        out.update(state_arrays(comp, prefix))
    return out


LIVE_SETS = (("water.", "water.particle_count", "water.particle_x", ("particles",)),
             ("foam.foam.", "foam.foam.foam_count", "foam.foam.foam_x", ("foam", "foam_count")))
"""The particle sets saved up to their live count: (prefix of their arrays, their count, the
array whose length is their capacity, the frame record's key path to the count)."""
BOUNDED_COUNTS = {"foam.triangles.tri_count": "foam.triangles.tri_xy"}
"""Further counts of array entries: count -> the array whose length bounds it."""
KIND_ARRAYS = {"foam.foam.foam_kind": "foam kinds"}
"""Arrays of indices into the foam kinds (``simulation.FOAM_KINDS``)."""
MAY_BE_INFINITE = ("maps.depth", "maps.depth_f", "denoiser.prev_Z")
"""Depth maps: ``+inf`` marks a pixel no water covers."""
NOT_CHECKED_FINITE = ("pressure.stats_residual",)
"""The record of the last solves (a diverged one's residual is NaN), rewritten before it is read."""


def live_counts(sim, arrays: dict[str, wp.array], record: dict) -> dict[str, int]:
    """Those of ``arrays`` (:func:`simulation_arrays`) saved only up to their live count: the
    water's and the foam's particle arrays (the slots past ``particles`` and ``foam_count`` are
    free and no kernel reads them; at paper scale the 2M foam slots are mostly free), from the
    frame ``record``."""
    out = {}
    for prefix, _, capacity_name, key in LIVE_SETS:
        if capacity_name not in arrays:
            continue
        count = record
        for k in key:
            count = count[k]
        for name in _live_set(arrays, prefix, capacity_name):
            out[name] = int(count)
    return out


def _live_set(arrays: dict, prefix: str, capacity_name: str) -> list[str]:
    """The arrays of a live set (``LIVE_SETS``): those of its prefix as long as its capacity."""
    capacity = arrays[capacity_name].shape[0]
    return [name for name, a in arrays.items()
            if name.startswith(prefix) and a.ndim == 1 and a.shape[0] == capacity and capacity > 1]


def host_state(sim) -> dict[str, np.ndarray]:
    """The host scalars of the state of ``sim`` (its arrays: :func:`simulation_arrays`)."""
    return {"host.frame": np.int64(sim.frame), "host.solver_time": np.float64(sim.solver.time)}


def checkpoint_path(out_dir: Path, frame: int) -> Path:
    return Path(out_dir) / CHECKPOINT_DIR / f"{frame:04d}.npz"


def write_checkpoint(out_dir: Path, frame: int, state: dict[str, np.ndarray]) -> Path:
    """Writes ``state`` as the checkpoint of ``frame`` atomically, then removes older ones."""
    path = checkpoint_path(out_dir, frame)
    path.parent.mkdir(parents=True, exist_ok=True)
    with atomic_write(path, "wb") as f:
        np.savez(f, **state)
    for old, old_path in list_checkpoints(out_dir).items():
        if old != frame:
            old_path.unlink(missing_ok=True)
    return path


def list_checkpoints(out_dir: Path) -> dict[int, Path]:
    """Frame -> path of the checkpoints in ``out_dir`` (regular files only), ascending."""
    folder = Path(out_dir) / CHECKPOINT_DIR
    found = {}
    if folder.is_dir() and not folder.is_symlink():
        for entry in folder.iterdir():
            m = _NAME_RE.match(entry.name)
            if m and entry.is_file() and not entry.is_symlink():
                found[int(m.group(1))] = entry
    return dict(sorted(found.items()))


def restore(sim, path: Path) -> int:
    """Loads the checkpoint at ``path`` into ``sim`` (built from the same scene); returns its frame.

    Refuses (UserError) a checkpoint that fails a check of the module docstring; nothing is
    copied into ``sim`` before all of them pass."""
    path = Path(path)
    arrays = simulation_arrays(sim)
    try:
        with np.load(path, allow_pickle=False) as data:
            stored = {k: data[k] for k in data.files}
    except Exception as e:  # noqa: BLE001 - a damaged file: one line, no traceback
        reason = (str(e).splitlines() or [""])[0][:200]
        raise UserError(f"{path}: checkpoint: not a readable checkpoint ({type(e).__name__}: {reason})") from None
    frame = _check_host(path, stored, sim.scene.time.frames)
    heads = _check_arrays(path, stored, arrays)
    for name, a in arrays.items():
        n = heads[name]
        if n is None:
            a.assign(stored[name])
        elif n:      # a particle array's live head (live_counts); the free slots stay as they are
            a[:n].assign(stored[name])
    sim.frame = frame
    sim.solver.time = float(stored["host.solver_time"])
    return sim.frame


def _check_host(path: Path, stored: dict, frames: int) -> int:
    """The checkpoint's frame, after checking its host scalars (module docstring)."""
    for name, kinds in (("host.frame", "iu"), ("host.solver_time", "iuf")):
        got = stored.get(name)
        if got is None:
            raise UserError(f"{path}: {name}: missing (not a foam_warp checkpoint of this version)")
        if got.shape != () or got.dtype.kind not in kinds:
            raise UserError(f"{path}: {name}: must be a single {'integer' if kinds == 'iu' else 'number'}, "
                            f"not shape {got.shape} {got.dtype}")
    frame, solver_time = int(stored["host.frame"]), float(stored["host.solver_time"])
    if not 0 <= frame <= frames:
        raise UserError(f"{path}: host.frame: {frame} is outside the run's frames [0, {frames}] (time.frames)")
    m = _NAME_RE.match(path.name)
    if m is None or int(m.group(1)) != frame:
        raise UserError(f"{path}: host.frame: {frame} is not the frame the file's name says")
    if not (np.isfinite(solver_time) and solver_time >= 0):
        raise UserError(f"{path}: host.solver_time: {solver_time} must be finite and >= 0")
    return frame


def _check_arrays(path: Path, stored: dict, arrays: dict[str, wp.array]) -> dict[str, int | None]:
    """Checks the stored arrays against the simulation's ``arrays`` (module docstring); returns,
    per array, the length of its live head (None: the whole array)."""
    missing = sorted(set(arrays) - set(stored))
    extra = sorted(set(stored) - set(arrays) - set(_HOST))
    if missing or extra:
        raise UserError(f"{path}: checkpoint: does not match this simulation (missing {missing[:5]}, "
                        f"unexpected {extra[:5]})")
    live = {name for prefix, _, capacity_name, _ in LIVE_SETS if capacity_name in arrays
            for name in _live_set(arrays, prefix, capacity_name)}
    heads = {}
    for name, a in arrays.items():   # the host layout of each array, without reading it back
        host_shape = tuple(a.shape) + tuple(getattr(a.dtype, "_shape_", ()))
        dtype = np.dtype(wp.dtype_to_numpy(getattr(a.dtype, "_wp_scalar_type_", a.dtype)))
        got = stored[name]
        head = name in live and got.ndim == len(host_shape) and got.shape[1:] == host_shape[1:] \
            and got.shape[0] <= host_shape[0]
        if got.dtype != dtype or not (got.shape == host_shape or head):
            raise UserError(f"{path}: {name}: has shape {got.shape} {got.dtype}, the simulation "
                            f"{host_shape} {dtype}")
        heads[name] = got.shape[0] if got.shape != host_shape else None
        if got.dtype.kind == "f" and name not in NOT_CHECKED_FINITE:
            _check_finite(path, name, got)
    for prefix, count_name, capacity_name, _ in LIVE_SETS:
        if capacity_name not in arrays:
            continue
        count = _count(path, stored, count_name, arrays[capacity_name].shape[0], capacity_name)
        for name in _live_set(arrays, prefix, capacity_name):
            held = stored[name].shape[0]
            if held != count:
                raise UserError(f"{path}: {count_name}: is {count}, but {name} holds {held} entries")
    for count_name, capacity_name in BOUNDED_COUNTS.items():
        if capacity_name in arrays:
            _count(path, stored, count_name, arrays[capacity_name].shape[0], capacity_name)
    from .simulation import FOAM_KINDS

    for name, what in KIND_ARRAYS.items():
        got = stored.get(name)
        if got is not None and got.size and (got.min() < 0 or got.max() >= len(FOAM_KINDS)):
            raise UserError(f"{path}: {name}: holds {what} in [{got.min()}, {got.max()}], outside "
                            f"[0, {len(FOAM_KINDS) - 1}]")
    return heads


def _count(path: Path, stored: dict, name: str, capacity: int, capacity_name: str) -> int:
    got = stored[name]
    if got.shape != (1,) or got.dtype.kind not in "iu":
        raise UserError(f"{path}: {name}: must be one integer, not shape {got.shape} {got.dtype}")
    count = int(got[0])
    if not 0 <= count <= capacity:
        raise UserError(f"{path}: {name}: {count} is outside [0, {capacity}] (the capacity of {capacity_name})")
    return count


def _check_finite(path: Path, name: str, got: np.ndarray) -> None:
    if not got.size:
        return
    lo, hi = got.min(), got.max()        # min/max propagate NaN: two passes, no temporaries
    infinite_ok = name in MAY_BE_INFINITE
    if (not np.isnan(hi) and lo > -np.inf) if infinite_ok else (np.isfinite(lo) and np.isfinite(hi)):
        return
    bad = ~np.isfinite(got) if not infinite_ok else ~(np.isfinite(got) | (got == np.inf))
    raise UserError(f"{path}: {name}: {int(np.count_nonzero(bad))} of {got.size} values are "
                    f"{'NaN or -inf' if infinite_ok else 'not finite'}")
