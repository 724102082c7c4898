"""USD cache of a run: a root layer, a topology layer and one value-clip layer per frame.

Layout written under ``out_dir`` (DESIGN.md section 5 and the USD traps of section 7)::

    <name>.usda             root: stage metadata (upAxis Y, metersPerUnit 1, defaultPrim
                            /World, timeCodesPerSecond = framesPerSecond = fps, start/end),
                            sublayers the topology, and carries the value-clip metadata
                            on /World (assetPaths, primPath, active, times, manifest)
    <name>.topology.usda    every prim, every relationship, every static value: /World,
                            /World/Water and /World/Foam (PointInstancers with their sphere
                            prototypes under a Scope), /World/Solids/<name> (Meshes),
                            /World/Camera; animated attributes are declared here, no values
    frames/manifest.usda    the clip manifest: which attributes the clips animate
    frames/NNNN.usdc        frame NNNN (zero-padded, = USD time code): time samples at
                            time code NNNN of positions, velocities, ids, protoIndices,
                            extent (and accelerations for the water, scales for foam)
                            and each solid's xformOp:transform

Why this shape: viewers (usdview/Hydra, Blender's importer) only see prims and the
prototypes relationship when they are defined in the root or a layer it sublayers, clips
contributing nothing but time samples; an animated value authored as a default freezes the
cache at its first frame; and stage metadata on any layer but the root is ignored (Blender
then assumes centimetres and 24 fps). With a per-frame particle count USD interpolates
nothing between samples, so velocities (for motion blur) and ids (for tracking) are written.

Crash safety: every file is written under a temporary name and renamed
(:mod:`foam_warp.io.atomic`). A frame's clip is renamed into place first, then the root is
rewritten to list it, so after every frame the root is a complete, valid stage. A killed
run loses at most the frame being written; ``resume=True`` picks up the frames already in
``frames/`` and continues.

Matrices (solid transforms, the camera) are 4x4 numpy-style world matrices acting on
column vectors, ``x_world = M @ (x, 1)``, translation in ``M[:3, 3]`` and last row
(0, 0, 0, 1), the convention of the projection matrix P. USD stores the transpose (row
vectors); the conversion happens here.

This module imports ``pxr``; ``import foam_warp`` does not import it.
"""
from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, Vt

from .atomic import atomic_output_path, remove_stale_temps

FRAMES_DIR = "frames"
CLIP_MANIFEST = "manifest.usda"
WORLD = Sdf.Path("/World")
WATER = WORLD.AppendChild("Water")
FOAM = WORLD.AppendChild("Foam")
SOLIDS = WORLD.AppendChild("Solids")
CAMERA = WORLD.AppendChild("Camera")
TRANSFORM_OP = "xformOp:transform"
CAMERA_KEYS = ("focal_length", "horizontal_aperture", "vertical_aperture", "clipping_range")

WATER_COLOR = (0.8, 0.5, 0.3)
FOAM_COLOR = (1.0, 1.0, 1.0)
SOLID_COLOR = (0.55, 0.55, 0.6)

_FRAME_RE = re.compile(r"^(\d{4,})\.usdc$")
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


def scan_frames(frames_dir: str | Path) -> dict[int, str]:
    """Frame number -> file name of every complete frame layer in ``frames_dir``."""
    frames_dir = Path(frames_dir)
    found = {}
    if frames_dir.is_dir():
        for entry in frames_dir.iterdir():
            m = _FRAME_RE.match(entry.name)
            if m and entry.is_file():
                found[int(m.group(1))] = entry.name
    return dict(sorted(found.items()))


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


def _prim_name(name: str, taken: set[str]) -> str:
    base = Tf.MakeValidIdentifier(str(name))
    out, k = base, 1
    while out in taken:
        out, k = f"{base}_{k}", k + 1
    taken.add(out)
    return out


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


