"""The case generators of ``benchmarks.fuzz``: hostile scenes, damaged caches, records, restart
checkpoints and denoiser checkpoints, each with the outcome the README promises for it.

A generator takes a seeded ``random.Random`` and returns a :class:`Case`: the files to write into
the case's folder (``setup``), the command-line arguments, the folder the run writes (``out``)
and what is expected (``expect``, a key of :data:`EXPECT`). Families with a list of named
variants draw them in a seeded order, so a small run covers different variants per seed; the
mutation families draw their edits freshly per case. Everything runs on the tiny scene of
``tests/tiny_scenes.py`` (8 cells, a few frames), so a case that runs takes seconds.
"""
from __future__ import annotations

import copy
import importlib.util
import io
import json
import random
import shutil
import struct
import threading
import zipfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import yaml

ROOT = Path(__file__).resolve().parents[1]
_spec = importlib.util.spec_from_file_location("_fuzz_tiny_scenes", ROOT / "tests" / "tiny_scenes.py")
_tiny = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(_tiny)

USER_FILE = "notes.txt"
"""A file of the user's own, put into every earlier run's folder: no run may touch it."""

BASE_FRAMES = 3
BASE_TEXT = (_tiny.still_tank("tiny", BASE_FRAMES)
             .replace("foam: {enabled: false}\n", "foam: {enabled: true, max_particles: 2000}\n")
             + "screen: {resolution: [40, 30]}\n"
             + "output: {usd: true, checkpoint_every: 2}\n")
"""The scene of the earlier run the damaged-file cases copy: TINY with foam on (``--water-from``
needs it), 40x30 maps and a checkpoint at frame 2, so that ``--resume`` simulates frame 3."""
BASE_SCENE = "base.yaml"
BASE_RUN = "run"
CHECKPOINT = f"checkpoints/{2:04d}.npz"

EXPECT = {
    "refuse": "exit 2: one line 'error: ...', nothing simulated, nothing touched",
    "run": "exit 0: stderr holds only 'warning: ' / 'note: ' lines",
    "warn": "exit 0 and at least one 'warning: ' line",
    "refuse_or_warn": "refuse, or run with at least one 'warning: ' line",
    "clean": "refuse or run",
    "clean3": "refuse, run or a one-line blow-up (exit 3)",
    "midrun": "refuse, or exit 1 with one line 'error: ...' (a damaged cache frame found mid-run)",
    "midrun_or_run": "midrun, or run",
    "midrun_or_warn": "midrun, or run with at least one 'warning: ' line",
}
"""What a case may end with (checked by ``benchmarks.fuzz.judge``)."""

_ORDER_SEED = 0
"""The seed of the run: it orders each family's variants (:func:`_pick`)."""

EXITS = {"refuse": {2}, "run": {0}, "warn": {0}, "refuse_or_warn": {0, 2}, "clean": {0, 2}, "clean3": {0, 2, 3},
         "midrun": {1, 2}, "midrun_or_run": {0, 1, 2}, "midrun_or_warn": {0, 1, 2}}


@dataclass
class Case:
    family: str
    variant: str
    expect: str
    args: list                      # after "python -m foam_warp.run"; --device cpu is added
    out: str = "out"                # the folder the run writes, relative to the case's folder
    setup: Callable | None = None   # setup(folder, ctx, rng): writes the case's inputs
    files: dict = field(default_factory=dict)   # name -> str | bytes, written before setup
    needs_base: bool = False        # copies the earlier run (ctx.base_run) in


class Context:
    """What setups share: the earlier run's folder (made once) and a lock for pxr and torch."""

    def __init__(self, base_run: Path | None = None):
        self.base_run = base_run
        self.lock = threading.Lock()


def write_files(folder: Path, files: dict) -> None:
    for name, data in files.items():
        path = folder / name
        path.parent.mkdir(parents=True, exist_ok=True)
        if isinstance(data, str):
            path.write_bytes(data.encode("utf-8", "surrogatepass"))
        else:
            path.write_bytes(data)


def copy_run(ctx: Context, folder: Path, name: str = BASE_RUN) -> Path:
    """The earlier run, copied into ``folder/name``, with the user's own file in it."""
    target = folder / name
    shutil.copytree(ctx.base_run, target, symlinks=True)
    (target / USER_FILE).write_text("mine: no run may remove or change this\n")
    return target


# ---------------------------------------------------------------------------------------------
# Scene documents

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


def _numeric_paths(doc):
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
            numeric = _numeric_paths(doc)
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


# ---------------------------------------------------------------------------------------------
# Families. Each generator: (rng, k) -> Case, k counting this family's cases in the run.

LEADS = {
    "degenerate": ["keyframes_1e-300_apart", "coincident_mesh", "camera_near_1e-30", "spacing_tiny_preview",
                   "pressure_tolerance_1e-30", "foam_rate_1e300", "zero_box", "screen_1x1", "zero_cylinder_zero_axis"],
    "checkpoint": ["count_max_int", "frame_negative", "positions_float64", "positions_2d", "nan_positions",
                   "truncated_zip"],
    "denoiser": ["nan_weights", "kernel_100001", "truncated", "text_file"],
    "cache": ["truncated", "random_bytes", "root_garbage"],
    "records": ["jsonl_random_bytes", "scene_string"],
    "warnings": ["camera_looks_away", "camera_inside_solid", "foam_rate_zero"],
}
"""The variants the issue names, drawn first (in this order) whatever the seed; the rest follow
in the seeded order."""


def _variant_name(variant) -> str:
    return variant if isinstance(variant, str) else variant[0]


def _pick(rng: random.Random, variants: list, k: int, salt: str):
    """Variant k of a list: the family's :data:`LEADS`, then the others in an order shuffled by
    the run's seed."""
    lead = [next(v for v in variants if _variant_name(v) == name) for name in LEADS.get(salt, [])]
    rest = [v for v in variants if _variant_name(v) not in LEADS.get(salt, [])]
    random.Random(f"{salt}:{_ORDER_SEED}").shuffle(rest)
    order = lead + rest
    return order[k % len(order)]


def gen_mutation(rng, k):
    """1 to 4 random edits of the rich scene: deletions, type swaps, extreme numbers, control
    characters, unknown keys, long lists, deep nesting."""
    doc = rich_doc()
    done = mutate(doc, rng, rng.randint(1, 4))
    return scene_case("mutation", "; ".join(done)[:200], "clean3", doc)


def gen_extreme_number(rng, k):
    """One number of the rich scene set to an extreme (0, -0, 1e-300, 1e300, nan, inf, 2^63, ...)."""
    doc = rich_doc()
    path = rng.choice(_numeric_paths(doc))
    value = rng.choice(EXTREMES)
    put(doc, path, value)
    return scene_case("extreme_number", f"{'.'.join(map(str, path))}={value!r}", "clean3", doc)


def _alias_bomb():
    return "mystery:\n  a: &a [x, x, x, x, x, x, x, x, x, x]\n" + "".join(
        f"  {chr(98 + i)}: &{chr(98 + i)} [{', '.join(['*' + chr(97 + i)] * 10)}]\n" for i in range(9))


