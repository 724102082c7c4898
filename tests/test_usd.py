"""The USD cache (foam_warp.io.usd): composed values, layer structure, validation, resume, crashes."""
import os
import shutil
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from pxr import Gf, Sdf, Usd, UsdGeom, UsdValidation  # noqa: E402

from foam_warp.io import atomic, usd  # noqa: E402
from foam_warp.io.usd import UsdWriter  # noqa: E402

FPS = 24.0
KINDS = ["spray", "surface_foam", "bubble"]
WATER_R = 0.01
FOAM_R = 0.004
# (water count, foam count) per frame; frame 2 has no foam at all.
COUNTS = {1: (50, 7), 2: (80, 0), 3: (65, 12)}


def box_solid(name="box"):
    corners = np.array([[x, y, z] for x in (-0.1, 0.1) for y in (-0.2, 0.2) for z in (-0.05, 0.05)], np.float32)
    indices = [0, 1, 3, 2, 4, 6, 7, 5, 0, 4, 5, 1, 2, 3, 7, 6, 0, 2, 6, 4, 1, 5, 7, 3]
    return {"name": name, "points": corners, "face_vertex_counts": [4] * 6, "face_vertex_indices": indices}


def camera_params():
    """The dict ``Camera.usd_camera_params()`` returns (its descriptive keys included)."""
    cam_to_world = np.eye(4)
    cam_to_world[:3, 3] = (0.75, 1.6, 2.6)
    return {"projection": "perspective", "focal_length": 24.0, "horizontal_aperture": 20.955,
            "vertical_aperture": 15.716, "clipping_range": (0.05, 20.0), "camera_to_world": cam_to_world,
            "usd_matrix": cam_to_world.T.copy(), "position": (0.75, 1.6, 2.6), "fov_deg": 36.2}


def solid_matrix(frame):
    """A rotation about y by 0.3 rad per frame about a pivot, plus a translation."""
    a = 0.3 * frame
    m = np.eye(4)
    m[:3, :3] = [[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]]
    m[:3, 3] = (0.5 + 0.01 * frame, 0.3, 0.5)
    return m


def frame_data(frame):
    rng = np.random.default_rng(frame)
    n, m = COUNTS[frame]
    water = {"positions": rng.random((n, 3), dtype=np.float32),
             "velocities": rng.standard_normal((n, 3)).astype(np.float32),
             "ids": (np.int64(1) << 40) + rng.permutation(1000)[:n].astype(np.int64)}
    foam = None
    if m:
        foam = {"positions": rng.random((m, 3), dtype=np.float32),
                "velocities": rng.standard_normal((m, 3)).astype(np.float32),
                "ids": np.arange(m, dtype=np.int64) + 10 * frame,
                "kinds": (np.arange(m) % 3).astype(np.int32),
                "scales": rng.uniform(0.2, 1.0, m).astype(np.float32)}
    return water, foam


def make_writer(out, resume=False, start=1):
    return UsdWriter(out, "scene", fps=FPS, start_frame=start, camera=camera_params(),
                     solids=[box_solid()], foam_kinds=KINDS, water_radius=WATER_R, foam_radius=FOAM_R,
                     resume=resume)


def write(writer, frames):
    for f in frames:
        water, foam = frame_data(f)
        writer.write_frame(f, water, foam, [solid_matrix(f)])


def open_stage(out):
    """A fresh stage: drops cached layers so files rewritten on disk are read again."""
    root = str(Path(out) / "scene.usda")
    for path in [*Path(out).glob("*.usd*"), *Path(out).glob("frames/*.usd*")]:
        layer = Sdf.Layer.Find(str(path))
        if layer:
            layer.Reload(force=True)
    stage = Usd.Stage.Open(root)
    assert stage is not None
    return stage


