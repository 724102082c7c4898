"""Scene documents for the scene-file families: the base and rich scenes, paths into a document,
the random edits of the mutation families, and :func:`scene_case`, which wraps a document or
text into a :class:`~benchmarks.fuzz_cases.common.Case`.

One place for building and editing scenes, so the families read as lists of variants.
"""
from __future__ import annotations

import copy
import random

import yaml

from .common import BASE_TEXT, Case


def base_doc() -> dict:
    return yaml.safe_load(BASE_TEXT)


def rich_doc() -> dict:
    """A scene using every section (solids of each shape and motion, an emitter, a vortex),
    still tiny; it runs in a few seconds. The mutation families edit it."""
    return {
        "version": 1, "name": "rich", "seed": 3,
        "time": {"dt": 0.02, "fps": 25, "frames": 2, "cfl": 1.0},
        "domain": {"lower": [0, 0, 0], "upper": [0.5, 0.5, 0.5], "resolution": 8},
        "fluid": {"transfer": "flip", "flip_ratio": 0.97, "particles_per_cell": 2, "gravity": [0, -9.81, 0],
                  "blocks": [{"shape": "box", "lower": [0, 0, 0], "upper": [0.5, 0.2, 0.5]},
                             {"shape": "sphere", "center": [0.35, 0.3, 0.35], "radius": 0.05}]},
        "pressure": {"preconditioner": "mg", "tolerance": 1e-4, "max_iterations": 200},
        "solids": [
            {"name": "crate", "shape": "box", "center": [0.1, 0.35, 0.1], "size": [0.08, 0.08, 0.08]},
            {"shape": "sphere", "center": [0.4, 0.4, 0.12], "radius": 0.04,
             "motion": {"type": "keyframes", "keyframes": [{"time": 0, "position": [0.4, 0.4, 0.12]},
                                                           {"time": 1, "position": [0.4, 0.35, 0.15],
                                                            "rotation_deg": [0, 30, 0]}]}},
            {"shape": "cylinder", "center": [0.25, 0.35, 0.25], "radius": 0.03, "height": 0.1, "axis": [1, 0, 0],
             "motion": {"type": "rotate", "angular_velocity": 2.0}},
        ],
        "emitters": [{"shape": "sphere", "center": [0.25, 0.42, 0.1], "radius": 0.03, "velocity": [0, -0.5, 0],
                      "rate": 0.001, "start": 0.0, "stop": 1.0}],
        "forces": [{"type": "vortex", "center": [0.25, 0.25, 0.25], "axis": [0, 1, 0], "strength": 0.01,
                    "softening": 0.01}],
        "camera": {"position": [0.25, 0.45, 1.4], "look_at": [0.25, 0.15, 0.25], "up": [0, 1, 0], "fov_deg": 45,
                   "near": 0.05, "far": 20},
        "screen": {"resolution": [40, 30], "spacing": 2.0, "particle_radius": None,
                   "filter": {"alpha": 12.0, "eta": 0.05, "max_size": 15}},
        "foam": {"enabled": True, "every_step": False, "rate": 1.0e6, "acceleration": [1.0, 10.0],
                 "curvature": [0.0, 0.5], "weber": [12.0, 150.0], "max_particles": 2000, "lifetime": [1.5, 3.0]},
        "denoiser": {"kind": "adaptive", "checkpoint": "default"},
        "output": {"usd": True, "maps": False, "preview": False, "checkpoint_every": 0},
    }


def dump(doc) -> str:
    """YAML text of ``doc``; non-finite floats, -0.0, huge ints and control characters (escaped)
    come through as YAML reads them back."""
    return yaml.safe_dump(doc, sort_keys=False, default_flow_style=None, width=1 << 30, allow_unicode=False)


def paths(doc, prefix=()) -> list[tuple]:
    """Every path into ``doc`` (keys and list indices), containers and leaves, root excluded."""
    out = []
    items = doc.items() if isinstance(doc, dict) else enumerate(doc) if isinstance(doc, list) else ()
    for k, v in items:
        out.append(prefix + (k,))
        out.extend(paths(v, prefix + (k,)))
    return out


