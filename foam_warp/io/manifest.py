"""The manifest of a run: ``run.json`` (what the run is) and ``frames.jsonl`` (what each frame did).

``run.json`` is a small summary (resolved scene, hash, versions, device, the files the run
writes, per-stage timings and solver totals), written atomically when the run starts and
when it ends (DESIGN.md section 5). ``frames.jsonl`` holds one JSON object per line, one line
per complete frame, appended as each frame's files are complete: its cost does not grow with
the frame count. An append is not a rename: a process killed in the middle of one leaves a
torn last line, which :func:`read_records` skips (the frame it described is not complete).
Values are made plain JSON here: numpy scalars and arrays become numbers and lists, paths
strings, and non-finite floats (a diverged residual) the strings ``"NaN"``, ``"Infinity"`` and
``"-Infinity"``, since JSON has no literal for them.
"""
from __future__ import annotations

import datetime as _dt
import functools
import json
import math
import os
import platform
import sys
from enum import Enum
from importlib import metadata
from pathlib import Path, PurePath
from typing import Any

from .atomic import atomic_write_json, atomic_write_text

FORMAT = "foam_warp.run/2"
RUN_JSON = "run.json"
RECORDS = "frames.jsonl"
DISTRIBUTIONS = ("foam_warp", "warp-lang", "numpy", "torch", "usd-core", "OpenEXR", "pydantic", "PyYAML")
_RESERVED = ("format", "created_at", "updated_at", "scene", "scene_hash", "device", "versions",
             "stage_timings", "solver", "counts")
_created_at: dict[str, str] = {}


def package_versions() -> dict[str, str | None]:
    """Installed versions of foam_warp's dependencies (None if absent) and of Python and the OS.

    Read once per process from the installed distributions' metadata, so nothing (torch,
    pxr) is imported.
    """
    return dict(_read_versions())


@functools.lru_cache(maxsize=1)
def _read_versions() -> dict[str, str | None]:
    versions: dict[str, str | None] = {}
    for dist in DISTRIBUTIONS:
        try:
            versions[dist] = metadata.version(dist)
        except metadata.PackageNotFoundError:
            versions[dist] = None
    versions["python"] = platform.python_version()
    versions["python_implementation"] = platform.python_implementation()
    versions["platform"] = platform.platform()
    versions["machine"] = platform.machine()
    return versions


def to_jsonable(obj: Any) -> Any:
    """``obj`` as plain JSON types (see the module docstring for the conversions)."""
    if obj is None or isinstance(obj, (bool, str)):
        return obj
    if isinstance(obj, Enum):
        return to_jsonable(obj.value)
    if isinstance(obj, int):
        return int(obj)
    if isinstance(obj, float):
        if math.isfinite(obj):
            return float(obj)
        return "NaN" if math.isnan(obj) else ("Infinity" if obj > 0 else "-Infinity")
    if isinstance(obj, PurePath):
        return str(obj)
    if isinstance(obj, dict):
        return {str(k): to_jsonable(v) for k, v in obj.items()}
    if isinstance(obj, (list, tuple, set, frozenset)):
        return [to_jsonable(v) for v in obj]
    np = sys.modules.get("numpy")
    if np is not None:
        if isinstance(obj, np.ndarray):
            return to_jsonable(obj.tolist())
        if isinstance(obj, np.generic):
            return to_jsonable(obj.item())
    if hasattr(obj, "model_dump"):
        return to_jsonable(obj.model_dump(mode="json"))
    raise TypeError(f"run.json: cannot store a value of type {type(obj).__name__}")


def _now() -> str:
    return _dt.datetime.now(_dt.timezone.utc).isoformat(timespec="seconds")


def write_manifest(path: str | Path, scene_resolved: dict, scene_hash: str, device: str,
                   stage_timings: dict, solver_stats: dict | list, counts: dict | list,
                   extra: dict | None = None) -> dict:
    """Writes ``run.json`` at ``path`` atomically and returns the document written.

    ``scene_resolved``: the scene after defaults and overrides; ``scene_hash``: its hash;
    ``device``: the device the run used; ``stage_timings``: per-stage wall times (ms);
    ``solver_stats``: pressure iterations and residuals; ``counts``: particle and foam counts
    per frame; ``extra``: further top-level keys (it may not reuse the keys above).
    ``created_at`` is the first write of this path by this process, ``updated_at`` now (UTC).
    """
    path = Path(path)
    extra = dict(extra or {})
    clash = sorted(set(extra) & set(_RESERVED))
    if clash:
        raise ValueError(f"run.json: extra keys {clash} would overwrite the manifest's own")
    now = _now()
    created = _created_at.setdefault(str(path.resolve()), now)
    doc = {
        "format": FORMAT,
        "created_at": created,
        "updated_at": now,
        "scene_hash": scene_hash,
        "device": device,
        "versions": package_versions(),
        "scene": scene_resolved,
        "stage_timings": stage_timings,
        "solver": solver_stats,
        "counts": counts,
        **extra,
    }
    doc = to_jsonable(doc)
    path.parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(path, doc)
    return doc


def read_manifest(path: str | Path) -> dict | None:
    """The ``run.json`` document at ``path`` if it is one written by foam_warp (its ``format``),
    else None (missing, unreadable, not JSON, another program's file)."""
    try:
        doc = json.loads(Path(path).read_text(encoding="utf-8"))
    except (OSError, UnicodeDecodeError, ValueError):
        return None
    if not isinstance(doc, dict) or not str(doc.get("format", "")).startswith("foam_warp.run/"):
        return None
    return doc


def append_record(path: str | Path, record: dict) -> None:
    """Appends ``record`` as one line of strict JSON to ``path`` and flushes it to disk."""
    line = json.dumps(to_jsonable(record), allow_nan=False) + "\n"
    with open(path, "a", encoding="utf-8", newline="\n") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


def read_records(path: str | Path) -> list[dict]:
    """The records of ``path`` in order; a torn last line (a killed append) is left out."""
    try:
        text = Path(path).read_text(encoding="utf-8")
    except FileNotFoundError:
        return []
    lines = text.split("\n")
    if lines and lines[-1] == "":
        lines.pop()
    elif lines:
        lines.pop()          # no newline: the append was cut off
    return [json.loads(line) for line in lines]


def keep_records(path: str | Path, last_frame: int) -> list[dict]:
    """Rewrites ``path`` atomically with the records of frames ``<= last_frame``; returns them."""
    kept = [r for r in read_records(path) if int(r["frame"]) <= last_frame]
    atomic_write_text(path, "".join(json.dumps(r, allow_nan=False) + "\n" for r in kept))
    return kept