STRUCTURE = [
    ("deep_list", "refuse", lambda: BASE_TEXT + "deep: " + "[" * 20000 + "]" * 20000 + "\n"),
    ("deep_map", "refuse", lambda: BASE_TEXT + "deep: " + "{a: " * 400 + "1" + "}" * 400 + "\n"),
    ("deep_block_map", "refuse", lambda: BASE_TEXT + "deep:\n" + "".join(" " * i + "a:\n" for i in range(1, 300))
     + " " * 300 + "b: 1\n"),
    ("many_blocks", "refuse", lambda: BASE_TEXT.replace("blocks: [", "blocks: [" + "{lower: [0, 0, 0], upper: [0.1, 0.1, 0.1]}, " * 30000)),
    ("long_vector", "refuse", lambda: BASE_TEXT.replace("upper: [0.5, 0.5, 0.5]", "upper: [" + ", ".join(["0.5"] * 60000) + "]")),
    ("long_name", "refuse", lambda: BASE_TEXT.replace("name: tiny", "name: " + "n" * 500000)),
    ("long_key", "refuse", lambda: BASE_TEXT + "k" * 300000 + ": 1\n"),
    ("raw_control_char", "refuse", lambda: BASE_TEXT + "seed: 0\x01\n"),
    ("control_char_in_comment", "clean", lambda: BASE_TEXT + "# \x1b[2J cleared\n"),
    ("nul_byte", "refuse", lambda: BASE_TEXT.replace("name: tiny", "name: ti\x00ny")),
    ("escaped_control", "refuse", lambda: BASE_TEXT.replace("name: tiny", 'name: "ti\\x07ny"')),
    ("escaped_surrogate", "refuse", lambda: BASE_TEXT + 'output: {dir: "\\ud800"}\n'),
    ("not_utf8", "refuse", lambda: BASE_TEXT.encode() + b"# caf\xe9\xff\xfe\n"),
    ("utf16", "clean", lambda: BASE_TEXT.encode("utf-16")),
    ("bom", "clean", lambda: "\ufeff" + BASE_TEXT),
    ("empty_file", "refuse", lambda: ""),
    ("only_comment", "refuse", lambda: "# nothing here\n"),
    ("null_document", "refuse", lambda: "~\n"),
    ("top_level_list", "refuse", lambda: "- name: tiny\n- domain: {upper: [1, 1, 1]}\n"),
    ("top_level_scalar", "refuse", lambda: "42\n"),
    ("two_documents", "refuse", lambda: BASE_TEXT + "---\n" + BASE_TEXT),
    ("tab_indent", "refuse", lambda: BASE_TEXT + "extra:\n\tkey: 1\n"),
    ("unclosed_bracket", "refuse", lambda: BASE_TEXT.replace("[0.5, 0.5, 0.5]", "[0.5, 0.5, 0.5")),
    ("duplicate_key", "clean", lambda: BASE_TEXT + "seed: 1\nseed: 2\n"),
    ("alias_bomb", "refuse", lambda: BASE_TEXT + _alias_bomb()),
    ("recursive_alias", "refuse", lambda: BASE_TEXT + "loop: &l [*l]\n"),
    ("merge_key", "clean", lambda: BASE_TEXT.replace("domain: {upper", "base: &b {resolution: 8}\ndomain: {<<: *b, upper")),
    ("huge_int_text", "refuse", lambda: BASE_TEXT + "seed: " + "9" * 5000 + "\n"),
    ("huge_int", "refuse", lambda: BASE_TEXT + "seed: " + "9" * 300 + "\n"),
    ("python_tag", "refuse", lambda: BASE_TEXT.replace("name: tiny", "name: !!python/object/apply:os.system [echo pwned]")),
    ("binary_tag", "refuse", lambda: BASE_TEXT + "seed: !!binary aGVsbG8=\n"),
    ("timestamp", "refuse", lambda: BASE_TEXT + "seed: 2001-12-14\n"),
    ("oversized_file", "refuse", lambda: BASE_TEXT + "#" * (3 * 2**20) + "\n"),
    ("unknown_top_key", "refuse", lambda: BASE_TEXT + "colour: blue\n"),
    ("unknown_nested_key", "refuse", lambda: BASE_TEXT.replace("resolution: 8}", "resolution: 8, lowr: [0, 0, 0]}")),
    ("key_control_char", "refuse", lambda: BASE_TEXT + "se\x02ed: 1\n"),
    ("non_string_key", "refuse", lambda: BASE_TEXT + "[1, 2]: 3\n"),
    ("crlf", "run", lambda: BASE_TEXT.replace("\n", "\r\n")),
    ("random_bytes", "refuse", None),
]


def gen_structure(rng, k):
    """Scene files hostile in their structure: nesting, sizes, encodings, YAML features."""
    variant, expect, make = _pick(rng, STRUCTURE, k, "structure")
    if make is None:
        data = rng.randbytes(rng.choice([16, 4096]))
    else:
        data = make()
    return scene_case("structure", variant, expect, data)


# OBJ files: name -> text
COINCIDENT_OBJ = "v 0.2 0.3 0.2\nv 0.2 0.3 0.2\nv 0.2 0.3 0.2\nv 0.2 0.3 0.2\nf 1 2 3\nf 1 3 4\nf 2 3 4\n"
COLLINEAR_OBJ = "v 0 0 0\nv 0.05 0 0\nv 0.1 0 0\nf 1 2 3\n"
CUBE_OBJ = ("v -0.05 -0.05 -0.05\nv 0.05 -0.05 -0.05\nv 0.05 0.05 -0.05\nv -0.05 0.05 -0.05\n"
            "v -0.05 -0.05 0.05\nv 0.05 -0.05 0.05\nv 0.05 0.05 0.05\nv -0.05 0.05 0.05\n"
            "f 1 2 3 4\nf 5 8 7 6\nf 1 5 6 2\nf 2 6 7 3\nf 3 7 8 4\nf 5 1 4 8\n")
BROKEN_OBJS = {
    "empty": "",
    "no_faces": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\n",
    "index_out_of_range": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 9\n",
    "index_zero": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 0 1 2\n",
    "negative_index": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf -1 -2 -100\n",
    "huge_index": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 99999999999999999999999\n",
    "two_vertex_face": "v 0 0 0\nv 0.1 0 0\nf 1 2\n",
    "text_index": "v 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf a b c\n",
    "nan_vertex": "v 0 0 nan\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
    "overflow_vertex": "v 1e400 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
    "short_vertex": "v 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
    "latin1": "# caf\udce9\nv 0 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
    "binary": None,
    "far_away": "v 1e30 0 0\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
    "long_line": "v 0 0 0 " + "1 " * 200000 + "\nv 0.1 0 0\nv 0 0.1 0\nf 1 2 3\n",
}


def _mesh_doc(path, scale=None, center=(0.25, 0.35, 0.25)):
    doc = base_doc()
    solid = {"shape": "mesh", "path": path, "center": list(center)}
    if scale is not None:
        solid["scale"] = scale
    doc["solids"] = [solid]
    return doc


def _with(doc, *edits):
    for path, value in edits:
        put(doc, tuple(path.split(".")) if isinstance(path, str) else path, value)
    return doc