def get(doc, path):
    for k in path:
        doc = doc[k]
    return doc


def put(doc, path, value) -> None:
    """Sets ``path`` (creating mappings on the way; a list index past the end appends)."""
    for k in path[:-1]:
        if isinstance(doc, dict):
            doc = doc.setdefault(k, {})
        else:
            doc = doc[k]
    last = path[-1]
    if isinstance(doc, list) and isinstance(last, int) and last >= len(doc):
        doc.append(value)
    else:
        doc[last] = value


def delete(doc, path) -> None:
    del get(doc, path[:-1])[path[-1]]


def is_number(v) -> bool:
    return isinstance(v, (int, float)) and not isinstance(v, bool)


EXTREMES = [0, -0.0, 1e-300, -1e-300, 1e300, -1e300, float("nan"), float("inf"), float("-inf"), 2**63, -2**63,
            10**30, -1, -7, 2**31 - 1, 2**31, 5e-324, 1.7976931348623157e308, 3.5e38, 1e-45]
SWAPS = ["text", "0.5", "", 7, 1.5, True, False, None, [], {}, [1, 2], [[0.1, 0.2, 0.3]], {"x": 1}, "nan", "1e9"]
CONTROL = ["a\x00b", "\x1b[31mred", "tab\there", "line\nbreak", "\x7f", "bell\x07", "\u202egnp.", "\ud800", "\x85x"]


def numeric_paths(doc):
    return [p for p in paths(doc) if is_number(get(doc, p))]


def mutate(doc: dict, rng: random.Random, ops: int) -> list[str]:
    """Applies ``ops`` random edits to ``doc``; returns their descriptions."""
    done = []
    for _ in range(ops):
        kind = rng.choice(["delete", "swap", "extreme", "extreme", "control", "unknown", "long_list", "nest"])
        every = paths(doc)
        if not every:
            break
        path = rng.choice(every)
        where = ".".join(map(str, path))
        if kind == "delete":
            delete(doc, path)
            done.append(f"del {where}")
        elif kind == "swap":
            value = rng.choice(SWAPS)
            put(doc, path, copy.deepcopy(value))
            done.append(f"{where}={value!r}")
        elif kind == "extreme":
            numeric = numeric_paths(doc)
            if numeric:
                path = rng.choice(numeric)
                value = rng.choice(EXTREMES)
                put(doc, path, value)
                done.append(f"{'.'.join(map(str, path))}={value!r}")
        elif kind == "control":
            value = rng.choice(CONTROL)
            strings = [p for p in every if isinstance(get(doc, p), str)]
            path = rng.choice(strings) if strings and rng.random() < 0.7 else path
            put(doc, path, value)
            done.append(f"{'.'.join(map(str, path))}={value!r}")
        elif kind == "unknown":
            maps = [()] + [p for p in every if isinstance(get(doc, p), dict)]
            at = rng.choice(maps)
            name = rng.choice(["colour", "extra", "__class__", "dtt", "Name", "x" * 200])
            put(doc, at + (name,), rng.choice(SWAPS[:6]))
            done.append(f"{'.'.join(map(str, at + (name,)))} (unknown key)")
        elif kind == "long_list":
            n = rng.choice([4, 100, 1025, 20000])
            put(doc, path, [rng.random() for _ in range(n)])
            done.append(f"{where}=[{n} numbers]")
        else:
            depth = rng.choice([5, 33, 200])
            value = 1.0
            for _ in range(depth):
                value = [value] if rng.random() < 0.5 else {"a": value}
            put(doc, path, value)
            done.append(f"{where}=({depth} deep)")
    return done


def scene_case(family: str, variant: str, expect: str, doc_or_text, args=(), files=None, scene: str = "scene.yaml",
               **kw) -> Case:
    text = doc_or_text if isinstance(doc_or_text, (str, bytes)) else dump(doc_or_text)
    args = list(args) if "--out" in args else [*args, "--out", kw.get("out", "out")]
    return Case(family, variant, expect, [scene, *args], files={scene: text, **(files or {})}, **kw)


def edited(doc, *edits):
    for path, value in edits:
        put(doc, tuple(path.split(".")) if isinstance(path, str) else path, value)
    return doc
