"""``run.json``: what a run was (resolved scene, hash, versions, device) and what it did.

Rewritten atomically after every frame (DESIGN.md section 5), so a reader always finds a
complete JSON document describing the frames written so far. Values are made plain JSON
here: numpy scalars and arrays become numbers and lists, paths strings, and non-finite
floats (a diverged residual) the strings ``"NaN"``, ``"Infinity"`` and ``"-Infinity"``,
since JSON has no literal for them.
"""
from __future__ import annotations

import datetime as _dt
import functools
import math
import platform
import sys
from enum import Enum
from importlib import metadata
from pathlib import Path, PurePath
from typing import Any

from .atomic import atomic_write_json

FORMAT = "foam_warp.run/1"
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
