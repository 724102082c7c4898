"""USD cache of a run: a root layer, a topology layer and one value-clip layer per frame.

Layout written under ``out_dir`` (docs/design.md#usd-layout and #known-traps)::

    <name>.usda             root: stage metadata (upAxis Y, metersPerUnit 1, defaultPrim
                            /World, timeCodesPerSecond = framesPerSecond = fps, start time
                            = the first frame, end time = the last complete frame),
                            sublayers the topology, and carries value-clip template
                            metadata on /World (templateAssetPath ./frames/####.usdc,
                            templateStartTime/EndTime/Stride, primPath, manifest)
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

Constant size: the root names its clips by a template (frame k is ``frames/k.usdc``,
zero-padded to 4 digits), so rewriting it costs the same at frame 10 and at frame 10000.

Crash safety: every file is written under a temporary name and renamed
(:mod:`foam_warp.io.atomic`). A frame's clip is renamed into place first, then the root's
end time moves to it, so after every frame the root is a complete, valid stage that ends
at the last complete frame (frames ``start..end`` all exist: a frame written out of order
waits until the frames before it are there). A killed run loses at most the frames being
written; ``resume=True`` picks up the contiguous frames already in ``frames/`` and continues.

Matrices (solid transforms, the camera) are 4x4 numpy-style world matrices acting on
column vectors, ``x_world = M @ (x, 1)``, translation in ``M[:3, 3]`` and last row
(0, 0, 0, 1), the convention of the projection matrix P. USD stores the transpose (row
vectors); the conversion happens here.

This module imports ``pxr``; ``import foam_warp`` does not import it.
"""
from __future__ import annotations

import re
from pathlib import Path

import numpy as np
from pxr import Gf, Sdf, Tf, Usd, UsdGeom, Vt

from .atomic import remove_stale_temps
from .usd_layer import (FOAM, FOAM_ATTRS, SOLIDS, TRANSFORM_OP, WATER, WATER_ATTRS, WORLD, LayerSpec, _T,
                        export_layer, frame_file_name, instancer_extent, over, set_time_metadata, usd_matrix,
                        write_frame_layer)

__all__ = ["UsdWriter", "frame_file_name", "instancer_extent", "scan_frames", "usd_matrix"]

FRAMES_DIR = "frames"
CLIP_MANIFEST = "manifest.usda"
CLIP_TEMPLATE = "####.usdc"   # USD pads the frame number to the count of '#': frame_file_name
CAMERA = WORLD.AppendChild("Camera")
CAMERA_KEYS = ("focal_length", "horizontal_aperture", "vertical_aperture", "clipping_range")

WATER_COLOR = (0.8, 0.5, 0.3)
FOAM_COLOR = (1.0, 1.0, 1.0)
SOLID_COLOR = (0.55, 0.55, 0.6)

_FRAME_RE = re.compile(r"^(\d{4,})\.usdc$")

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


