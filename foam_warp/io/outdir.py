"""The output folder: what may be written into, replaced (``--overwrite``) or resumed (``--resume``).

A folder holds an earlier foam_warp run when its ``run.json`` (a regular file) is a foam_warp
manifest (:func:`foam_warp.io.manifest.read_manifest`). ``--overwrite`` replaces only such a
folder and removes only the files that run wrote: the files its manifest lists
(``outputs.files``) and, for every frame the run planned or recorded, the per-frame files of its
patterns (``outputs.per_frame``: frame layers, maps, previews, checkpoints), plus the temporary
files a killed writer of that run left in those folders. It never goes through a symbolic link
(a ``frames`` link pointing out of the folder is left alone with everything behind it), never
removes anything else and refuses ``/`` and the home folder outright. A run refuses to start
when one of its folders (``frames``, ``maps``, ``preview``, ``checkpoints``) is a link.

The earlier run's ``run.json`` and ``frames.jsonl`` are read defensively
(``foam_warp.io.manifest``): ``--overwrite`` removes what the readable parts name (a damaged
``frames.jsonl`` or a value of the wrong type in ``run.json`` only leaves more files behind),
while ``--resume``, which continues from them, refuses a run whose scene or records it cannot read.
"""
from __future__ import annotations

import os
import re
import stat
from pathlib import Path

from ..scene.errors import UserError
from .atomic import remove_stale_temps
from .manifest import (RECORDS, RESUME_KEYS, RUN_JSON, read_manifest, read_records, summary_strings, summary_value,
                       to_jsonable)

RUN_FOLDERS = ("frames", "maps", "preview", "checkpoints")
_MAX_REPORTED = 6
_FRAME_PATTERN = re.compile(r"[^{}]*\{frame(:0?[1-9]?d)?\}[^{}]*")


def earlier_run(out_dir: Path) -> dict | None:
    """The manifest of the earlier foam_warp run in ``out_dir``, or None."""
    path = Path(out_dir) / RUN_JSON
    try:
        if not stat.S_ISREG(os.lstat(path).st_mode):
            return None
    except OSError:
        return None
    return read_manifest(path)


def _refuse_system_folders(out_dir: Path, what: str) -> None:
    real = Path(os.path.realpath(out_dir))
    if real == Path(real.anchor) or real == Path(os.path.realpath(Path.home())):
        raise UserError(f"output.dir: {what} refuses {out_dir} (the root or home folder)")


def prepare(scene, overwrite: bool, resume: bool) -> int | None:
    """Checks ``scene.output.dir`` before anything is simulated. Returns the checkpoint frame to
    resume from (``resume``), else None; with ``overwrite`` removes the earlier run's files."""
    from ..checkpoint import list_checkpoints

    out_dir = Path(scene.output.dir)
    if overwrite and resume:
        raise UserError("--overwrite and --resume exclude each other")
    if os.path.lexists(out_dir) and not out_dir.is_dir():
        raise UserError(f"output.dir: {out_dir} exists and is not a folder")
    for name in RUN_FOLDERS:   # the run writes into these: never through a link, never onto a file
        if (out_dir / name).is_symlink():
            raise UserError(f"output.dir: {out_dir / name} is a link (to {os.readlink(out_dir / name)}); "
                            "foam_warp writes and removes files there only in a real folder")
        if os.path.lexists(out_dir / name) and not (out_dir / name).is_dir():
            raise UserError(f"output.dir: {out_dir / name} is a file, where the run writes a folder of that name; "
                            "move it away")
    if resume:
        doc = earlier_run(out_dir)
        if doc is None:
            raise UserError(f"output.dir: --resume: {out_dir} holds no earlier foam_warp run ({RUN_JSON}); "
                            "run without --resume to start one there")
        old_scene = doc.get("scene")
        if not isinstance(old_scene, dict):
            raise UserError(f"{out_dir / RUN_JSON}: scene: is {type(old_scene).__name__}, not a mapping, so --resume "
                            "cannot tell the run's scene; run again with --overwrite to start over")
        changed = scene_changes(old_scene, to_jsonable(scene.resolved_dict()))
        if changed:
            raise UserError(f"output.dir: --resume: the scene differs from the run in {out_dir}: "
                            + "; ".join(changed[:_MAX_REPORTED]) + (" ..." if len(changed) > _MAX_REPORTED else ""))
        checkpoints = list_checkpoints(out_dir)
        if not checkpoints:
            raise UserError(f"output.dir: --resume: no checkpoint in {out_dir / 'checkpoints'} "
                            "(output.checkpoint_every was 0, or no checkpoint was reached); run again with "
                            "--overwrite to start over")
        frame = max(checkpoints)
        recorded = {r["frame"] for r in read_records(out_dir / RECORDS, required=RESUME_KEYS)}
        layers = "frames/{frame:04d}.usdc" in summary_strings(doc, "outputs.per_frame")
        for f in range(1, frame + 1):
            if f not in recorded or (layers and not (out_dir / "frames" / f"{f:04d}.usdc").is_file()):
                raise UserError(f"output.dir: --resume: frame {f} of {out_dir}, before its checkpoint of frame "
                                f"{frame}, is missing; run again with --overwrite")
        return frame
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not overwrite:
            raise UserError(f"output.dir: {out_dir} exists and is not empty; pass --overwrite to replace an "
                            "earlier run there, or --out to write elsewhere")
        _refuse_system_folders(out_dir, "--overwrite")
        doc = earlier_run(out_dir)
        if doc is None:
            raise UserError(f"output.dir: --overwrite: {out_dir} is not the output of an earlier foam_warp run "
                            f"(no foam_warp {RUN_JSON}); it replaces only such folders")
        remove_run_files(out_dir, doc)
    return None


