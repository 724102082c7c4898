"""``--water-from`` an earlier run whose water cache is damaged: frame layers truncated, garbled
or edited (NaN, far or missing particles), a broken root stage or summary. A damage found
before simulating is refused; one found mid-run ends in one error line (exit 1).
"""
from __future__ import annotations

import shutil
from pathlib import Path

from .common import BASE_SCENE, BASE_TEXT, Case, copy_run, edit_json, flip_bytes, pick, randomise, truncate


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
            truncate(target, rng)
        elif kind == "random_bytes":
            randomise(target, rng)
        elif kind == "flipped_bytes":
            flip_bytes(target, rng)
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
            truncate(cache / _frame(1), rng, 0.5)
        elif kind in LAYER_EDITS:
            _edit_layer(ctx, target, LAYER_EDITS[kind])
        elif kind == "root_garbage":
            randomise(cache / "tiny.usda", rng)
        elif kind == "root_truncated":
            truncate(cache / "tiny.usda", rng, 0.4)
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
            randomise(cache / "tiny.topology.usda", rng)
        elif kind == "manifest_garbage":
            randomise(cache / "frames" / "manifest.usda", rng)
        elif kind == "run_json_scene_string":
            edit_json(cache / "run.json", lambda d: d.__setitem__("scene", "tiny"))
        elif kind == "run_json_garbage":
            randomise(cache / "run.json", rng)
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
    variant, expect = pick(rng, CACHE, k, "cache")
    return Case("damaged_cache", variant, expect, [BASE_SCENE, "--water-from", "cache", "--out", "out"],
                files={BASE_SCENE: BASE_TEXT}, setup=_cache_damage(variant), needs_base=True)