def _prim_name(name: str, taken: set[str]) -> str:
    base = Tf.MakeValidIdentifier(str(name))
    out, k = base, 1
    while out in taken:
        out, k = f"{base}_{k}", k + 1
    taken.add(out)
    return out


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
    ``resume``: keep the frames ``start_frame, start_frame + 1, ...`` already in ``frames/``
    (up to ``last_frame`` when given) and continue after them; the other frame layers there are
    removed, after the root stopped naming them. Without ``resume`` no existing file in
    ``frames/`` is removed (a frame this run writes replaces its file atomically).
    """

    def __init__(self, out_dir: str | Path, name: str, fps: float, start_frame: int,
                 camera: dict, solids: list[dict], foam_kinds: list[str], water_radius: float,
                 foam_radius: float, resume: bool = False, last_frame: int | None = None):
        if not (np.isfinite(fps) and fps > 0):
            raise ValueError(f"fps must be positive, got {fps}")
        for label, r in (("water_radius", water_radius), ("foam_radius", foam_radius)):
            if not (np.isfinite(r) and r > 0):
                raise ValueError(f"{label} must be positive, got {r}")
        if not foam_kinds:
            raise ValueError("foam_kinds must name at least one foam kind")
        self.out_dir = Path(out_dir)
        self.name = str(name)
        self.fps = float(fps)
        self.start_frame = int(start_frame)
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
        self.last_complete = self.start_frame - 1   # frames start_frame..last_complete are on disk
        self._pending: set[int] = set()              # written beyond a gap

        self.layer_spec = LayerSpec(str(self.frames_dir), self.fps, self.start_frame, tuple(self.solid_names),
                                    tuple(self.foam_kinds), self.water_radius, self.foam_radius)
        self._camera = self._check_camera(camera)
        topology = self._topology_stage(solids)     # validates every input before touching a file

        self.frames_dir.mkdir(parents=True, exist_ok=True)
        remove_stale_temps(self.out_dir)
        remove_stale_temps(self.frames_dir)
        # A fresh run leaves frame-named files alone: the root names only frames this run writes,
        # and the earlier run's layers are --overwrite's to remove (io/outdir.py: only the files
        # that run wrote, never a user's file that looks like a frame).
        found = scan_frames(self.frames_dir) if resume else {}
        while self.last_complete + 1 in found and (last_frame is None or self.last_complete < last_frame):
            self.last_complete += 1
        stale = [name for f, name in found.items() if f > self.last_complete]
        export_layer(topology.GetRootLayer(), self.topology_path)
        self._write_clip_manifest()
        self._write_root()
        for file_name in stale:   # after the new root stopped naming them
            (self.frames_dir / file_name).unlink()

    @property
    def frames_written(self) -> list[int]:
        """Frame numbers the root names (``start_frame..last_complete``), ascending."""
        return list(range(self.start_frame, self.last_complete + 1))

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

    def _set_stage_metadata(self, layer: Sdf.Layer) -> None:
        """The stage metadata, on ``layer`` itself: viewers read it from the root layer only."""
        layer.pseudoRoot.SetInfo(UsdGeom.Tokens.upAxis, UsdGeom.Tokens.y)
        layer.pseudoRoot.SetInfo(UsdGeom.Tokens.metersPerUnit, 1.0)
        layer.defaultPrim = WORLD.name
        set_time_metadata(layer, self.fps)
        layer.startTimeCode = self.start_frame
        layer.endTimeCode = max(self.start_frame, self.last_complete)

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
        set_time_metadata(layer, self.fps)
        for path, attrs in self._animated():
            spec = over(layer, path)
            for attr_name, type_name in attrs:
                Sdf.AttributeSpec(spec, attr_name, type_name, Sdf.VariabilityVarying)
        export_layer(layer, self.frames_dir / CLIP_MANIFEST)

    def _animated(self) -> list[tuple[Sdf.Path, tuple]]:
        out = [(WATER, WATER_ATTRS), (FOAM, FOAM_ATTRS)]
        out += [(SOLIDS.AppendChild(n), ((TRANSFORM_OP, _T.Matrix4d),)) for n in self.solid_names]
        return out

    def _write_root(self) -> None:
        layer = Sdf.Layer.CreateAnonymous(f"{self.name}.usda")
        self._set_stage_metadata(layer)
        layer.subLayerPaths.append(f"./{self.topology_path.name}")
        world = over(layer, WORLD)
        if self.last_complete >= self.start_frame:
            world.SetInfo("clips", {"default": {
                "templateAssetPath": f"./{FRAMES_DIR}/{CLIP_TEMPLATE}",
                "templateStartTime": float(self.start_frame),
                "templateEndTime": float(self.last_complete),
                "templateStride": 1.0,
                "primPath": WORLD.pathString,
                "manifestAssetPath": Sdf.AssetPath(f"./{FRAMES_DIR}/{CLIP_MANIFEST}"),
            }})
        export_layer(layer, self.root_path)

    def write_frame(self, frame: int, water: dict, foam: dict | None, solid_transforms: list) -> None:
        """Writes frame ``frame``'s layer (:meth:`write_layer`), then :meth:`publish`-es it."""
        self.write_layer(frame, water, foam, solid_transforms)
        self.publish(frame)

    def publish(self, frame: int) -> None:
        """Marks ``frame``'s layer complete; the root's end time moves over every frame now
        contiguous with the first (the root is rewritten only when it moves)."""
        frame = int(frame)
        if frame <= self.last_complete:
            return
        self._pending.add(frame)
        last = self.last_complete
        while last + 1 in self._pending:
            last += 1
            self._pending.discard(last)
        if last != self.last_complete:
            self.last_complete = last
            self._write_root()

    def write_layer(self, frame: int, water: dict, foam: dict | None, solid_transforms: list) -> None:
        """Writes frame ``frame``'s layer (``usd_layer.write_frame_layer``: arrays, shapes and
        units there); the root does not name it until :meth:`publish`."""
        if self.closed:
            raise RuntimeError(f"UsdWriter for {self.root_path} is closed")
        write_frame_layer(self.layer_spec, frame, water, foam, solid_transforms)

    def close(self) -> None:
        """Refuses further frames (idempotent); the root already ends at the last complete frame."""
        self.closed = True

    def __enter__(self) -> "UsdWriter":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