class UsdWriter:
    """Writes a run as a USD stage of value clips, one frame at a time (see the module docstring).

    ``camera``: ``Camera.usd_camera_params()``: focal_length, horizontal_aperture,
    vertical_aperture (one unit; only their ratio sets the field of view), clipping_range
    (near, far) in m, camera_to_world (4x4, column vectors; ``transform`` is accepted as
    its alias), optionally projection ("perspective") and usd_matrix (checked to be the
    transpose of camera_to_world); other keys are descriptive and ignored.
    ``solids``: dicts ``{name, points (N, 3) local m, face_vertex_counts, face_vertex_indices}``.
    ``foam_kinds``: prototype names in kind order (foam ``kinds`` index this list).
    ``water_radius``, ``foam_radius``: sphere prototype radii in m.
    ``resume``: keep the frames already in ``frames/`` and continue; otherwise they are removed.
    """

    def __init__(self, out_dir: str | Path, name: str, fps: float, start_frame: int, end_frame: int,
                 camera: dict, solids: list[dict], foam_kinds: list[str], water_radius: float,
                 foam_radius: float, resume: bool = False):
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive, got {fps}")
        if int(end_frame) < int(start_frame):
            raise ValueError(f"end_frame {end_frame} is before start_frame {start_frame}")
        for label, r in (("water_radius", water_radius), ("foam_radius", foam_radius)):
            if not (np.isfinite(r) and r > 0):
                raise ValueError(f"{label} must be positive, got {r}")
        if not foam_kinds:
            raise ValueError("foam_kinds must name at least one foam kind")
        self.out_dir = Path(out_dir)
        self.name = str(name)
        self.fps = float(fps)
        self.start_frame = int(start_frame)
        self.end_frame = int(end_frame)
        self.water_radius = float(water_radius)
        self.foam_radius = float(foam_radius)
        taken: set[str] = set()
        self.foam_kinds = [_prim_name(k, taken) for k in foam_kinds]
        taken = set()
        self.solid_names = [_prim_name(s["name"], taken) for s in solids]
        self.root_path = self.out_dir / f"{self.name}.usda"
        self.topology_path = self.out_dir / f"{self.name}.topology.usda"
        self.frames_dir = self.out_dir / FRAMES_DIR
        self.closed = False
        self.frames: dict[int, str] = {}

        self._camera = self._check_camera(camera)
        topology = self._topology_stage(solids)     # validates every input before touching a file

        self.frames_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_temps(self.out_dir)
        remove_stale_temps(self.frames_dir)
        self.frames = scan_frames(self.frames_dir)
        stale = [] if resume else list(self.frames.values())
        if not resume:
            self.frames = {}
        self._export(topology.GetRootLayer(), self.topology_path)
        self._write_clip_manifest()
        self._write_root()
        for file_name in stale:   # after the new root stopped listing them
            (self.frames_dir / file_name).unlink()

    @property
    def frames_written(self) -> list[int]:
        """Frame numbers the root lists, ascending."""
        return list(self.frames)

    @staticmethod
    def _check_camera(camera: dict) -> dict:
        missing = [k for k in CAMERA_KEYS if k not in camera]
        if "camera_to_world" not in camera and "transform" not in camera:
            missing.append("camera_to_world")
        if missing:
            raise ValueError(f"camera params: missing {missing}")
        near, far = (float(v) for v in camera["clipping_range"])
        if not (0 < near < far):
            raise ValueError(f"camera clipping_range must satisfy 0 < near < far, got ({near}, {far})")
        to_world = camera["camera_to_world"] if "camera_to_world" in camera else camera["transform"]
        if "usd_matrix" in camera and not np.allclose(np.asarray(camera["usd_matrix"]), np.asarray(to_world).T):
            raise ValueError("camera params: usd_matrix is not the transpose of camera_to_world")
        projection = camera.get("projection", UsdGeom.Tokens.perspective)
        if projection not in (UsdGeom.Tokens.perspective, UsdGeom.Tokens.orthographic):
            raise ValueError(f"camera projection must be perspective or orthographic, got {projection!r}")
        return {
            "projection": projection,
            "focal_length": float(camera["focal_length"]),
            "horizontal_aperture": float(camera["horizontal_aperture"]),
            "vertical_aperture": float(camera["vertical_aperture"]),
            "clipping_range": Gf.Vec2f(near, far),
            "transform": usd_matrix(to_world, "camera_to_world"),
        }

    def _set_time_metadata(self, layer: Sdf.Layer) -> None:
        layer.timeCodesPerSecond = self.fps
        layer.framesPerSecond = self.fps

    def _set_stage_metadata(self, layer: Sdf.Layer) -> None:
        """The stage metadata, on ``layer`` itself: viewers read it from the root layer only."""
        layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.Tokens.y)
        layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, 1.0)
        layer.defaultPrim = WORLD.name
        self._set_time_metadata(layer)
        layer.startTimeCode, layer.endTimeCode = self._time_range()

    def _time_range(self) -> tuple[int, int]:
        lo, hi = self.start_frame, self.end_frame
        if self.frames:
            lo, hi = min(lo, next(iter(self.frames))), max(hi, next(reversed(self.frames)))
        return lo, hi

    @staticmethod
    def _export(layer: Sdf.Layer, path: Path) -> None:
        with atomic_output_path(path) as tmp:
            if not layer.Export(str(tmp)):
                raise OSError(f"USD could not write {tmp}")

    def _define_instancer(self, stage: Usd.Stage, path: Sdf.Path, prototypes: list[tuple[str, float, tuple]],
                          scales: bool, accelerations: bool = False) -> None:
        inst = UsdGeom.PointInstancer.Define(stage, path)
        UsdGeom.Scope.Define(stage, path.AppendChild("Prototypes"))
        targets = []
        for proto_name, radius, color in prototypes:
            sphere = UsdGeom.Sphere.Define(stage, path.AppendChild("Prototypes").AppendChild(proto_name))
            sphere.CreateRadiusAttr(radius)
            sphere.CreateExtentAttr(Vt.Vec3fArray([Gf.Vec3f(-radius), Gf.Vec3f(radius)]))
            sphere.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*color)]))
            targets.append(sphere.GetPath())
        inst.CreatePrototypesRel().SetTargets(targets)
        inst.CreatePositionsAttr()
        inst.CreateVelocitiesAttr()
        inst.CreateIdsAttr()
        inst.CreateProtoIndicesAttr()
        inst.CreateExtentAttr()
        if scales:
            inst.CreateScalesAttr()
        if accelerations:
            inst.CreateAccelerationsAttr()

    def _topology_stage(self, solids: list[dict]) -> Usd.Stage:
        stage = Usd.Stage.CreateInMemory(f"{self.name}.topology.usda")
        self._set_stage_metadata(stage.GetRootLayer())
        UsdGeom.Xform.Define(stage, WORLD)
        self._define_instancer(stage, WATER, [("sphere", self.water_radius, WATER_COLOR)], scales=False,
                               accelerations=True)
        self._define_instancer(stage, FOAM, [(k, self.foam_radius, FOAM_COLOR) for k in self.foam_kinds],
                               scales=True)
        UsdGeom.Scope.Define(stage, SOLIDS)
        for prim_name, solid in zip(self.solid_names, solids):
            self._define_solid(stage, SOLIDS.AppendChild(prim_name), solid)
        cam = UsdGeom.Camera.Define(stage, CAMERA)
        c = self._camera
        cam.CreateProjectionAttr(c["projection"])
        cam.CreateFocalLengthAttr(c["focal_length"])
        cam.CreateHorizontalApertureAttr(c["horizontal_aperture"])
        cam.CreateVerticalApertureAttr(c["vertical_aperture"])
        cam.CreateClippingRangeAttr(c["clipping_range"])
        cam.AddTransformOp().Set(c["transform"])
        return stage

    @staticmethod
    def _define_solid(stage: Usd.Stage, path: Sdf.Path, solid: dict) -> None:
        what = f"solid '{solid['name']}'"
        points = np.ascontiguousarray(np.asarray(solid["points"], dtype=np.float32))
        counts = np.ascontiguousarray(np.asarray(solid["face_vertex_counts"]).ravel(), dtype=np.int32)
        indices = np.ascontiguousarray(np.asarray(solid["face_vertex_indices"]).ravel(), dtype=np.int32)
        if points.ndim != 2 or points.shape[1] != 3 or len(points) == 0:
            raise ValueError(f"{what}: points must have shape (N, 3) with N > 0, got {points.shape}")
        if np.any(counts < 3) or int(counts.sum()) != len(indices):
            raise ValueError(f"{what}: face_vertex_counts (each >= 3) must sum to len(face_vertex_indices)")
        if len(indices) and (indices.min() < 0 or indices.max() >= len(points)):
            raise ValueError(f"{what}: face_vertex_indices out of range [0, {len(points)})")
        mesh = UsdGeom.Mesh.Define(stage, path)
        mesh.CreatePointsAttr(Vt.Vec3fArray.FromNumpy(points))
        mesh.CreateFaceVertexCountsAttr(Vt.IntArray.FromNumpy(counts))
        mesh.CreateFaceVertexIndicesAttr(Vt.IntArray.FromNumpy(indices))
        mesh.CreateExtentAttr(Vt.Vec3fArray.FromNumpy(np.stack([points.min(axis=0), points.max(axis=0)])))
        mesh.CreateSubdivisionSchemeAttr(UsdGeom.Tokens.none)
        mesh.CreateDisplayColorAttr(Vt.Vec3fArray([Gf.Vec3f(*SOLID_COLOR)]))
        mesh.AddTransformOp()

    def _write_clip_manifest(self) -> None:
        layer = Sdf.Layer.CreateAnonymous(".usda")
        self._set_time_metadata(layer)
        for path, attrs in self._animated():
            spec = self._over(layer, path)
            for attr_name, type_name in attrs:
                Sdf.AttributeSpec(spec, attr_name, type_name, Sdf.VariabilityVarying)
        self._export(layer, self.frames_dir / CLIP_MANIFEST)

    def _animated(self) -> list[tuple[Sdf.Path, tuple]]:
        out = [(WATER, WATER_ATTRS), (FOAM, FOAM_ATTRS)]
        out += [(SOLIDS.AppendChild(n), ((TRANSFORM_OP, _T.Matrix4d),)) for n in self.solid_names]
        return out

    @staticmethod
    def _over(layer: Sdf.Layer, path: Sdf.Path) -> Sdf.PrimSpec:
        spec = layer.GetPrimAtPath(path)
        if spec is None:
            parent = layer.pseudoRoot if path.GetParentPath() == Sdf.Path.absoluteRootPath \
                else UsdWriter._over(layer, path.GetParentPath())
            spec = Sdf.PrimSpec(parent, path.name, Sdf.SpecifierOver)
        return spec

    def _write_root(self) -> None:
        layer = Sdf.Layer.CreateAnonymous(f"{self.name}.usda")
        self._set_stage_metadata(layer)
        layer.subLayerPaths.append(f"./{self.topology_path.name}")
        world = self._over(layer, WORLD)
        if self.frames:
            frames = list(self.frames)
            world.SetInfo("clips", {"default": {
                "assetPaths": Sdf.AssetPathArray([Sdf.AssetPath(f"./{FRAMES_DIR}/{f}") for f in self.frames.values()]),
                "primPath": WORLD.pathString,
                "active": Vt.Vec2dArray([Gf.Vec2d(f, i) for i, f in enumerate(frames)]),
                "times": Vt.Vec2dArray([Gf.Vec2d(f, f) for f in frames]),
                "manifestAssetPath": Sdf.AssetPath(f"./{FRAMES_DIR}/{CLIP_MANIFEST}"),
            }})
        self._export(layer, self.root_path)

    def write_frame(self, frame: int, water: dict, foam: dict | None, solid_transforms: list) -> None:
        """Writes frame ``frame`` (its USD time code) as ``frames/NNNN.usdc`` and relists the root.

        ``water``: positions (N, 3) m, velocities (N, 3) m/s, ids (N,) int64, and optionally
        accelerations (N, 3) m/s^2 (the velocity change of the last step over its length: what a
        foam re-run from the cache needs, foam_warp/foam/water.py).
        ``foam``: positions (M, 3), velocities (M, 3), ids (M,) int64, kinds (M,) int32 indexing
        ``foam_kinds``, scales (M,) or (M, 3) (optional, default 1); ``None`` means no foam
        (empty arrays are written). ``solid_transforms``: one 4x4 world matrix per solid.
        Writing a frame that exists replaces it.
        """
        if self.closed:
            raise RuntimeError(f"UsdWriter for {self.root_path} is closed")
        frame = int(frame)
        if frame < 0:
            raise ValueError(f"frame must be >= 0, got {frame}")
        if len(solid_transforms) != len(self.solid_names):
            raise ValueError(f"expected {len(self.solid_names)} solid transforms, got {len(solid_transforms)}")
        layer = Sdf.Layer.CreateAnonymous(".usdc")
        self._set_time_metadata(layer)
        t = float(frame)

        n = len(np.asarray(water["positions"]))
        pos = _points(water, "positions", n, "water")
        self._samples(layer, WATER, t, {
            "positions": Vt.Vec3fArray.FromNumpy(pos),
            "velocities": Vt.Vec3fArray.FromNumpy(_points(water, "velocities", n, "water")),
            "ids": Vt.Int64Array.FromNumpy(_vector(water, "ids", n, np.int64, "water")),
            "protoIndices": Vt.IntArray(n),
            "extent": Vt.Vec3fArray.FromNumpy(instancer_extent(pos, self.water_radius)),
        } | ({"accelerations": Vt.Vec3fArray.FromNumpy(_points(water, "accelerations", n, "water"))}
             if "accelerations" in water else {}))

        foam = foam if foam is not None else {}
        m = len(np.asarray(foam["positions"])) if "positions" in foam else 0
        if m == 0:
            foam = {"positions": np.zeros((0, 3), np.float32), "velocities": np.zeros((0, 3), np.float32),
                    "ids": np.zeros(0, np.int64), "kinds": np.zeros(0, np.int32)}
        fpos = _points(foam, "positions", m, "foam")
        kinds = _vector(foam, "kinds", m, np.int32, "foam")
        if m and (kinds.min() < 0 or kinds.max() >= len(self.foam_kinds)):
            raise ValueError(f"foam.kinds must lie in [0, {len(self.foam_kinds)}), got [{kinds.min()}, {kinds.max()}]")
        scales = _scales(foam, m, "foam")
        self._samples(layer, FOAM, t, {
            "positions": Vt.Vec3fArray.FromNumpy(fpos),
            "velocities": Vt.Vec3fArray.FromNumpy(_points(foam, "velocities", m, "foam")),
            "ids": Vt.Int64Array.FromNumpy(_vector(foam, "ids", m, np.int64, "foam")),
            "protoIndices": Vt.IntArray.FromNumpy(kinds),
            "scales": Vt.Vec3fArray.FromNumpy(scales),
            "extent": Vt.Vec3fArray.FromNumpy(instancer_extent(fpos, self.foam_radius, scales)),
        })

        for prim_name, m4 in zip(self.solid_names, solid_transforms):
            self._samples(layer, SOLIDS.AppendChild(prim_name), t,
                          {TRANSFORM_OP: usd_matrix(m4, f"solid '{prim_name}' transform")})

        file_name = frame_file_name(frame)
        self._export(layer, self.frames_dir / file_name)
        self.frames[frame] = file_name
        self.frames = dict(sorted(self.frames.items()))
        self._write_root()

    def _samples(self, layer: Sdf.Layer, path: Sdf.Path, t: float, values: dict[str, Any]) -> None:
        spec = self._over(layer, path)
        for attr_name, value in values.items():
            Sdf.AttributeSpec(spec, attr_name, _ATTR_TYPES[attr_name], Sdf.VariabilityVarying)
            layer.SetTimeSample(path.AppendProperty(attr_name), t, value)

    def close(self) -> None:
        """Rewrites the root a last time and refuses further frames (idempotent)."""
        if not self.closed:
            self._write_root()
            self.closed = True

    def __enter__(self) -> "UsdWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