def check_frame(stage, frame):
    water, foam = frame_data(frame)
    t = Usd.TimeCode(frame)
    w = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Water"))
    n = len(water["positions"])
    for name in ("positions", "velocities", "ids", "protoIndices"):
        assert len(w.GetPrim().GetAttribute(name).Get(t)) == n, name
    np.testing.assert_array_equal(np.asarray(w.GetPositionsAttr().Get(t)), water["positions"])
    np.testing.assert_array_equal(np.asarray(w.GetVelocitiesAttr().Get(t)), water["velocities"])
    np.testing.assert_array_equal(np.asarray(w.GetIdsAttr().Get(t)), water["ids"])
    np.testing.assert_array_equal(np.asarray(w.GetProtoIndicesAttr().Get(t)), np.zeros(n, np.int32))

    f = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Foam"))
    m = 0 if foam is None else len(foam["positions"])
    for name in ("positions", "velocities", "ids", "protoIndices", "scales"):
        assert len(f.GetPrim().GetAttribute(name).Get(t)) == m, name
    if m:
        np.testing.assert_array_equal(np.asarray(f.GetPositionsAttr().Get(t)), foam["positions"])
        np.testing.assert_array_equal(np.asarray(f.GetVelocitiesAttr().Get(t)), foam["velocities"])
        np.testing.assert_array_equal(np.asarray(f.GetIdsAttr().Get(t)), foam["ids"])
        np.testing.assert_array_equal(np.asarray(f.GetProtoIndicesAttr().Get(t)), foam["kinds"])
        np.testing.assert_allclose(np.asarray(f.GetScalesAttr().Get(t)),
                                   np.repeat(foam["scales"][:, None], 3, axis=1))

    for inst in (w, f):
        extent = inst.GetExtentAttr()
        assert frame in extent.GetTimeSamples()
        assert extent.GetResolveInfo(t).GetSource() == Usd.ResolveInfoSourceValueClips
        authored = np.asarray(extent.Get(t))
        np.testing.assert_allclose(authored, np.asarray(inst.ComputeExtentAtTime(t, t)), rtol=1e-6, atol=1e-7)
        pos = np.asarray(inst.GetPositionsAttr().Get(t)).reshape(-1, 3)
        if len(pos):
            assert np.all(authored[0] <= pos.min(axis=0)) and np.all(pos.max(axis=0) <= authored[1])
        else:
            assert np.all(authored[0] > authored[1])  # USD's empty range

    solid = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Solids/box"))
    local = np.array([0.1, -0.2, 0.05])
    world = np.asarray(solid.ComputeLocalToWorldTransform(t).Transform(Gf.Vec3d(*local)))
    np.testing.assert_allclose(world, (solid_matrix(frame) @ np.append(local, 1.0))[:3], atol=1e-12)


def test_stage_metadata_sits_on_the_root_layer(tmp_path):
    with make_writer(tmp_path) as w:
        write(w, [1, 2, 3])
    stage = open_stage(tmp_path)
    assert UsdGeom.GetStageUpAxis(stage) == UsdGeom.Tokens.y
    assert UsdGeom.GetStageMetersPerUnit(stage) == 1.0
    assert stage.GetDefaultPrim().GetPath() == Sdf.Path("/World")
    assert stage.GetTimeCodesPerSecond() == FPS and stage.GetFramesPerSecond() == FPS
    assert (stage.GetStartTimeCode(), stage.GetEndTimeCode()) == (1.0, 3.0)
    root = stage.GetRootLayer()
    assert root.realPath == str((tmp_path / "scene.usda").resolve())
    info = root.pseudoRoot
    assert info.GetInfo("upAxis") == "Y" and info.GetInfo("metersPerUnit") == 1.0
    assert root.defaultPrim == "World"
    assert root.HasTimeCodesPerSecond() and root.timeCodesPerSecond == FPS
    assert root.HasFramesPerSecond() and root.framesPerSecond == FPS
    assert root.HasStartTimeCode() and root.startTimeCode == 1.0
    assert root.HasEndTimeCode() and root.endTimeCode == 3.0


def test_every_frame_round_trips(tmp_path):
    with make_writer(tmp_path) as w:
        write(w, [1, 2, 3])
    stage = open_stage(tmp_path)
    for name in ("positions", "velocities", "ids", "protoIndices", "extent"):
        for prim in ("/World/Water", "/World/Foam"):
            assert stage.GetPrimAtPath(prim).GetAttribute(name).GetTimeSamples() == [1.0, 2.0, 3.0]
    for frame in COUNTS:
        check_frame(stage, frame)
    xf = UsdGeom.Xformable(stage.GetPrimAtPath("/World/Solids/box"))
    mats = [np.asarray(xf.ComputeLocalToWorldTransform(Usd.TimeCode(f))) for f in COUNTS]
    assert not np.allclose(mats[0], mats[1]) and not np.allclose(mats[1], mats[2])
    # The template clips resolve to frames/k.usdc for frame k, and nothing else.
    clips = Usd.ClipsAPI(stage.GetPrimAtPath("/World"))
    assert clips.GetClipTemplateAssetPath() == "./frames/####.usdc"
    resolved = [Path(a.resolvedPath) for a in clips.ComputeClipAssetPaths()]
    assert resolved == [(tmp_path / "frames" / f"{f:04d}.usdc").resolve() for f in COUNTS]


