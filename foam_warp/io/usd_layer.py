"""One frame of the USD cache: the value-clip layer ``frames/NNNN.usdc`` (see :mod:`foam_warp.io.usd`).

``write_frame_layer`` validates a frame's arrays and writes its layer atomically: time samples at
time code NNNN of the instancers' positions, velocities, ids, protoIndices, extent (and
accelerations for the water, scales for foam) and each solid's ``xformOp:transform``, all as overs with no definitions. It needs only
a picklable :class:`LayerSpec`, so it also runs in a worker process (``foam_warp.io.frame_output``
writes large frames there: pxr holds the GIL while it builds and exports a layer).

Reading a cache (a foam re-run, foam_warp/foam/rerun.py) goes through :func:`read_layer` and
:func:`query_sample`, which turn USD's errors on a damaged file (``Tf.ErrorException``, whose
text may not even decode) into :class:`LayerReadError` with a one-line reason.

This module imports ``pxr`` and numpy only.
"""
from __future__ import annotations

import signal
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
from pxr import Gf, Sdf, Tf, Vt

from .atomic import atomic_output_path

WORLD = Sdf.Path("/World")
WATER = WORLD.AppendChild("Water")
FOAM = WORLD.AppendChild("Foam")
SOLIDS = WORLD.AppendChild("Solids")
TRANSFORM_OP = "xformOp:transform"
_T = Sdf.ValueTypeNames
INSTANCER_ATTRS = (
    ("positions", _T.Point3fArray),
    ("velocities", _T.Vector3fArray),
    ("ids", _T.Int64Array),
    ("protoIndices", _T.IntArray),
    ("extent", _T.Float3Array),
)
WATER_ATTRS = INSTANCER_ATTRS + (("accelerations", _T.Vector3fArray),)
FOAM_ATTRS = INSTANCER_ATTRS + (("scales", _T.Float3Array),)
_ATTR_TYPES = dict(WATER_ATTRS + FOAM_ATTRS + ((TRANSFORM_OP, _T.Matrix4d),))


def frame_file_name(frame: int) -> str:
    """``frames/`` file name of a frame: its number zero-padded to 4 digits, ``.usdc``."""
    return f"{frame:04d}.usdc"


class LayerReadError(Exception):
    """A USD layer that cannot be read: ``str()`` is ``<path>: <reason>``."""

    def __init__(self, path, reason: str):
        self.path = Path(path)
        self.reason = reason
        super().__init__(f"{path}: {reason}")


def read_layer(path) -> Sdf.Layer:
    """The USD layer at ``path``, opened for reading; LayerReadError when USD cannot read it."""
    try:
        layer = Sdf.Layer.FindOrOpen(str(path))
    except Tf.ErrorException as e:
        raise LayerReadError(path, f"not a readable USD layer ({usd_reason(e)})") from None
    if layer is None:
        raise LayerReadError(path, "not a readable USD layer")
    return layer


def query_sample(layer: Sdf.Layer, attr: Sdf.Path, time: float):
    """``layer``'s time sample of ``attr`` at ``time`` (None if it has none); LayerReadError when
    the value cannot be read."""
    try:
        return layer.QueryTimeSample(attr, time)
    except Tf.ErrorException as e:
        raise LayerReadError(layer.realPath, f"{attr}: cannot be read ({usd_reason(e)})") from None


def usd_reason(e: Tf.ErrorException) -> str:
    """The first line of USD's first error in ``e``, at most 200 characters."""
    for err in e.args:
        try:
            text = str(getattr(err, "commentary", "") or "")
        except UnicodeDecodeError:    # USD quotes the bytes of the damaged file
            return "its text is not UTF-8"
        lines = [line.strip() for line in text.splitlines() if line.strip()]
        if lines:
            return lines[0] if len(lines[0]) <= 200 else lines[0][:197] + "..."
    return "USD reports an error"


@dataclass(frozen=True)
class LayerSpec:
    """What every frame layer of a cache shares: its folder, fps, first frame, prim names and radii."""

    frames_dir: str
    fps: float
    start_frame: int
    solid_names: tuple[str, ...]
    foam_kinds: tuple[str, ...]
    water_radius: float
    foam_radius: float