DEGENERATE = [
    ("zero_box", "refuse", lambda: _with(base_doc(), ("solids", [{"shape": "box", "center": [0.25, 0.35, 0.25], "size": [0, 0, 0]}]))),
    ("zero_sphere", "refuse", lambda: _with(base_doc(), ("solids", [{"shape": "sphere", "center": [0.25, 0.35, 0.25], "radius": 0}]))),
    ("zero_cylinder_zero_axis", "refuse", lambda: _with(base_doc(), ("solids", [
        {"shape": "cylinder", "center": [0.25, 0.35, 0.25], "radius": 0.05, "height": 0, "axis": [0, 0, 0]}]))),
    ("zero_fluid_box", "refuse", lambda: _with(base_doc(), ("fluid.blocks", [{"lower": [0.1, 0.1, 0.1], "upper": [0.1, 0.1, 0.1]}]))),
    ("zero_fluid_sphere", "refuse", lambda: _with(base_doc(), ("fluid.blocks", [{"shape": "sphere", "center": [0.2, 0.2, 0.2], "radius": 0}]))),
    ("zero_emitter", "refuse", lambda: _with(base_doc(), ("emitters", [{"shape": "box", "center": [0.25, 0.4, 0.25], "size": [0, 0, 0], "rate": 0.001}]))),
    ("screen_1x1", "refuse", lambda: _with(base_doc(), ("screen.resolution", [1, 1]))),
    ("screen_0x0", "refuse", lambda: _with(base_doc(), ("screen.resolution", [0, 0]))),
    ("coincident_mesh", "refuse", lambda: (_mesh_doc("coincident.obj"), {"coincident.obj": COINCIDENT_OBJ})),
    ("collinear_mesh", "clean", lambda: (_mesh_doc("collinear.obj"), {"collinear.obj": COLLINEAR_OBJ})),
    ("mesh_scale_tiny", "clean", lambda: (_mesh_doc("cube.obj", scale=1e-300), {"cube.obj": CUBE_OBJ})),
    ("mesh_is_folder", "refuse", lambda: (_mesh_doc("meshes"), {"meshes/keep.txt": "x"})),
    ("mesh_missing", "refuse", lambda: _mesh_doc("absent.obj")),
    ("camera_near_1e-30", "clean", lambda: _with(base_doc(), ("camera", {"near": 1e-30}))),
    ("camera_near_5e-324", "clean", lambda: _with(base_doc(), ("camera", {"near": 5e-324}))),
    ("camera_near_far_adjacent", "clean", lambda: _with(base_doc(), ("camera", {"near": 1.0, "far": 1.0000000000000002}))),
    ("camera_fov_tiny", "clean", lambda: _with(base_doc(), ("camera", {"fov_deg": 1e-300}))),
    ("camera_fov_179.9999", "clean", lambda: _with(base_doc(), ("camera", {"fov_deg": 179.99999999}))),
    ("camera_up_nearly_parallel", "clean", lambda: _with(base_doc(), ("camera", {
        "position": [0.25, 2, 0.25], "look_at": [0.25, 0, 0.2500001], "up": [0, 1, 0]}))),
    ("camera_up_tiny", "clean", lambda: _with(base_doc(), ("camera", {"up": [0, 1e-300, 0]}))),
    ("camera_position_far", "clean", lambda: _with(base_doc(), ("camera", {"position": [1e6, 1e6, 1e6], "far": 1e6}))),
    ("spacing_tiny_preview", "refuse", lambda: _with(base_doc(), ("screen.spacing", 1e-300), ("output.preview", True))),
    ("spacing_tiny", "clean", lambda: _with(base_doc(), ("screen.spacing", 1e-300))),
    ("preview_huge", "refuse", lambda: _with(base_doc(), ("screen.resolution", [8192, 8192]), ("screen.spacing", 1000),
                                             ("output.preview", True))),
    ("pressure_tolerance_1e-30", "refuse_or_warn", lambda: _with(base_doc(), ("pressure", {"tolerance": 1e-30}))),
    ("pressure_tolerance_5e-324", "refuse_or_warn", lambda: _with(base_doc(), ("pressure", {"tolerance": 5e-324, "max_iterations": 100000}))),
    ("keyframes_1e-300_apart", "refuse", lambda: _with(base_doc(), ("solids", [{"shape": "box", "size": [0.05, 0.05, 0.05], "motion": {
        "type": "keyframes", "keyframes": [{"time": 0, "position": [0.2, 0.35, 0.2]},
                                           {"time": 1e-300, "position": [0.3, 0.35, 0.3]}]}}]))),
    ("keyframes_emitter_1e-300_apart", "refuse", lambda: _with(base_doc(), ("emitters", [{"shape": "sphere", "radius": 0.02, "rate": 0.001,
        "motion": {"type": "keyframes", "keyframes": [{"time": 0, "position": [0.2, 0.4, 0.2]},
                                                      {"time": 1e-300, "position": [0.3, 0.4, 0.3]}]}}]))),
    ("keyframes_rotation_jump", "refuse_or_warn", lambda: _with(base_doc(), ("solids", [{"shape": "box", "size": [0.05, 0.05, 0.05], "motion": {
        "type": "keyframes", "keyframes": [{"time": 0, "position": [0.25, 0.35, 0.25]},
                                           {"time": 1e-12, "position": [0.25, 0.35, 0.25], "rotation_deg": [0, 1e6, 0]}]}}]))),
    ("foam_rate_1e300", "refuse_or_warn", lambda: _with(base_doc(), ("foam.rate", 1e300))),
    ("foam_rate_1.7e308", "refuse_or_warn", lambda: _with(base_doc(), ("foam.rate", 1.7976931348623157e308))),
    ("foam_capacity_huge", "refuse", lambda: _with(base_doc(), ("foam.max_particles", 10**18))),
    ("foam_lifetime_1e-300", "clean", lambda: _with(base_doc(), ("foam.lifetime", [1e-300, 1e-300]))),
    ("foam_lifetime_huge", "clean", lambda: _with(base_doc(), ("foam.lifetime", [1e300, 1e300]))),
    ("foam_ramps_collapsed", "clean", lambda: _with(base_doc(), ("foam.acceleration", [1.0, 1.0]), ("foam.weber", [0, 0]),
                                                    ("foam.curvature", [1e300, 1e300]))),
    ("filter_alpha_huge", "clean", lambda: _with(base_doc(), ("screen.filter", {"alpha": 3.4e38, "eta": 0, "max_size": 63}))),
    ("particle_radius_tiny", "clean", lambda: _with(base_doc(), ("screen.particle_radius", 1e-300))),
    ("gravity_huge", "clean3", lambda: _with(base_doc(), ("fluid.gravity", [0, -1e6, 0]))),
    ("gravity_tiny", "clean3", lambda: _with(base_doc(), ("fluid.gravity", [0, -1e-300, 0]))),
    ("vortex_huge", "clean3", lambda: _with(base_doc(), ("forces", [{"type": "vortex", "center": [0.25, 0.2, 0.25], "strength": 3.4e38,
                                                                   "softening": 1e-300}]))),
    ("spin_huge", "clean3", lambda: _with(base_doc(), ("solids", [{"shape": "box", "center": [0.25, 0.35, 0.25], "size": [0.1, 0.05, 0.05],
                                                                 "motion": {"type": "rotate", "angular_velocity": 1e6}}]))),
    ("emitter_radius_tiny", "clean", lambda: _with(base_doc(), ("emitters", [{"shape": "sphere", "center": [0.25, 0.4, 0.25],
                                                                             "radius": 1e-300, "rate": 0.001}]))),
    ("emitter_fast", "clean3", lambda: _with(base_doc(), ("emitters", [{"shape": "nozzle", "center": [0.25, 0.4, 0.25], "radius": 0.02,
                                                                       "velocity": [0, -1e6, 0], "rate": 1e-6}]))),
    ("domain_min_extent", "clean", lambda: _with(base_doc(), ("domain", {"lower": [0, 0, 0], "upper": [0.001, 0.001, 0.001], "resolution": 4}),
                                                 ("fluid.blocks", [{"lower": [0, 0, 0], "upper": [0.001, 0.0005, 0.001]}]))),
    ("domain_huge", "clean", lambda: _with(base_doc(), ("domain", {"lower": [-1e6, -1e6, -1e6], "upper": [1e6, 1e6, 1e6], "resolution": 4}),
                                           ("fluid.blocks", [{"lower": [-1e6, -1e6, -1e6], "upper": [1e6, -9e5, 1e6]}]))),
    ("domain_sliver", "clean", lambda: _with(base_doc(), ("domain", {"upper": [0.5, 0.001, 0.5], "resolution": 256}),
                                             ("fluid.blocks", [{"lower": [0, 0, 0], "upper": [0.5, 0.0005, 0.5]}]))),
    ("dt_tiny", "clean", lambda: _with(base_doc(), ("time", {"dt": 4e-5, "fps": 25, "frames": 1}))),
    ("cfl_min", "clean", lambda: _with(base_doc(), ("time.cfl", 0.01))),
]
for _obj, _body in BROKEN_OBJS.items():
    DEGENERATE.append((f"obj_{_obj}", "refuse", (lambda n=_obj, b=_body: (_mesh_doc(f"{n}.obj"), {f"{n}.obj": b}))))