def test_root_has_a_constant_size(tmp_path):
    """The root names its clips by a template: frame 10 and frame 200 cost the same root."""
    w = make_writer(tmp_path)
    water, _ = frame_data(1)
    sizes = {}
    for f in range(1, 201):
        w.write_frame(f, water, None, [solid_matrix(f)])
        if f in (10, 99, 200):
            sizes[f] = len((tmp_path / "scene.usda").read_text())
    w.close()
    assert sizes[200] - sizes[10] <= 2        # one more digit in each of the two end times
    stage = open_stage(tmp_path)
    assert stage.GetEndTimeCode() == 200.0
    positions = stage.GetPrimAtPath("/World/Water").GetAttribute("positions")
    assert positions.GetResolveInfo(Usd.TimeCode(137)).GetSource() == Usd.ResolveInfoSourceValueClips
    np.testing.assert_array_equal(np.asarray(positions.Get(Usd.TimeCode(137))), water["positions"])


def test_prototypes_and_camera(tmp_path):
    with make_writer(tmp_path) as w:
        write(w, [1])
    stage = open_stage(tmp_path)
    water = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Water"))
    foam = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Foam"))
    assert [str(p) for p in water.GetPrototypesRel().GetTargets()] == ["/World/Water/Prototypes/sphere"]
    targets = foam.GetPrototypesRel().GetTargets()
    assert [p.name for p in targets] == KINDS
    for path, radius in [(p, WATER_R) for p in water.GetPrototypesRel().GetTargets()] + \
                        [(p, FOAM_R) for p in targets]:
        sphere = UsdGeom.Sphere(stage.GetPrimAtPath(path))
        assert sphere and sphere.GetRadiusAttr().Get() == pytest.approx(radius)
        assert stage.GetPrimAtPath(path.GetParentPath()).IsA(UsdGeom.Scope)

    cam = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera"))
    params = camera_params()
    gf_cam = cam.GetCamera(Usd.TimeCode(1))
    assert gf_cam.focalLength == pytest.approx(params["focal_length"])
    assert gf_cam.horizontalAperture == pytest.approx(params["horizontal_aperture"])
    assert gf_cam.verticalAperture == pytest.approx(params["vertical_aperture"])
    assert (gf_cam.clippingRange.min, gf_cam.clippingRange.max) == pytest.approx((0.05, 20.0))
    np.testing.assert_allclose(np.asarray(gf_cam.transform).T, params["camera_to_world"])
    assert cam.GetProjectionAttr().Get() == UsdGeom.Tokens.perspective

    mesh = UsdGeom.Mesh(stage.GetPrimAtPath("/World/Solids/box"))
    solid = box_solid()
    np.testing.assert_array_equal(np.asarray(mesh.GetPointsAttr().Get()), solid["points"])
    assert list(mesh.GetFaceVertexIndicesAttr().Get()) == solid["face_vertex_indices"]
    assert mesh.GetSubdivisionSchemeAttr().Get() == UsdGeom.Tokens.none