def ignore_signals() -> None:
    """Initialiser of a layer-writing worker process: Ctrl-C and SIGTERM are for the simulation's
    process, which drains its writers before it exits (the workers exit when it does)."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)


def set_time_metadata(layer: Sdf.Layer, fps: float) -> None:
    layer.timeCodesPerSecond = fps
    layer.framesPerSecond = fps


def export_layer(layer: Sdf.Layer, path: Path) -> None:
    """Exports ``layer`` to ``path`` atomically (temporary name, fsync, rename)."""
    with atomic_output_path(path) as tmp:
        if not layer.Export(str(tmp)):
            raise OSError(f"USD could not write {tmp}")


def over(layer: Sdf.Layer, path: Sdf.Path) -> Sdf.PrimSpec:
    """The over at ``path`` in ``layer`` (made with its parents if missing)."""
    spec = layer.GetPrimAtPath(path)
    if spec is None:
        parent = layer.pseudoRoot if path.GetParentPath() == Sdf.Path.absoluteRootPath \
            else over(layer, path.GetParentPath())
        spec = Sdf.PrimSpec(parent, path.name, Sdf.SpecifierOver)
    return spec


def usd_matrix(m, what: str) -> Gf.Matrix4d:
    """A column-vector world matrix (numpy 4x4, translation in ``m[:3, 3]``) as USD's Matrix4d."""
    a = np.asarray(m, dtype=np.float64)
    if a.shape != (4, 4) or not np.all(np.isfinite(a)):
        raise ValueError(f"{what}: expected a finite 4x4 matrix, got shape {a.shape}")
    if not np.allclose(a[3], (0.0, 0.0, 0.0, 1.0), atol=1e-9):
        raise ValueError(
            f"{what}: expected a world matrix acting on column vectors (translation in m[:3, 3], "
            f"last row (0, 0, 0, 1)), got last row {a[3].tolist()}; a USD-style (row-vector) "
            "matrix must be transposed first")
    return Gf.Matrix4d(a.T.tolist())


def _points(arrays: dict, key: str, n: int, what: str) -> np.ndarray:
    if key not in arrays:
        raise KeyError(f"{what}: missing array '{key}'")
    a = np.asarray(arrays[key])
    if a.shape != (n, 3):
        raise ValueError(f"{what}.{key}: expected shape ({n}, 3), got {a.shape}")
    a = np.ascontiguousarray(a, dtype=np.float32)
    if n and not (np.isfinite(a.min()) and np.isfinite(a.max())):  # min/max propagate NaN: one fast pass
        bad = int(np.count_nonzero(~np.isfinite(a).all(axis=1)))
        raise ValueError(f"{what}.{key}: {bad} of {n} rows are not finite")
    return a


def _vector(arrays: dict, key: str, n: int, dtype, what: str) -> np.ndarray:
    if key not in arrays:
        raise KeyError(f"{what}: missing array '{key}'")
    a = np.asarray(arrays[key])
    if a.shape != (n,):
        raise ValueError(f"{what}.{key}: expected shape ({n},), got {a.shape}")
    return np.ascontiguousarray(a, dtype=dtype)


def _scales(arrays: dict, n: int, what: str) -> np.ndarray:
    if arrays.get("scales") is None:
        return np.ones((n, 3), np.float32)
    a = np.asarray(arrays["scales"], dtype=np.float32)
    if a.shape == (n,):
        a = np.repeat(a[:, None], 3, axis=1)
    if a.shape != (n, 3):
        raise ValueError(f"{what}.scales: expected shape ({n},) or ({n}, 3), got {np.shape(arrays['scales'])}")
    if n and not (np.isfinite(a.min()) and np.isfinite(a.max())):
        raise ValueError(f"{what}.scales: not finite")
    return np.ascontiguousarray(a)


def instancer_extent(positions: np.ndarray, radius: float, scales: np.ndarray | None = None) -> np.ndarray:
    """(2, 3) float32 bounds of spheres of ``radius`` (times per-instance ``scales``) at ``positions``.

    Equals ``UsdGeom.PointInstancer.ComputeExtentAtTime`` for sphere prototypes of that
    radius; with no instances it is USD's empty range (+FLT_MAX, -FLT_MAX), which is what
    UsdGeom computes for an empty instancer.
    """
    if len(positions) == 0:
        big = np.finfo(np.float32).max
        return np.array([[big] * 3, [-big] * 3], np.float32)
    r = np.float32(radius)
    if scales is None:
        lo, hi, pad = positions, positions, r
    else:
        half = np.abs(scales) * r
        lo, hi, pad = positions - half, positions + half, np.float32(0)
    # Column by column: numpy's axis-0 reduction of an (N, 3) array is ~40x slower.
    return np.array([[lo[:, k].min() - pad for k in range(3)],
                     [hi[:, k].max() + pad for k in range(3)]], np.float32)