def gen_degenerate(rng, k):
    """Scenes that are well formed but degenerate: zero-size shapes, a 1x1 screen, coincident
    or broken meshes, singular cameras, tolerances and time gaps below float precision, rates
    and capacities past any use."""
    variant, expect, make = _pick(rng, DEGENERATE, k, "degenerate")
    made = make()
    doc, files = made if isinstance(made, tuple) else (made, {})
    files = {name: (rng.randbytes(512) if body is None else
                    body.encode("utf-8", "surrogateescape")) for name, body in files.items()}
    return scene_case("degenerate", variant, expect, doc, files=files)


PROBLEMS = [
    ("time.frames", -3), ("domain.resolution", 2), ("screen.resolution", [1, 1]), ("fluid.particles_per_cell", 0),
    ("camera.fov_deg", 200), ("foam.rate", -1), ("pressure.tolerance", 2), ("fluid.flip_ratio", 1.5), ("seed", -1),
    ("colour", "blue"), ("time.cfl", 0), ("screen.spacing", 0), ("foam.lifetime", [3, 1]), ("denoiser.kind", "magic"),
    ("output.usd", "yes"), ("camera.near", 0), ("domain.upper", [0.5, 0.5]), ("fluid.gravity", [0, float("nan"), 0]),
    ("solids", [{"shape": "box", "center": [0.25, 0.35, 0.25], "size": [0, 0, 0]}]),
    ("solids", [{"shape": "cylinder", "center": [0.25, 0.35, 0.25], "radius": 0.05, "height": 0, "axis": [0, 0, 0]}]),
    ("emitters", [{"shape": "sphere", "center": [9, 9, 9], "radius": -1, "rate": 1e300}]),
    ("fluid.blocks", [{"lower": [0, 0, 0], "upper": [-1, -1, -1]}, {"shape": "sphere", "radius": 0}]),
]


def gen_multi_problem(rng, k):
    """Several independent mistakes in one file: still one line."""
    chosen = rng.sample(range(len(PROBLEMS)), rng.randint(2, 5))
    doc = base_doc()
    for i in chosen:
        path, value = PROBLEMS[i]
        put(doc, tuple(path.split(".")), copy.deepcopy(value))
    return scene_case("multi_problem", ", ".join(PROBLEMS[i][0] for i in chosen), "refuse", doc)


WARNINGS = [
    ("camera_looks_away", "warn", lambda: _with(base_doc(), ("camera", {"position": [0.25, 0.25, 2.0], "look_at": [0.25, 0.25, 5.0]}))),
    ("camera_behind_far_clip", "warn", lambda: _with(base_doc(), ("camera", {"position": [0.25, 0.3, 3.0], "look_at": [0.25, 0.1, 0.25],
                                                                           "near": 0.01, "far": 0.5}))),
    ("camera_inside_solid", "warn", lambda: _with(base_doc(), ("solids", [{"shape": "box", "center": [0.25, 0.38, 0.4],
                                                                          "size": [0.2, 0.2, 0.15]}]),
                                                  ("camera", {"position": [0.25, 0.38, 0.42], "look_at": [0.25, 0.1, 0.1]}))),
    ("camera_inside_sphere", "warn", lambda: _with(base_doc(), ("solids", [{"shape": "sphere", "center": [0.25, 0.35, 0.25], "radius": 0.1}]),
                                                   ("camera", {"position": [0.25, 0.35, 0.25], "look_at": [0.25, 0.1, 0.5]}))),
    ("no_water_at_all", "warn", lambda: _with(base_doc(), ("fluid.blocks", []))),
    ("water_hidden_by_lid", "warn", lambda: _with(base_doc(), ("solids", [{"shape": "box", "center": [0.25, 0.3, 0.25],
                                                                          "size": [0.5, 0.05, 0.5]}]),
                                                  ("camera", {"position": [0.25, 0.49, 0.25], "look_at": [0.25, 0.0, 0.2]}))),
    ("foam_rate_zero", "refuse_or_warn", lambda: _with(base_doc(), ("foam.rate", 0))),
    ("foam_capacity_zero", "refuse_or_warn", lambda: _with(base_doc(), ("foam.max_particles", 0))),
    ("water_in_solid", "warn", lambda: _with(base_doc(), ("solids", [{"shape": "box", "center": [0.25, 0.1, 0.25], "size": [0.2, 0.2, 0.2]}]))),
]


def gen_warnings(rng, k):
    """Valid scenes where a user wants a word: a camera that sees no water or sits inside a
    solid, foam that can never be emitted, water removed where it overlaps a solid."""
    variant, expect, make = _pick(rng, WARNINGS, k, "warnings")
    return scene_case("warnings", variant, expect, make())


ODD = [
    ("base", [], lambda: BASE_TEXT),
    ("rich", [], lambda: dump(rich_doc())),
    ("offset_domain", [], lambda: dump(_with(base_doc(), ("domain", {"lower": [-10, -10, -10], "upper": [-9.5, -9.5, -9.5], "resolution": 8}),
                                              ("fluid.blocks", [{"lower": [-10, -10, -10], "upper": [-9.5, -9.8, -9.5]}])))),
    ("flat_domain", [], lambda: dump(_with(base_doc(), ("domain", {"upper": [0.5, 0.06, 0.5], "resolution": 8}),
                                            ("fluid.blocks", [{"lower": [0, 0, 0], "upper": [0.5, 0.03, 0.5]}])))),
    ("apic", [], lambda: dump(_with(base_doc(), ("fluid.transfer", "apic")))),
    ("pic_jacobi", [], lambda: dump(_with(base_doc(), ("fluid.transfer", "pic"), ("pressure.preconditioner", "jacobi")))),
    ("one_particle_per_cell", [], lambda: dump(_with(base_doc(), ("fluid.particles_per_cell", 1), ("fluid.flip_ratio", 0)))),
    ("screen_2x2", [], lambda: dump(_with(base_doc(), ("screen.resolution", [2, 2]), ("output.preview", True)))),
    ("filter_extremes", [], lambda: dump(_with(base_doc(), ("screen.filter", {"alpha": 0, "eta": 0, "max_size": 63}),
                                                ("denoiser.kind", "adaptive")))),
    ("max_seed_long_name", [], lambda: dump(_with(base_doc(), ("seed", 2**31 - 1), ("name", "N" * 100)))),
    ("every_step_maps_preview", [], lambda: dump(_with(base_doc(), ("foam.every_step", True), ("output.maps", True),
                                                       ("output.preview", True), ("denoiser.kind", "binomial")))),
    ("max_splat", [], lambda: dump(_with(base_doc(), ("screen.particle_radius", 0.5)))),
    ("cfl_max", [], lambda: dump(_with(base_doc(), ("time.cfl", 100)))),
    ("checkpoint_every_frame", ["--profile"], lambda: dump(_with(base_doc(), ("output.checkpoint_every", 1)))),
    ("unicode_paths", ["--out", "out é 水"], lambda: BASE_TEXT),
    ("no_usd", [], lambda: dump(_with(base_doc(), ("output.usd", False)))),
    ("nozzle_emitter", [], lambda: dump(_with(base_doc(), ("emitters", [{"shape": "nozzle", "center": [0.25, 0.45, 0.25], "radius": 0.03,
                                                                          "velocity": [0, -1, 0], "rate": 0.002}])))),
    ("mesh_cube", [], None),
    ("solid_through_wall", [], lambda: dump(_with(base_doc(), ("solids", [{"shape": "box", "center": [0.5, 0.3, 0.25], "size": [0.2, 0.1, 0.1]}])))),
]