def scene_changes(old, new, prefix: str = "") -> list[str]:
    """``key (old -> new)`` for every key whose value differs (``output.dir`` is not compared)."""
    if prefix == "output.dir":
        return []
    if isinstance(old, dict) and isinstance(new, dict):
        out = []
        for k in sorted(set(old) | set(new)):
            key = f"{prefix}.{k}" if prefix else str(k)
            if k not in old or k not in new:
                out.append(f"{key} ({'absent' if k not in old else old[k]!r} -> {'absent' if k not in new else new[k]!r})")
            else:
                out += scene_changes(old[k], new[k], key)
        return out
    return [] if old == new else [f"{prefix} ({old!r} -> {new!r})"]


def run_frames(out_dir: Path, doc: dict) -> int:
    """The last frame the run in ``out_dir`` planned or recorded (what of each can be read, up to
    ``time.frames``' bound)."""
    from ..scene.fields import MAX_FRAMES

    planned = min(max(summary_value(doc, "scene.time.frames", int, 0), 0), MAX_FRAMES)
    records = read_records(Path(out_dir) / RECORDS, strict=False)
    return max([planned] + [r["frame"] for r in records])


def remove_run_files(out_dir: Path, doc: dict, after_frame: int = 0, keep_usd_frames: bool = False) -> None:
    """Removes the files of the run ``doc`` describes: its per-frame files of frames > ``after_frame``
    (frame layers too unless ``keep_usd_frames``) and, when ``after_frame`` is 0, its run files,
    its writers' temporary files and the run's folders left empty."""
    out_dir = Path(out_dir)
    patterns = [p for p in summary_strings(doc, "outputs.per_frame")
                if _is_frame_pattern(p) and not (keep_usd_frames and p.endswith(".usdc"))]
    frames = run_frames(out_dir, doc)
    listed = summary_strings(doc, "outputs.files")
    # Every run writes its records: they go even when the list of its files is unreadable, so
    # that the next run does not append to them.
    files = [] if after_frame else [rel for rel in {*listed, RECORDS} if rel != RUN_JSON]
    # The stages first, so that nothing names the frames while they go; run.json last, so that an
    # --overwrite killed on the way still finds an earlier run to replace when it is run again.
    for rel in sorted(files, key=lambda rel: not rel.endswith(".usda")):
        unlink_inside(out_dir, rel)
    for frame in range(after_frame + 1, frames + 1):
        for p in patterns:
            unlink_inside(out_dir, p.format(frame=frame))
    if after_frame:
        return
    for folder in (out_dir, *(out_dir / f for f in RUN_FOLDERS)):
        if _real_dir(folder):
            remove_stale_temps(folder)
    if RUN_JSON in listed:
        unlink_inside(out_dir, RUN_JSON)
    for f in RUN_FOLDERS:
        folder = out_dir / f
        if _real_dir(folder) and not any(folder.iterdir()):
            folder.rmdir()


def _is_frame_pattern(pattern: str) -> bool:
    """Whether ``pattern`` names a file per frame the way ``outputs.per_frame`` does: one
    ``{frame:04d}`` field (or ``{frame}``, a width of at most 9), no other."""
    return _FRAME_PATTERN.fullmatch(pattern) is not None


def _real_dir(path: Path) -> bool:
    try:
        return stat.S_ISDIR(os.lstat(path).st_mode)
    except OSError:
        return False


def unlink_inside(root: Path, rel: str) -> bool:
    """Removes the regular file ``root/rel`` if no component of ``rel`` is a link (or ``..``);
    returns whether it removed one."""
    parts = Path(rel).parts
    if not parts or Path(rel).is_absolute() or any(p in ("..", ".") for p in parts):
        return False
    cur = Path(root)
    for p in parts[:-1]:
        cur = cur / p
        if not _real_dir(cur):
            return False
    target = cur / parts[-1]
    try:
        if not stat.S_ISREG(os.lstat(target).st_mode):
            return False
    except OSError:
        return False
    target.unlink()
    return True