def test_what_users_tools_see(tmp_path):
    """docs/design.md#known-traps: prims and prototypes in the root (or topology) layer, clips bring only samples."""
    with make_writer(tmp_path) as w:
        write(w, [1, 2, 3])
    stage = open_stage(tmp_path)
    layer_stack = {layer.identifier for layer in stage.GetLayerStack(includeSessionLayers=False)}
    assert layer_stack == {str((tmp_path / "scene.usda").resolve()),
                           str((tmp_path / "scene.topology.usda").resolve())}
    prims = list(stage.Traverse())
    assert {str(p.GetPath()) for p in prims} >= {"/World", "/World/Water", "/World/Foam", "/World/Camera",
                                                 "/World/Solids/box", "/World/Water/Prototypes/sphere"}
    for prim in prims:
        stack = prim.GetPrimStack()
        assert {spec.layer.identifier for spec in stack} <= layer_stack, prim.GetPath()
        assert any(spec.specifier == Sdf.SpecifierDef and spec.typeName for spec in stack), prim.GetPath()
    for inst in ("/World/Water", "/World/Foam"):
        rel = stage.GetPrimAtPath(inst).GetRelationship("prototypes")
        assert {s.layer.identifier for s in rel.GetPropertyStack()} <= layer_stack
        assert all(stage.GetPrimAtPath(t).IsValid() for t in rel.GetTargets())

    animated = [("/World/Water", n) for n in ("positions", "velocities", "ids", "protoIndices", "extent")]
    animated += [("/World/Foam", n) for n in ("positions", "velocities", "ids", "protoIndices", "scales", "extent")]
    animated += [("/World/Solids/box", "xformOp:transform")]
    for prim_path, name in animated:
        attr = stage.GetPrimAtPath(prim_path).GetAttribute(name)
        assert attr.Get(Usd.TimeCode.Default()) is None, (prim_path, name)   # never a default
        assert attr.ValueMightBeTimeVarying(), (prim_path, name)
        for f in COUNTS:
            assert attr.GetResolveInfo(Usd.TimeCode(f)).GetSource() == Usd.ResolveInfoSourceValueClips

    # The clip layers hold overs with time samples only: no definitions, no defaults, no relationships.
    for frame_file in sorted((tmp_path / "frames").glob("[0-9][0-9][0-9][0-9].usdc")):
        layer = Sdf.Layer.OpenAsAnonymous(str(frame_file))
        specs = []
        layer.Traverse(Sdf.Path.absoluteRootPath, specs.append)
        for path in specs:
            spec = layer.GetObjectAtPath(path)
            if isinstance(spec, Sdf.PrimSpec):
                assert spec.specifier == Sdf.SpecifierOver and not spec.typeName, path
            elif isinstance(spec, Sdf.AttributeSpec):
                assert not spec.HasDefaultValue() and layer.GetNumTimeSamplesForPath(path) == 1, path
            else:
                assert not isinstance(spec, Sdf.RelationshipSpec), path


def test_usd_validation_finds_no_errors(tmp_path):
    with make_writer(tmp_path) as w:
        write(w, [1, 2, 3])
    stage = open_stage(tmp_path)
    validators = UsdValidation.ValidationRegistry().GetOrLoadAllValidators()
    names = {v.GetMetadata().name for v in validators}
    assert {"usdGeomValidators:StageMetadataChecker", "usdValidation:StageMetadataChecker",
            "usdValidation:CompositionErrorTest", "usdUtilsValidators:MissingReferenceValidator"} <= names
    context = UsdValidation.ValidationContext(validators)
    problems = [(e.GetValidator().GetMetadata().name, e.GetName(), e.GetMessage())
                for e in context.Validate(stage, UsdValidation.ValidationTimeRange())
                if e.GetType() in (UsdValidation.ValidationErrorType.Error, UsdValidation.ValidationErrorType.Warn)]
    assert problems == []
    assert stage.GetCompositionErrors() == []
    # The same validators do flag a clip layer opened on its own (no stage metadata): the check can fail.
    lone = Usd.Stage.Open(str(tmp_path / "frames" / "0001.usdc"))
    flagged = {e.GetName() for e in context.Validate(lone)}
    assert {"MissingUpAxisMetadata", "MissingMetersPerUnitMetadata"} <= flagged

    checker = shutil.which("usdchecker")
    if checker:
        result = subprocess.run([checker, str(tmp_path / "scene.usda")], capture_output=True, text=True)
        assert result.returncode == 0, result.stdout + result.stderr


def test_root_is_valid_after_every_frame(tmp_path):
    w = make_writer(tmp_path)
    stage = open_stage(tmp_path)
    assert stage.GetPrimAtPath("/World/Water").IsA(UsdGeom.PointInstancer)
    for k, frame in enumerate(COUNTS, start=1):
        write(w, [frame])
        stage = open_stage(tmp_path)
        assert stage.GetPrimAtPath("/World/Water").GetAttribute("positions").GetTimeSamples() == \
            [float(f) for f in list(COUNTS)[:k]]
        check_frame(stage, frame)
    w.close()