def gen_odd(rng, k):
    """Valid scenes at the edges of what is allowed: they must simply run."""
    variant, args, make = _pick(rng, ODD, k, "odd")
    files = {}
    expect = "clean" if variant == "solid_through_wall" else "run"
    if make is None:
        text, files = dump(_mesh_doc("cube.obj")), {"cube.obj": CUBE_OBJ}
    else:
        text = make()
    scene = "my scene é.yaml" if variant == "unicode_paths" else "scene.yaml"
    out = "out é 水" if variant == "unicode_paths" else "out"
    return scene_case("odd", variant, expect, text, args=args, files=files, scene=scene, out=out)


def _existing(folder, ctx, rng):
    (folder / "out").mkdir()
    (folder / "out" / USER_FILE).write_text("mine\n")


CLI = [
    ("resume_and_overwrite", ["--resume", "--overwrite"], None),
    ("water_from_missing", ["--water-from", "absent"], None),
    ("water_from_cwd", ["--water-from", "."], None),
    ("water_from_file", ["--water-from", BASE_SCENE], None),
    ("water_from_is_out", ["--water-from", "out"], _existing),
    ("resume_nothing", ["--resume"], None),
    ("resume_foreign_folder", ["--resume"], _existing),
    ("out_foreign_folder", [], _existing),
    ("overwrite_foreign_folder", ["--overwrite"], _existing),
    ("out_is_scene_file", ["--out", BASE_SCENE], None),
    ("out_empty_string", ["--out", ""], None),
    ("out_control_char", ["--out", "o\x1but"], None),
    ("frames_zero", ["--frames", "0"], None),
    ("frames_negative", ["--frames", "-1"], None),
    ("frames_huge", ["--frames", str(10**30)], None),
    ("frames_text", ["--frames", "three"], None),
    ("set_no_equals", ["--set", "time.dt"], None),
    ("set_empty_key", ["--set", "=3"], None),
    ("set_empty_value", ["--set", "time.dt="], None),
    ("set_bad_yaml", ["--set", "time.dt=[1, 2"], None),
    ("set_double_dot", ["--set", "time..dt=1"], None),
    ("set_index_past_end", ["--set", "solids[99].radius=1"], None),
    ("set_negative_index", ["--set", "fluid.blocks[-1].upper=[1, 1, 1]"], None),
    ("set_huge_index", ["--set", "fluid.blocks[100000000000000000000].upper=[1, 1, 1]"], None),
    ("set_index_on_map", ["--set", "time[0]=1"], None),
    ("set_key_on_number", ["--set", "seed.x=1"], None),
    ("set_control_value", ["--set", "name=ti\x07ny"], None),
    ("set_alias_bomb", ["--set", "x=" + "[" * 5000 + "]" * 5000], None),
    ("set_unknown", ["--set", "foam.colour=white"], None),
    ("set_replaces_section", ["--set", "domain=3"], None),
    ("device_unknown", ["--device", "tpu"], None),
    ("device_cuda_99", ["--device", "cuda:99"], None),
    ("device_empty", ["--device", ""], None),
    ("scene_is_folder", None, None),
    ("scene_missing", None, None),
]


def gen_cli(rng, k):
    """Command lines a careless user types: flags that exclude each other, folders that are not
    runs, malformed --set, odd devices and scene paths."""
    variant, args, setup = _pick(rng, CLI, k, "cli")
    files = {BASE_SCENE: BASE_TEXT}
    if variant == "scene_is_folder":
        files["scenes/keep.txt"] = "x"
        full = ["scenes", "--out", "out"]
    elif variant == "scene_missing":
        full = ["absent.yaml", "--out", "out"]
    else:
        full = [BASE_SCENE, *args] + ([] if "--out" in args else ["--out", "out"])
    out = args[args.index("--out") + 1] if args and "--out" in args else "out"
    if variant in ("out_is_scene_file", "out_empty_string"):
        out = "out"
    return Case("cli", variant, "refuse", full, out=out, files=files, setup=setup)


# ---------------------------------------------------------------------------------------------
# Damaged files of an earlier run

def _truncate(path: Path, rng, keep=None) -> None:
    data = path.read_bytes()
    n = int(len(data) * (keep if keep is not None else rng.uniform(0.1, 0.9)))
    path.write_bytes(data[:n])


def _randomise(path: Path, rng) -> None:
    size = max(path.stat().st_size, 64)
    path.write_bytes(rng.randbytes(size))


def _flip_bytes(path: Path, rng, count=32) -> None:
    data = bytearray(path.read_bytes())
    for _ in range(count):
        i = rng.randrange(len(data))
        data[i] = rng.getrandbits(8)
    path.write_bytes(bytes(data))


def _edit_layer(ctx, path: Path, edit) -> None:
    """Rewrites a USD frame layer after ``edit(layer)`` (pxr, under the shared lock)."""
    with ctx.lock:
        from pxr import Sdf

        layer = Sdf.Layer.OpenAsAnonymous(str(path))
        edit(layer)
        layer.Export(str(path))


def _water_sample(layer, attr):
    import numpy as np
    from pxr import Sdf

    p = Sdf.Path("/World/Water").AppendProperty(attr)
    t = layer.ListTimeSamplesForPath(p)[0]
    return p, t, np.array(layer.QueryTimeSample(p, t))


def _set_water(layer, attr, fn):
    from pxr import Vt

    p, t, value = _water_sample(layer, attr)
    new = fn(value)
    kind = {"positions": Vt.Vec3fArray, "velocities": Vt.Vec3fArray, "accelerations": Vt.Vec3fArray,
            "ids": Vt.Int64Array, "protoIndices": Vt.IntArray}[attr]
    layer.SetTimeSample(p, t, kind.FromNumpy(new))


def _frame_nan(layer):
    import numpy as np

    _set_water(layer, "positions", lambda a: np.full_like(a, np.nan))


def _frame_far(layer):
    import numpy as np

    _set_water(layer, "positions", lambda a: np.full_like(a, 1e30))


