"""``--resume``, ``--overwrite`` and ``--water-from`` onto an earlier run whose records
(frames.jsonl), summary (run.json) or folders are damaged: refused in one line or handled,
and never a file lost or touched outside the output folder.
"""
from __future__ import annotations

import json
import shutil
from pathlib import Path

from .common import BASE_RUN, BASE_SCENE, BASE_TEXT, Case, copy_run, edit_json, pick, randomise, truncate


def _records_damage(kind):
    def damage(folder: Path, ctx, rng):
        run = copy_run(ctx, folder)
        jsonl, summary = run / "frames.jsonl", run / "run.json"
        if kind == "jsonl_random_bytes":
            randomise(jsonl, rng)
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
            edit_json(summary, lambda d: d.__setitem__("scene", "tiny"))
        elif kind == "scene_list":
            edit_json(summary, lambda d: d.__setitem__("scene", [1, 2, 3]))
        elif kind == "scene_missing":
            edit_json(summary, lambda d: d.pop("scene"))
        elif kind == "scene_frames_string":
            edit_json(summary, lambda d: d["scene"]["time"].__setitem__("frames", "3"))
        elif kind == "files_wrong_type":
            edit_json(summary, lambda d: d.__setitem__("files", 7))
        elif kind == "files_escape":
            edit_json(summary, lambda d: d.__setitem__("files", ["../victim.txt", "/etc/hostname", "../../x"]))
            (folder / "victim.txt").write_text("outside the output folder\n")
        elif kind == "status_int":
            edit_json(summary, lambda d: d.__setitem__("status", 7))
        elif kind == "format_wrong":
            edit_json(summary, lambda d: d.__setitem__("format", "something/else"))
        elif kind == "run_json_list":
            summary.write_text("[1, 2, 3]\n")
        elif kind == "run_json_truncated":
            truncate(summary, rng, 0.5)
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
    variant = pick(rng, RECORDS, k, "records")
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
