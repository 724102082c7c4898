"""Restart checkpoints (``output.checkpoint_every``) and ``--resume`` (docs/design.md#checkpoints).

A checkpoint is the simulation's ``SimState`` (foam_warp/sim_state.py) serialised by its declared
fields, as one ``checkpoints/NNNN.npz`` (NumPy's uncompressed zip of arrays, written atomically,
NNNN = the last frame it includes): a ``format`` entry (``sim_state.FORMAT``), every declared array
by its name (a particle array up to its live count, the rest whole) and the host scalars
(``sim_state.HOST``). The arrays are copied into preallocated host memory (pinned on CUDA,
asynchronously) and saved by a thread of their own, after every frame up to the checkpoint is
complete on disk (``foam_warp.io.frame_output``). Only the newest checkpoint is kept: the
previous one is removed after the new one is renamed into place.

:func:`restore` checks a checkpoint whole before anything is copied into the simulation, since
kernels trust what they read (a particle count past the arrays' capacity reads and writes out
of bounds), each check driven by the declarations: the format, the names, shapes and dtypes of
its arrays, each live head as long as its count, the counts within their capacity, the foam
kinds within the kinds, the floats finite (but the ``+inf`` of a depth map), and the frame within
``[0, time.frames]`` and the one the file's name says. A failing check is one UserError:
``<file>: <array>: <reason>``.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np

from .io.atomic import atomic_write
from .scene.errors import UserError
from .sim_state import FOAM_KINDS, FORMAT, HOST, SimState

CHECKPOINT_DIR = "checkpoints"
_NAME_RE = re.compile(r"^(\d{4,})\.npz$")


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
    state = SimState(sim)
    try:
        with np.load(path, allow_pickle=False) as data:
            stored = {k: data[k] for k in data.files}
    except Exception as e:  # noqa: BLE001 - a damaged file: one line, no traceback
        reason = (str(e).splitlines() or [""])[0][:200]
        raise UserError(f"{path}: checkpoint: not a readable checkpoint ({type(e).__name__}: {reason})") from None
    _check_format(path, stored)
    frame = _check_host(path, stored, sim.scene.time.frames)
    heads = _check_arrays(path, stored, state)
    for name, a in state.arrays.items():
        n = heads[name]
        if n is None:
            a.assign(stored[name])
        elif n:      # a particle array's live head; the free slots stay as they are
            a[:n].assign(stored[name])
    sim.frame = frame
    sim.solver.time = float(stored["host.solver_time"])
    return sim.frame


def _check_format(path: Path, stored: dict) -> None:
    got = stored.get("format")
    text = str(got) if got is not None and got.shape == () and got.dtype.kind == "U" else None
    if text != FORMAT:
        found = "no format entry" if got is None else f"format {text!r}" if text else "an unreadable format entry"
        raise UserError(f"{path}: format: the checkpoint has {found}; this version reads {FORMAT} only")


def _check_host(path: Path, stored: dict, frames: int) -> int:
    """The checkpoint's frame, after checking its host scalars (module docstring)."""
    for name, kinds in HOST.items():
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


def _check_arrays(path: Path, stored: dict, state: SimState) -> dict[str, int | None]:
    """Checks the stored arrays against the declared fields of ``state`` (module docstring);
    returns, per array, the length of its live head (None: the whole array)."""
    fields = state.fields
    missing = sorted(set(fields) - set(stored))
    extra = sorted(set(stored) - set(fields) - set(HOST) - {"format"})
    if missing or extra:
        raise UserError(f"{path}: checkpoint: does not match this simulation (missing {missing[:5]}, "
                        f"unexpected {extra[:5]})")
    heads = {}
    for name, f in fields.items():
        host_shape, dtype = f.host_layout(state.sizes)
        got = stored[name]
        head = f.live is not None and got.ndim == len(host_shape) and got.shape[1:] == host_shape[1:] \
            and got.shape[0] <= host_shape[0]
        if got.dtype != dtype or not (got.shape == host_shape or head):
            raise UserError(f"{path}: {name}: has shape {got.shape} {got.dtype}, the simulation "
                            f"{host_shape} {dtype}")
        heads[name] = got.shape[0] if got.shape != host_shape else None
        if got.dtype.kind == "f" and f.values != "any":
            _check_finite(path, name, got, infinite_ok=f.values == "depth")
    for name, f in fields.items():
        if f.bounds is not None:
            count = _count(path, stored, name, fields[f.bounds].shape(state.sizes)[0], f.bounds)
            for live_name, g in fields.items():
                if g.live == name and stored[live_name].shape[0] != count:
                    raise UserError(f"{path}: {name}: is {count}, but {live_name} holds "
                                    f"{stored[live_name].shape[0]} entries")
    for name, f in fields.items():
        got = stored[name]
        if f.values == "kinds" and got.size and (got.min() < 0 or got.max() >= len(FOAM_KINDS)):
            raise UserError(f"{path}: {name}: holds foam kinds in [{got.min()}, {got.max()}], outside "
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


def _check_finite(path: Path, name: str, got: np.ndarray, infinite_ok: bool) -> None:
    if not got.size:
        return
    lo, hi = got.min(), got.max()        # min/max propagate NaN: two passes, no temporaries
    if (not np.isnan(hi) and lo > -np.inf) if infinite_ok else (np.isfinite(lo) and np.isfinite(hi)):
        return
    bad = ~np.isfinite(got) if not infinite_ok else ~(np.isfinite(got) | (got == np.inf))
    raise UserError(f"{path}: {name}: {int(np.count_nonzero(bad))} of {got.size} values are "
                    f"{'NaN or -inf' if infinite_ok else 'not finite'}")
