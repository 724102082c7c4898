"""``--resume`` from a damaged restart checkpoint: raised or negative counts, foreign frames,
wrong dtypes or shapes, non-finite values, missing or extra keys, a damaged or lying zip.
Whatever cannot be right must be refused before anything is simulated.
"""
from __future__ import annotations

import io
import struct
import zipfile
from pathlib import Path

from .common import BASE_RUN, BASE_SCENE, BASE_TEXT, CHECKPOINT, Case, copy_run, flip_bytes, pick, randomise, truncate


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
            truncate(path, rng)
        elif kind == "random_bytes":
            randomise(path, rng)
        elif kind == "flipped_bytes":
            flip_bytes(path, rng, 64)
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
    variant, expect = pick(rng, CHECKPOINTS, k, "checkpoint")
    return Case("damaged_checkpoint", variant, expect, [BASE_SCENE, "--out", BASE_RUN, "--resume"], out=BASE_RUN,
                files={BASE_SCENE: BASE_TEXT}, setup=_checkpoint_damage(variant), needs_base=True)