def test_resume_continues_the_cache(tmp_path):
    w = make_writer(tmp_path)
    write(w, [1, 2])          # not closed: the run stopped here
    resumed = make_writer(tmp_path, resume=True)
    assert resumed.frames_written == [1, 2]
    write(resumed, [3])
    resumed.close()
    stage = open_stage(tmp_path)
    assert stage.GetPrimAtPath("/World/Water").GetAttribute("ids").GetTimeSamples() == [1.0, 2.0, 3.0]
    for frame in COUNTS:
        check_frame(stage, frame)

    fresh = make_writer(tmp_path, resume=False)     # a new run starts an empty cache; removing the
    assert fresh.frames_written == []               # earlier files is --overwrite's (io/outdir.py)
    assert sorted(p.name for p in (tmp_path / "frames").glob("*.usdc")) == ["0001.usdc", "0002.usdc", "0003.usdc"]
    fresh.close()
    stage = open_stage(tmp_path)
    assert stage.GetPrimAtPath("/World/Water").GetAttribute("ids").GetTimeSamples() == []


def test_failed_frame_write_keeps_previous_frames(tmp_path, monkeypatch):
    w = make_writer(tmp_path)
    write(w, [1, 2])
    root_before = (tmp_path / "scene.usda").read_bytes()

    def disk_full(path):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(atomic, "_fsync_file", disk_full)
    with pytest.raises(OSError):
        write(w, [3])
    monkeypatch.undo()
    assert sorted(p.name for p in (tmp_path / "frames").iterdir()) == ["0001.usdc", "0002.usdc", "manifest.usda"]
    assert (tmp_path / "scene.usda").read_bytes() == root_before
    stage = open_stage(tmp_path)
    for frame in (1, 2):
        check_frame(stage, frame)


def test_killed_during_frame_write_loses_only_that_frame(tmp_path):
    """A process killed between writing a frame's temporary file and renaming it."""
    script = textwrap.dedent(f"""
        import os, sys
        sys.path.insert(0, {str(Path(__file__).parent)!r})
        import test_usd
        from foam_warp.io import atomic
        w = test_usd.make_writer({str(tmp_path)!r})
        test_usd.write(w, [1, 2])
        atomic._fsync_file = lambda path: os._exit(3)
        test_usd.write(w, [3])
    """)
    result = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True)
    assert result.returncode == 3, result.stderr
    leftovers = [p.name for p in (tmp_path / "frames").iterdir() if atomic.is_temp_name(p.name)]
    assert len(leftovers) == 1 and leftovers[0].endswith(".usdc")
    assert not (tmp_path / "frames" / "0003.usdc").exists()
    stage = open_stage(tmp_path)
    assert stage.GetPrimAtPath("/World/Water").GetAttribute("positions").GetTimeSamples() == [1.0, 2.0]
    for frame in (1, 2):
        check_frame(stage, frame)

    resumed = make_writer(tmp_path, resume=True)
    assert not any(atomic.is_temp_name(p.name) for p in (tmp_path / "frames").iterdir())
    write(resumed, [3])
    resumed.close()
    stage = open_stage(tmp_path)
    for frame in COUNTS:
        check_frame(stage, frame)


def test_frames_out_of_order_and_rewritten(tmp_path):
    with make_writer(tmp_path, start=1) as w:
        write(w, [3])
        assert open_stage(tmp_path).GetEndTimeCode() == 1.0   # frames 1, 2 missing: nothing named
        assert open_stage(tmp_path).GetPrimAtPath("/World/Water").GetAttribute("ids").GetTimeSamples() == []
        write(w, [1])
        assert open_stage(tmp_path).GetEndTimeCode() == 1.0   # frame 2 missing: the root stops at 1
        write(w, [1])        # rewriting a frame replaces it
        write(w, [2])
    stage = open_stage(tmp_path)
    assert stage.GetEndTimeCode() == 3.0      # 1..3 complete: the root ends at the last of them
    assert stage.GetPrimAtPath("/World/Foam").GetAttribute("ids").GetTimeSamples() == [1.0, 2.0, 3.0]
    for frame in COUNTS:
        check_frame(stage, frame)