def _frame_short(layer):
    _set_water(layer, "positions", lambda a: a[: len(a) // 2].copy())


def _frame_grown(layer):
    import numpy as np

    for attr in ("positions", "velocities", "accelerations"):
        _set_water(layer, attr, lambda a: np.tile(a, (50, 1)))
    _set_water(layer, "ids", lambda a: np.arange(len(a) * 50, dtype=np.int64))
    _set_water(layer, "protoIndices", lambda a: np.tile(a, 50))


def _frame_no_accel(layer):
    from pxr import Sdf

    prim = layer.GetPrimAtPath("/World/Water")
    spec = prim.properties.get("accelerations") if prim else None
    if spec is not None:
        prim.RemoveProperty(spec)


def _frame_inf_velocity(layer):
    import numpy as np

    _set_water(layer, "velocities", lambda a: np.full_like(a, np.inf))


def _frame_negative_ids(layer):
    import numpy as np

    _set_water(layer, "ids", lambda a: -np.arange(1, len(a) + 1, dtype=np.int64))


def _frame_empty_water(layer):
    import numpy as np

    for attr in ("positions", "velocities", "accelerations"):
        _set_water(layer, attr, lambda a: np.zeros((0, 3), np.float32))
    _set_water(layer, "ids", lambda a: np.zeros(0, np.int64))
    _set_water(layer, "protoIndices", lambda a: np.zeros(0, np.int32))


def _frame(n):
    return f"frames/{n:04d}.usdc"


def _cache_damage(kind):
    def damage(folder: Path, ctx, rng):
        cache = copy_run(ctx, folder, "cache")
        target = cache / _frame(2)
        if kind == "truncated":
            _truncate(target, rng)
        elif kind == "random_bytes":
            _randomise(target, rng)
        elif kind == "flipped_bytes":
            _flip_bytes(target, rng)
        elif kind == "empty":
            target.write_bytes(b"")
        elif kind == "missing":
            target.unlink()
        elif kind == "folder":
            target.unlink()
            target.mkdir()
        elif kind == "usda_text":
            target.write_text("#usda 1.0\ndef Xform \"Nothing\" {}\n")
        elif kind == "first_truncated":
            _truncate(cache / _frame(1), rng, 0.5)
        elif kind in LAYER_EDITS:
            _edit_layer(ctx, target, LAYER_EDITS[kind])
        elif kind == "root_garbage":
            _randomise(cache / "tiny.usda", rng)
        elif kind == "root_truncated":
            _truncate(cache / "tiny.usda", rng, 0.4)
        elif kind == "root_missing":
            (cache / "tiny.usda").unlink()
        elif kind == "root_end_huge":
            text = (cache / "tiny.usda").read_text()
            (cache / "tiny.usda").write_text(text.replace("endTimeCode = 3", "endTimeCode = 1e300")
                                             .replace("templateEndTime = 3", "templateEndTime = 1e300"))
        elif kind == "root_end_nan":
            text = (cache / "tiny.usda").read_text()
            (cache / "tiny.usda").write_text(text.replace("templateEndTime = 3", "templateEndTime = nan")
                                             .replace("templateStride = 1", "templateStride = 0"))
        elif kind == "root_other_template":
            text = (cache / "tiny.usda").read_text()
            (cache / "tiny.usda").write_text(text.replace("./frames/####.usdc", "../../../../etc/####.usdc"))
        elif kind == "topology_garbage":
            _randomise(cache / "tiny.topology.usda", rng)
        elif kind == "manifest_garbage":
            _randomise(cache / "frames" / "manifest.usda", rng)
        elif kind == "run_json_scene_string":
            _edit_json(cache / "run.json", lambda d: d.__setitem__("scene", "tiny"))
        elif kind == "run_json_garbage":
            _randomise(cache / "run.json", rng)
        elif kind == "frames_is_file":
            shutil.rmtree(cache / "frames")
            (cache / "frames").write_text("not a folder\n")
        elif kind == "intact":
            pass
        else:
            raise ValueError(kind)
    return damage


LAYER_EDITS = {"nan_positions": _frame_nan, "far_positions": _frame_far, "short_positions": _frame_short,
               "grown_water": _frame_grown, "no_accelerations": _frame_no_accel, "inf_velocities": _frame_inf_velocity,
               "negative_ids": _frame_negative_ids, "empty_water": _frame_empty_water}

CACHE = [
    ("intact", "run"), ("truncated", "midrun"), ("random_bytes", "midrun"), ("flipped_bytes", "midrun_or_run"),
    ("empty", "midrun"), ("missing", "midrun_or_warn"), ("folder", "midrun"), ("usda_text", "midrun"),
    ("first_truncated", "midrun"), ("nan_positions", "midrun"), ("far_positions", "midrun_or_run"),
    ("short_positions", "midrun"), ("grown_water", "midrun_or_run"), ("no_accelerations", "midrun"),
    ("inf_velocities", "midrun"), ("negative_ids", "midrun_or_run"), ("empty_water", "midrun_or_run"),
    ("root_garbage", "refuse"), ("root_truncated", "refuse"), ("root_missing", "refuse"), ("root_end_huge", "midrun_or_run"),
    ("root_end_nan", "midrun"), ("root_other_template", "midrun"), ("topology_garbage", "midrun_or_run"),
    ("manifest_garbage", "midrun_or_run"), ("run_json_scene_string", "refuse"), ("run_json_garbage", "refuse"),
    ("frames_is_file", "midrun"),
]


def gen_damaged_cache(rng, k):
    """``--water-from`` an earlier run whose frame layers, root stage or summary are damaged."""
    variant, expect = _pick(rng, CACHE, k, "cache")
    return Case("damaged_cache", variant, expect, [BASE_SCENE, "--water-from", "cache", "--out", "out"],
                files={BASE_SCENE: BASE_TEXT}, setup=_cache_damage(variant), needs_base=True)


def _edit_json(path: Path, edit) -> None:
    doc = json.loads(path.read_text())
    edit(doc)
    path.write_text(json.dumps(doc))


def _records_damage(kind):
    def damage(folder: Path, ctx, rng):
        run = copy_run(ctx, folder)
        jsonl, summary = run / "frames.jsonl", run / "run.json"
        if kind == "jsonl_random_bytes":
            _randomise(jsonl, rng)
        elif kind == "jsonl_garbage_line":
            lines = jsonl.read_text().splitlines()
            lines.insert(1, "{garbage")
            jsonl.write_text("\n".join(lines) + "\n")
        elif kind == "jsonl_wrong_types":
            jsonl.write_text("".join(json.dumps(r) + "\n" for r in
                                     ([1, 2], {"frame": "one"}, {"frame": -5}, {"frame": 1e300}, None)))
        elif kind == "jsonl_nan_frame":
            jsonl.write_text('{"frame": NaN}\n{"frame": Infinity}\n')
        elif kind == "jsonl_deep":
            jsonl.write_text("[" * 100000 + "]" * 100000 + "\n")
        elif kind == "jsonl_huge_line":
            jsonl.write_text('{"frame": 1, "pad": "' + "x" * (8 * 2**20) + '"}\n')
        elif kind == "jsonl_folder":
            jsonl.unlink()
            jsonl.mkdir()
        elif kind == "jsonl_not_utf8":
            jsonl.write_bytes(b'{"frame": 1, "name": "\xff\xfe"}\n')
        elif kind == "scene_string":
            _edit_json(summary, lambda d: d.__setitem__("scene", "tiny"))
        elif kind == "scene_list":
            _edit_json(summary, lambda d: d.__setitem__("scene", [1, 2, 3]))
        elif kind == "scene_missing":
            _edit_json(summary, lambda d: d.pop("scene"))
        elif kind == "scene_frames_string":
            _edit_json(summary, lambda d: d["scene"]["time"].__setitem__("frames", "3"))
        elif kind == "files_wrong_type":
            _edit_json(summary, lambda d: d.__setitem__("files", 7))
        elif kind == "files_escape":
            _edit_json(summary, lambda d: d.__setitem__("files", ["../victim.txt", "/etc/hostname", "../../x"]))
            (folder / "victim.txt").write_text("outside the output folder\n")
        elif kind == "status_int":
            _edit_json(summary, lambda d: d.__setitem__("status", 7))
        elif kind == "format_wrong":
            _edit_json(summary, lambda d: d.__setitem__("format", "something/else"))
        elif kind == "run_json_list":
            summary.write_text("[1, 2, 3]\n")
        elif kind == "run_json_truncated":
            _truncate(summary, rng, 0.5)
        elif kind == "run_json_empty":
            summary.write_text("")
        elif kind == "run_json_deep":
            summary.write_text("[" * 100000 + "]" * 100000)
        elif kind == "run_json_nan":
            summary.write_text(summary.read_text().replace('"status": "complete"', '"status": NaN'))
        elif kind == "run_json_folder":
            summary.unlink()
            summary.mkdir()
        elif kind == "frames_link_outside":
            outside = folder / "outside"
            shutil.move(str(run / "frames"), outside)
            (run / "frames").symlink_to("../outside", target_is_directory=True)
        elif kind == "checkpoints_is_file":
            shutil.rmtree(run / "checkpoints")
            (run / "checkpoints").write_text("not a folder\n")
        elif kind == "intact":
            pass
        else:
            raise ValueError(kind)
    return damage


RECORDS = ["intact", "jsonl_random_bytes", "jsonl_garbage_line", "jsonl_wrong_types", "jsonl_nan_frame", "jsonl_deep",
           "jsonl_huge_line", "jsonl_folder", "jsonl_not_utf8", "scene_string", "scene_list", "scene_missing",
           "scene_frames_string", "files_wrong_type", "files_escape", "status_int", "format_wrong", "run_json_list",
           "run_json_truncated", "run_json_empty", "run_json_deep", "run_json_nan", "run_json_folder",
           "frames_link_outside", "checkpoints_is_file"]


def gen_damaged_records(rng, k):
    """``--resume`` / ``--overwrite`` / ``--water-from`` onto an earlier run whose records
    (frames.jsonl) or summary (run.json) are damaged, or whose frames folder is a link."""
    variant = _pick(rng, RECORDS, k, "records")
    flag = ["--resume", "--overwrite", "--water-from"][k % 3]
    expect = "run" if variant == "intact" else "clean"
    if flag == "--water-from":
        setup = _records_damage(variant)

        def moved(folder, ctx, rng, setup=setup):   # the damaged run as the cache of a new run
            setup(folder, ctx, rng)
            (folder / BASE_RUN).rename(folder / "cache")
        args = [BASE_SCENE, "--water-from", "cache", "--out", "out"]
        expect = "run" if variant == "intact" else "midrun_or_run"
        return Case("damaged_records", f"{variant} {flag}", expect, args, files={BASE_SCENE: BASE_TEXT}, setup=moved,
                    needs_base=True)
    args = [BASE_SCENE, "--out", BASE_RUN, flag]
    return Case("damaged_records", f"{variant} {flag}", expect, args, out=BASE_RUN, files={BASE_SCENE: BASE_TEXT},
                setup=_records_damage(variant), needs_base=True)


def _npz_edit(path: Path, edit) -> None:
    import numpy as np

    with np.load(path, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    edit(arrays)
    with open(path, "wb") as f:
        np.savez(f, **arrays)


def _npy_header_only(shape, dtype="<f4") -> bytes:
    """An .npy member that declares ``shape`` but holds no data."""
    header = repr({"descr": dtype, "fortran_order": False, "shape": tuple(shape)}).encode()
    header += b" " * (63 - (len(header) + 10) % 64) + b"\n"
    return b"\x93NUMPY\x01\x00" + struct.pack("<H", len(header)) + header


def _checkpoint_damage(kind):
    import numpy as np

    def set_(key, value):
        return lambda a: a.__setitem__(key, np.asarray(value, dtype=a[key].dtype).reshape(a[key].shape))

    edits = {
        "count_max_int": set_("water.particle_count", [2**31 - 1]),
        "count_past_arrays": lambda a: a.__setitem__("water.particle_count", a["water.particle_count"] + 1),
        "count_negative": set_("water.particle_count", [-5]),
        "frame_negative": set_("host.frame", -7),
        "frame_zero": set_("host.frame", 0),
        "frame_mismatch": set_("host.frame", 1),
        "frame_huge": set_("host.frame", 10**12),
        "next_id_negative": set_("water.next_id", [-(2**62)]),
        "positions_float64": lambda a: a.__setitem__("water.particle_x", a["water.particle_x"].astype(np.float64)),
        "positions_int": lambda a: a.__setitem__("water.particle_x", a["water.particle_x"].astype(np.int32)),
        "ids_float": lambda a: a.__setitem__("water.particle_id", a["water.particle_id"].astype(np.float32)),
        "positions_2d": lambda a: a.__setitem__("water.particle_x", a["water.particle_x"][:, :2].copy()),
        "positions_scalar": lambda a: a.__setitem__("water.particle_x", np.float32(0.1)),
        "faces_wrong_shape": lambda a: a.__setitem__("fields.face_u", np.zeros((3, 3, 3), np.float32)),
        "maps_wrong_shape": lambda a: a.__setitem__("maps.depth", np.zeros((7, 5), np.float32)),
        "cell_type_wrong_shape": lambda a: a.__setitem__("fields.cell_type", np.zeros(5, np.int32)),
        "nan_positions": lambda a: a["water.particle_x"].__setitem__(slice(None), np.nan),
        "nan_one_velocity": lambda a: a["water.particle_v"].__setitem__((0, 0), np.nan),
        "inf_faces": lambda a: a["fields.face_v"].__setitem__(slice(None), np.inf),
        "nan_time": set_("clock.sim_time", [np.nan]),
        "nan_pressure": lambda a: a["pressure.pressure"].__setitem__(slice(None), np.nan),
        "positions_outside": lambda a: a["water.particle_x"].__setitem__(slice(None), 1e6),
        "cell_type_out_of_range": lambda a: a["fields.cell_type"].__setitem__(slice(None), 99),
        "substep_dt_zero": set_("clock.substep_dt", [0.0]),
        "missing_key": lambda a: a.pop("fields.cell_type"),
        "extra_key": lambda a: a.__setitem__("evil", np.zeros(3)),
        "all_keys_gone": lambda a: [a.pop(k) for k in list(a)],
        "emitter_count_huge": set_("emitters.emit_n", [2**31 - 1]),
        "pressure_stats_huge": set_("pressure.stats_count", [2**31 - 1]),
    }

    def damage(folder: Path, ctx, rng):
        run = copy_run(ctx, folder)
        path = run / CHECKPOINT
        if kind in edits:
            _npz_edit(path, edits[kind])
        elif kind == "truncated_zip":
            _truncate(path, rng)
        elif kind == "random_bytes":
            _randomise(path, rng)
        elif kind == "flipped_bytes":
            _flip_bytes(path, rng, 64)
        elif kind == "empty":
            path.write_bytes(b"")
        elif kind == "folder":
            path.unlink()
            path.mkdir()
        elif kind == "object_array":
            _npz_edit(path, lambda a: a.__setitem__("water.particle_x", np.array([{"a": 1}, None], dtype=object)))
        elif kind == "declared_huge":
            with np.load(path) as z:
                arrays = {k: z[k] for k in z.files}
            with zipfile.ZipFile(path, "w") as zf:
                for k, v in arrays.items():
                    buf = io.BytesIO()
                    if k == "water.particle_x":
                        zf.writestr(k + ".npy", _npy_header_only((10**12, 3)))
                    else:
                        np.save(buf, v)
                        zf.writestr(k + ".npy", buf.getvalue())
        elif kind == "renamed_negative":
            path.rename(run / "checkpoints" / "-007.npz")
        elif kind == "renamed_huge":
            path.rename(run / "checkpoints" / f"{10**30}.npz")
        elif kind == "intact":
            pass
        else:
            raise ValueError(kind)
    return damage


CHECKPOINTS = [
    ("intact", "run"), ("count_max_int", "refuse"), ("count_past_arrays", "refuse"), ("count_negative", "refuse"),
    ("frame_negative", "refuse"), ("frame_zero", "refuse"), ("frame_mismatch", "refuse"), ("frame_huge", "refuse"),
    ("next_id_negative", "clean"), ("positions_float64", "refuse"), ("positions_int", "refuse"), ("ids_float", "refuse"),
    ("positions_2d", "refuse"), ("positions_scalar", "refuse"), ("faces_wrong_shape", "refuse"),
    ("maps_wrong_shape", "refuse"), ("cell_type_wrong_shape", "refuse"), ("nan_positions", "refuse"),
    ("nan_one_velocity", "refuse"), ("inf_faces", "refuse"), ("nan_time", "refuse"), ("nan_pressure", "refuse"),
    ("positions_outside", "clean"), ("cell_type_out_of_range", "clean"), ("substep_dt_zero", "clean"),
    ("missing_key", "refuse"), ("extra_key", "clean"), ("all_keys_gone", "refuse"), ("emitter_count_huge", "clean"),
    ("pressure_stats_huge", "clean"), ("truncated_zip", "refuse"), ("random_bytes", "refuse"),
    ("flipped_bytes", "clean"), ("empty", "refuse"), ("folder", "refuse"), ("object_array", "refuse"),
    ("declared_huge", "refuse"), ("renamed_negative", "clean"), ("renamed_huge", "clean"),
]


def gen_damaged_checkpoint(rng, k):
    """``--resume`` from a restart checkpoint with raised counts, a negative or foreign frame,
    wrong dtypes or shapes, non-finite values, or a damaged zip."""
    variant, expect = _pick(rng, CHECKPOINTS, k, "checkpoint")
    return Case("damaged_checkpoint", variant, expect, [BASE_SCENE, "--out", BASE_RUN, "--resume"], out=BASE_RUN,
                files={BASE_SCENE: BASE_TEXT}, setup=_checkpoint_damage(variant), needs_base=True)


def _denoiser_damage(kind):
    def damage(folder: Path, ctx, rng):
        target = folder / "den.pt"
        with ctx.lock:
            import torch

            from foam_warp.denoise.checkpoint import DEFAULT_WEIGHTS

            if kind in ("truncated", "random_bytes", "text_file", "npz_file", "empty", "folder"):
                data = DEFAULT_WEIGHTS.read_bytes()
                if kind == "truncated":
                    target.write_bytes(data[: int(len(data) * rng.uniform(0.1, 0.9))])
                elif kind == "random_bytes":
                    target.write_bytes(rng.randbytes(4096))
                elif kind == "text_file":
                    target.write_text("these are not the weights you are looking for\n")
                elif kind == "npz_file":
                    import numpy as np

                    with open(target, "wb") as f:
                        np.savez(f, stem=np.zeros(3))
                elif kind == "empty":
                    target.write_bytes(b"")
                else:
                    target.mkdir()
                return
            ckpt = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
            state, config = ckpt["model"], ckpt["config"]
            if kind == "nan_weights":
                state["stem.weight"][0, 0, 0, 0] = float("nan")
            elif kind == "all_nan":
                for v in state.values():
                    if v.is_floating_point():
                        v.fill_(float("nan"))
            elif kind == "inf_bias":
                state["head.bias"][0] = float("inf")
            elif kind == "huge_weights":
                state["stem.weight"].fill_(torch.finfo(state["stem.weight"].dtype).max)
            elif kind == "kernel_100001":
                config["kernel"] = 100001
            elif kind == "kernel_even":
                config["kernel"] = 4
            elif kind == "channels_huge":
                config["channels"] = [1_000_000, 1_000_000, 1_000_000]
            elif kind == "convs_huge":
                config["convs"] = [100_000, 2, 3]
            elif kind == "config_wrong_types":
                config["kernel"], config["channels"] = "5", "many"
            elif kind == "config_missing":
                ckpt.pop("config")
            elif kind == "format_wrong":
                ckpt["format"] = "other/9"
            elif kind == "weights_wrong_shape":
                state["stem.weight"] = torch.zeros(3, 3, 3, 3)
            elif kind == "weights_missing":
                state.pop("head.weight")
            elif kind == "weights_extra":
                state["evil.weight"] = torch.zeros(1)
            elif kind == "half":
                for key, v in state.items():
                    if v.is_floating_point():
                        state[key] = v.half()
            elif kind == "d_scale_nan":
                config["d_scale"] = float("nan")
            elif kind == "z_eps_zero":
                config["z_eps"] = 0.0
            elif kind != "intact":
                raise ValueError(kind)
            torch.save(ckpt, target)
    return damage


DENOISERS = [
    ("intact", "run"), ("half", "run"), ("nan_weights", "refuse"), ("all_nan", "refuse"), ("inf_bias", "refuse"),
    ("huge_weights", "clean"), ("kernel_100001", "refuse"), ("kernel_even", "refuse"), ("channels_huge", "refuse"),
    ("convs_huge", "refuse"), ("config_wrong_types", "refuse"), ("config_missing", "refuse"),
    ("format_wrong", "refuse"), ("weights_wrong_shape", "refuse"), ("weights_missing", "refuse"),
    ("weights_extra", "refuse"), ("d_scale_nan", "refuse"), ("z_eps_zero", "clean"), ("truncated", "refuse"),
    ("random_bytes", "refuse"), ("text_file", "refuse"), ("npz_file", "refuse"), ("empty", "refuse"),
    ("folder", "refuse"),
]


def gen_denoiser_checkpoint(rng, k):
    """The network denoiser from a checkpoint that loads but cannot be right (NaN weights, a
    100001-wide kernel, layers that cannot fit) or does not load at all."""
    variant, expect = _pick(rng, DENOISERS, k, "denoiser")
    args = [BASE_SCENE, "--set", "denoiser={kind: network, checkpoint: den.pt}", "--out", "out"]
    return Case("denoiser_checkpoint", variant, expect, args, files={BASE_SCENE: BASE_TEXT},
                setup=_denoiser_damage(variant))


FAMILIES = {
    "degenerate": gen_degenerate,
    "damaged_checkpoint": gen_damaged_checkpoint,
    "denoiser_checkpoint": gen_denoiser_checkpoint,
    "damaged_cache": gen_damaged_cache,
    "damaged_records": gen_damaged_records,
    "multi_problem": gen_multi_problem,
    "warnings": gen_warnings,
    "mutation": gen_mutation,
    "extreme_number": gen_extreme_number,
    "structure": gen_structure,
    "odd": gen_odd,
    "cli": gen_cli,
}
"""Family name -> generator, in the order cases are dealt (case i belongs to family i mod 12):
a run of 16 draws two of each of the first four."""


def generate(count: int, seed: int) -> list[Case]:
    """``count`` cases dealt round-robin over the families; variant k of a family, in an order
    shuffled by ``seed``; random edits drawn from a generator seeded by (seed, case index)."""
    global _ORDER_SEED
    _ORDER_SEED = seed
    names = list(FAMILIES)
    cases = []
    for i in range(count):
        family = names[i % len(names)]
        cases.append(FAMILIES[family](random.Random(f"fuzz:{seed}:{i}"), i // len(names)))
    return cases
