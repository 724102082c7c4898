"""The manifest of a run: ``run.json`` (what the run is) and ``frames.jsonl`` (what each frame did).

``run.json`` is a small summary (resolved scene, hash, versions, device, the files the run
writes, per-stage timings and solver totals), written atomically when the run starts and
when it ends (docs/design.md#run-records). ``frames.jsonl`` holds one JSON object per line, one line
per complete frame, appended as each frame's files are complete: its cost does not grow with
the frame count. An append is not a rename: a process killed in the middle of one leaves a
torn last line, which :func:`read_records` skips (the frame it described is not complete).
Values are made plain JSON here: numpy scalars and arrays become numbers and lists, paths
strings, and non-finite floats (a diverged residual) the strings ``"NaN"``, ``"Infinity"`` and
``"-Infinity"``, since JSON has no literal for them.

Both files are read defensively: another program or a careless edit may have changed them.
:func:`summary_value` gives a ``run.json`` value only if it has the type expected, and
:func:`read_records` checks every line (JSON, an object, its keys' types: ``RECORD_KEYS``),
refusing a damaged file with one line that names it, the line and the reason (or leaving the
damaged lines out, for a reader that only needs what it can get).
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

from ..scene.errors import UserError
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
    except (OSError, UnicodeDecodeError, ValueError, RecursionError):
        return None
    if not isinstance(doc, dict) or not str(doc.get("format", "")).startswith("foam_warp.run/"):
        return None
    return doc


def summary_value(doc, key: str, kind, default=None):
    """The value at the dotted ``key`` of a ``run.json`` document if it is a ``kind`` (a type or
    a tuple of types; ``int`` excludes ``bool``), else ``default``: a missing key and a value of
    the wrong type read alike."""
    value = doc
    for part in key.split("."):
        if not isinstance(value, dict) or part not in value:
            return default
        value = value[part]
    if not isinstance(value, kind) or (isinstance(value, bool) and bool not in _types(kind)):
        return default
    return value


def summary_strings(doc, key: str) -> list[str]:
    """The strings of the list at ``key`` of a ``run.json`` document (none if it is not a list)."""
    return [v for v in summary_value(doc, key, list, []) if isinstance(v, str)]


def _types(kind) -> tuple:
    return kind if isinstance(kind, tuple) else (kind,)


def append_record(path: str | Path, record: dict) -> None:
    """Appends ``record`` as one line of strict JSON to ``path`` and flushes it to disk."""
    line = json.dumps(to_jsonable(record), allow_nan=False) + "\n"
    with open(path, "a", encoding="utf-8", newline="\n") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


_NON_FINITE = {"NaN": math.nan, "Infinity": math.inf, "-Infinity": -math.inf}
RECORD_KEYS = {"frame": "count", "particles": "count", "pressure_iterations": "counts",
               "pressure_residuals": "numbers", "pressure_failures": "count", "foam": "object"}
"""The keys of a frame record that runs read back, by kind: ``count`` an integer >= 0, ``counts``
a list of them, ``numbers`` a list of numbers (the non-finite ones as the strings of
:func:`to_jsonable`, read back as floats), ``object`` a JSON object."""
RESUME_KEYS = ("frame", "particles", "pressure_iterations", "pressure_residuals", "pressure_failures")
"""The keys a resumed run reads from the records of the frames before its checkpoint."""


def read_records(path: str | Path, strict: bool = True, required=("frame",)) -> list[dict]:
    """The records of ``path`` in order; a torn last line (a killed append) is left out.

    A line that is not a record (not UTF-8 or JSON, not an object, lacking a key of ``required``,
    a key of :data:`RECORD_KEYS` of the wrong type, a frame past ``time.frames``' bound) raises
    UserError naming the file, the line and the reason; with ``strict=False`` it is left out."""
    return [record for _, record in _record_lines(path, strict, required)]


def keep_records(path: str | Path, last_frame: int) -> list[dict]:
    """Rewrites ``path`` atomically with the records of frames ``<= last_frame`` (their lines as
    they were); returns them."""
    kept = [(line, r) for line, r in _record_lines(path, True, ("frame",)) if r["frame"] <= last_frame]
    atomic_write_text(path, "".join(line + "\n" for line, _ in kept))
    return [r for _, r in kept]


def _record_lines(path, strict: bool, required) -> list[tuple[str, dict]]:
    """``(line, record)`` of every complete line of ``path`` (see :func:`read_records`)."""
    try:
        data = Path(path).read_bytes()
    except FileNotFoundError:
        return []
    except OSError as e:
        if not strict:
            return []
        raise UserError(f"{path}: cannot be read ({e.strerror or e})") from None
    lines = data.split(b"\n")
    lines.pop()          # after the last newline: empty, or an append that was cut off
    out = []
    for number, raw in enumerate(lines, 1):
        try:
            line = raw.decode("utf-8")
            record = _record(json.loads(line), required)
        except (UnicodeDecodeError, ValueError, RecursionError) as e:
            if strict:
                reason = ("not UTF-8" if isinstance(e, UnicodeDecodeError) else
                          "not JSON (nested too deeply)" if isinstance(e, RecursionError) else
                          f"not JSON ({e.msg} at column {e.colno})" if isinstance(e, json.JSONDecodeError) else str(e))
                raise UserError(f"{path}: line {number}: {reason}") from None
            continue
        out.append((line, record))
    return out


def _record(value, required) -> dict:
    """``value`` as a frame record, or ValueError saying why it is not one."""
    from ..scene.fields import MAX_FRAMES

    if not isinstance(value, dict):
        raise ValueError(f"a frame record is a JSON object, this line holds {_json_kind(value)}")
    for key in required:
        if key not in value:
            raise ValueError(f"a frame record needs '{key}'")
    record = dict(value)
    for key, kind in RECORD_KEYS.items():
        if key not in value:
            continue
        v = value[key]
        if kind == "object":
            ok = isinstance(v, dict)
        elif kind == "count":
            ok = _is_count(v)
        else:
            ok = isinstance(v, list) and all(_is_count(x) if kind == "counts" else _is_number(x) for x in v)
        if not ok:
            raise ValueError(f"'{key}' must be {_KIND_TEXT[kind]}, not {_json_kind(v)}")
        if kind == "numbers":
            record[key] = [_NON_FINITE.get(x, x) if isinstance(x, str) else x for x in v]
    if "frame" in record and not 1 <= record["frame"] <= MAX_FRAMES:
        raise ValueError(f"'frame' must lie in [1, {MAX_FRAMES}], not {record['frame']}")
    return record


_KIND_TEXT = {"object": "a JSON object", "count": "an integer >= 0", "counts": "a list of integers >= 0",
              "numbers": "a list of numbers"}


def _is_count(v) -> bool:
    return isinstance(v, int) and not isinstance(v, bool) and v >= 0


def _is_number(v) -> bool:
    return (isinstance(v, (int, float)) and not isinstance(v, bool)) or (isinstance(v, str) and v in _NON_FINITE)


def _json_kind(v) -> str:
    if isinstance(v, bool) or v is None:
        return json.dumps(v)
    if isinstance(v, (int, float)):
        return f"the number {v!r}"
    if isinstance(v, str):
        return f"the string {v[:40]!r}"
    return "a list" if isinstance(v, list) else "an object"