def write_frame_layer(spec: LayerSpec, frame: int, water: dict, foam: dict | None, solid_transforms: list) -> None:
    """Writes frame ``frame`` (its USD time code) as ``frames/NNNN.usdc`` of the cache ``spec`` describes.

    ``water``: positions (N, 3) m, velocities (N, 3) m/s, ids (N,) int64, and optionally
    accelerations (N, 3) m/s^2 (the velocity change of the last step over its length: what a
    foam re-run from the cache needs, foam_warp/foam/water.py).
    ``foam``: positions (M, 3), velocities (M, 3), ids (M,) int64, kinds (M,) int32 indexing
    ``foam_kinds``, scales (M,) or (M, 3) (optional, default 1); ``None`` means no foam
    (empty arrays are written). ``solid_transforms``: one 4x4 world matrix per solid.
    Writing a frame that exists replaces it.
    """
    frame = int(frame)
    if frame < spec.start_frame:
        raise ValueError(f"frame must be >= start_frame {spec.start_frame}, got {frame}")
    if len(solid_transforms) != len(spec.solid_names):
        raise ValueError(f"expected {len(spec.solid_names)} solid transforms, got {len(solid_transforms)}")
    layer = Sdf.Layer.CreateAnonymous(".usdc")
    set_time_metadata(layer, spec.fps)
    t = float(frame)

    n = len(np.asarray(water["positions"]))
    pos = _points(water, "positions", n, "water")
    _samples(layer, WATER, t, {
        "positions": Vt.Vec3fArray.FromNumpy(pos),
        "velocities": Vt.Vec3fArray.FromNumpy(_points(water, "velocities", n, "water")),
        "ids": Vt.Int64Array.FromNumpy(_vector(water, "ids", n, np.int64, "water")),
        "protoIndices": Vt.IntArray(n),
        "extent": Vt.Vec3fArray.FromNumpy(instancer_extent(pos, spec.water_radius)),
    } | ({"accelerations": Vt.Vec3fArray.FromNumpy(_points(water, "accelerations", n, "water"))}
         if "accelerations" in water else {}))

    foam = foam if foam is not None else {}
    m = len(np.asarray(foam["positions"])) if "positions" in foam else 0
    if m == 0:
        foam = {"positions": np.zeros((0, 3), np.float32), "velocities": np.zeros((0, 3), np.float32),
                "ids": np.zeros(0, np.int64), "kinds": np.zeros(0, np.int32)}
    fpos = _points(foam, "positions", m, "foam")
    kinds = _vector(foam, "kinds", m, np.int32, "foam")
    if m and (kinds.min() < 0 or kinds.max() >= len(spec.foam_kinds)):
        raise ValueError(f"foam.kinds must lie in [0, {len(spec.foam_kinds)}), got [{kinds.min()}, {kinds.max()}]")
    scales = _scales(foam, m, "foam")
    _samples(layer, FOAM, t, {
        "positions": Vt.Vec3fArray.FromNumpy(fpos),
        "velocities": Vt.Vec3fArray.FromNumpy(_points(foam, "velocities", m, "foam")),
        "ids": Vt.Int64Array.FromNumpy(_vector(foam, "ids", m, np.int64, "foam")),
        "protoIndices": Vt.IntArray.FromNumpy(kinds),
        "scales": Vt.Vec3fArray.FromNumpy(scales),
        "extent": Vt.Vec3fArray.FromNumpy(instancer_extent(fpos, spec.foam_radius, scales)),
    })

    for prim_name, m4 in zip(spec.solid_names, solid_transforms):
        _samples(layer, SOLIDS.AppendChild(prim_name), t,
                 {TRANSFORM_OP: usd_matrix(m4, f"solid '{prim_name}' transform")})

    export_layer(layer, Path(spec.frames_dir) / frame_file_name(frame))


def _samples(layer: Sdf.Layer, path: Sdf.Path, t: float, values: dict[str, Any]) -> None:
    spec = over(layer, path)
    for attr_name, value in values.items():
        Sdf.AttributeSpec(spec, attr_name, _ATTR_TYPES[attr_name], Sdf.VariabilityVarying)
        layer.SetTimeSample(path.AppendProperty(attr_name), t, value)


def write_shared_frame_layer(spec: LayerSpec, frame: int, shm_name: str, layout: dict, solid_transforms: list) -> None:
    """:func:`write_frame_layer` in a worker process, its arrays (``water.*``, ``foam.*``) read in
    place from the shared-memory segment ``shm_name`` (:mod:`foam_warp.io.shm`)."""
    from .shm import arrays_from

    arrays = arrays_from(shm_name, layout)
    water = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith("water.")}
    foam = {k.split(".", 1)[1]: v for k, v in arrays.items() if k.startswith("foam.")} or None
    write_frame_layer(spec, frame, water, foam, solid_transforms)