def test_bad_inputs_are_refused(tmp_path):
    w = make_writer(tmp_path)
    water, foam = frame_data(1)
    short = dict(water, velocities=water["velocities"][:-1])
    with pytest.raises(ValueError, match="water.velocities"):
        w.write_frame(1, short, foam, [solid_matrix(1)])
    with pytest.raises(ValueError, match="foam.kinds"):
        w.write_frame(1, water, dict(foam, kinds=np.full(len(foam["ids"]), 3, np.int32)), [solid_matrix(1)])
    nan = water["positions"].copy()
    nan[4, 1] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        w.write_frame(1, dict(water, positions=nan), foam, [solid_matrix(1)])
    with pytest.raises(ValueError, match="column vectors"):
        w.write_frame(1, water, foam, [solid_matrix(1).T])
    with pytest.raises(ValueError, match="solid transforms"):
        w.write_frame(1, water, foam, [])
    assert w.frames_written == [] and not list((tmp_path / "frames").glob("*.usdc"))
    w.close()
    with pytest.raises(RuntimeError):
        w.write_frame(1, water, foam, [solid_matrix(1)])
    no_pose = {k: v for k, v in camera_params().items() if k != "camera_to_world"}
    with pytest.raises(ValueError, match="camera_to_world"):
        UsdWriter(tmp_path / "x", "s", FPS, 1, no_pose, [], KINDS, WATER_R, FOAM_R)
    with pytest.raises(ValueError, match="usd_matrix"):
        UsdWriter(tmp_path / "x", "s", FPS, 1, dict(no_pose, camera_to_world=np.eye(4)), [], KINDS,
                  WATER_R, FOAM_R)
    assert not (tmp_path / "x").exists()      # refused before any file was made


def test_scales_per_axis_and_empty_foam_dict(tmp_path):
    w = make_writer(tmp_path, start=0)
    water, _ = frame_data(1)
    m = 4
    scales3 = np.array([[1, 2, 3]] * m, np.float32) * 0.5
    foam = {"positions": np.full((m, 3), 0.5, np.float32), "velocities": np.zeros((m, 3), np.float32),
            "ids": np.arange(m, dtype=np.int64), "kinds": np.array([2, 0, 1, 2], np.int32), "scales": scales3}
    w.write_frame(0, water, foam, [solid_matrix(0)])
    empty = {k: v[:0] for k, v in foam.items()}
    w.write_frame(1, water, empty, [solid_matrix(1)])
    w.close()
    stage = open_stage(tmp_path)
    inst = UsdGeom.PointInstancer(stage.GetPrimAtPath("/World/Foam"))
    np.testing.assert_array_equal(np.asarray(inst.GetScalesAttr().Get(0)), scales3)
    np.testing.assert_allclose(np.asarray(inst.GetExtentAttr().Get(0)),
                               np.asarray(inst.ComputeExtentAtTime(0, 0)), rtol=1e-6)
    assert len(inst.GetPositionsAttr().Get(1)) == 0 and len(inst.GetScalesAttr().Get(1)) == 0


def test_file_permissions_follow_umask(tmp_path):
    with make_writer(tmp_path) as w:
        write(w, [1])
    umask = os.umask(0)
    os.umask(umask)
    for path in (tmp_path / "scene.usda", tmp_path / "frames" / "0001.usdc"):
        assert path.stat().st_mode & 0o777 == 0o666 & ~umask
    assert usd.frame_file_name(7) == "0007.usdc" and usd.frame_file_name(12345) == "12345.usdc"


def test_camera_looks_through_the_projection_of_the_maps(tmp_path):
    """/World/Camera reproduces the screen camera's P = projection @ view (issue 3 point 1)."""
    from types import SimpleNamespace

    camera_mod = pytest.importorskip("foam_warp.screen.camera")
    cam = camera_mod.Camera(
        SimpleNamespace(position=(0.75, 1.6, 2.6), look_at=(0.75, 0.2, 0.5), up=(0, 1, 0), fov_deg=45.0,
                        near=0.05, far=20.0),
        SimpleNamespace(resolution=[40, 30], spacing=2.0))
    alias = {k: v for k, v in cam.usd_camera_params().items() if k not in ("camera_to_world", "usd_matrix")}
    alias["transform"] = cam.usd_camera_params()["camera_to_world"]
    for params in (cam.usd_camera_params(), alias):
        out = tmp_path / str(len(params))
        UsdWriter(out, "scene", FPS, 1, params, [], KINDS, WATER_R, FOAM_R).close()
        stage = open_stage(out)
        frustum = UsdGeom.Camera(stage.GetPrimAtPath("/World/Camera")).GetCamera(1).frustum
        usd_p = np.asarray(frustum.ComputeViewMatrix() * frustum.ComputeProjectionMatrix()).T
        np.testing.assert_allclose(usd_p, cam.P, rtol=1e-5, atol=1e-6)
