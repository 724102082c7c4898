"""Careless command lines: flags that exclude each other, folders that are not runs, malformed
``--set`` values, odd devices and scene paths. Every one must be refused in one line.
"""
from __future__ import annotations

from .common import BASE_SCENE, BASE_TEXT, USER_FILE, Case, pick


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
    variant, args, setup = pick(rng, CLI, k, "cli")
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
