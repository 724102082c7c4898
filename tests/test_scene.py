"""Scene files: strict YAML, the schema's checks, --set overrides and the error messages."""
import math
import textwrap

import pytest

from foam_warp.device import DeviceError, check_memory_fit, estimate_particles
from foam_warp.scene.errors import SceneError
from foam_warp.scene.loader import load_scene, parse_yaml, validate_scene
from foam_warp.scene.schema import Scene

DESIGN_EXAMPLE = """\
version: 1
name: two_boxes
seed: 0
time:    {dt: 0.006, fps: 30, frames: 120, cfl: 1.0}
domain:  {lower: [0, 0, 0], upper: [1.5, 1.0, 1.0], resolution: 150}
fluid:
  transfer: flip            # flip | pic | apic
  flip_ratio: 0.97
  particles_per_cell: 8
  gravity: [0, -9.81, 0]
  blocks: [{shape: box, lower: [0, 0, 0], upper: [1.5, 0.4, 1.0]}]
pressure: {preconditioner: mg, tolerance: 1.0e-5, max_iterations: 500}
solids:
  - {name: box_a, shape: box, center: [0.5, 0.3, 0.5], size: [0.1, 0.5, 0.4],
     motion: {type: rotate, axis: [0, 1, 0], pivot: [0.75, 0.3, 0.5], angular_velocity: 2.0}}
emitters: []
forces: []
camera:  {position: [0.75, 1.6, 2.6], look_at: [0.75, 0.2, 0.5], up: [0, 1, 0], fov_deg: 45, near: 0.05, far: 20}
screen:  {resolution: [400, 300], spacing: 2.0, particle_radius: null,
          filter: {alpha: 12.0, eta: 0.05, max_size: 15}}
foam:    {enabled: true, every_step: false, rate: 1.0e6, acceleration: [2.0, 15.0], curvature: [3.0, 20.0],
          weber: [25.0, 400.0], max_particles: 2000000, lifetime: [1.5, 3.0]}
denoiser: {kind: network, checkpoint: default}
output:  {dir: out/two_boxes, usd: true, maps: false, preview: false, checkpoint_every: 0}
"""

MINIMAL = """\
name: tiny
domain: {upper: [1, 1, 1], resolution: 8}
fluid:
  blocks: [{lower: [0, 0, 0], upper: [0.5, 0.5, 1]}]
solids:
  - {shape: sphere, center: [0.7, 0.3, 0.5], radius: 0.1}
emitters:
  - {shape: nozzle, center: [0.5, 0.9, 0.5], radius: 0.05, velocity: [0, -1, 0], rate: 0.001}
"""


def write(tmp_path, text, name="scene.yaml"):
    path = tmp_path / name
    path.write_text(textwrap.dedent(text))
    return path


def error_of(path, overrides=()) -> SceneError:
    with pytest.raises(SceneError) as info:
        load_scene(path, overrides)
    return info.value


def test_design_example_parses(tmp_path):
    scene = load_scene(write(tmp_path, DESIGN_EXAMPLE))
    assert scene.name == "two_boxes"
    assert scene.time.dt == 0.006 and isinstance(scene.time.fps, float)
    assert scene.pressure.tolerance == 1e-5
    assert scene.fluid.blocks[0].upper == (1.5, 0.4, 1.0)
    box = scene.solids[0]
    assert box.size == (0.1, 0.5, 0.4) and box.motion.pivot == (0.75, 0.3, 0.5)
    assert scene.screen.particle_radius is None
    assert scene.foam.lifetime == (1.5, 3.0)
    assert scene.grid().shape == (150, 100, 100)


def test_defaults_are_resolved_and_round_trip(tmp_path):
    scene = load_scene(write(tmp_path, MINIMAL))
    assert scene.output.dir == "out/tiny"
    assert scene.solids[0].name == "solid_0"
    assert scene.emitters[0].direction == (0.0, -1.0, 0.0)  # from the velocity
    assert scene.camera.position is not None and scene.camera.look_at == (0.5, 0.5, 0.5)
    resolved = scene.resolved_dict()
    again = validate_scene(resolved)
    assert again == scene and again.scene_hash() == scene.scene_hash()
    assert len(scene.scene_hash()) == 64
    changed = load_scene(write(tmp_path, MINIMAL), ["seed=1"])
    assert changed.scene_hash() != scene.scene_hash()


def test_defaults_cover_everything_but_name_and_domain(tmp_path):
    scene = load_scene(write(tmp_path, "name: empty\ndomain: {upper: [1, 2, 1]}\n"))
    assert scene.fluid.blocks == [] and scene.solids == [] and scene.time.frames >= 1
    # The default camera sees the whole domain: every corner projects inside the vertical fov.
    cam = scene.camera
    fwd = [l - p for l, p in zip(cam.look_at, cam.position)]
    for corner in [(x, y, z) for x in (0, 1) for y in (0, 2) for z in (0, 1)]:
        to = [c - p for c, p in zip(corner, cam.position)]
        cos = sum(a * b for a, b in zip(fwd, to)) / math.dist(cam.look_at, cam.position) / math.hypot(*to)
        assert math.degrees(math.acos(min(1.0, cos))) < cam.fov_deg / 2


def test_error_message_names_file_key_and_reason(tmp_path):
    path = write(tmp_path, "name: x\ntime: {dt: -1}\ndomain: {upper: [1, 1, 1]}\n")
    err = error_of(path)
    assert (err.file, err.key_path) == (str(path), "time.dt")
    assert str(err) == f"{path}: time.dt: must be > 0 (got -1)"


def test_unknown_key_names_its_path(tmp_path):
    err = error_of(write(tmp_path, MINIMAL.replace("radius: 0.1}", "radius: 0.1, colour: red}")))
    assert err.key_path == "solids[0].colour"
    assert "unknown key 'colour'" in err.reason
    err = error_of(write(tmp_path, MINIMAL + "tme: {dt: 0.01}\n"))
    assert err.key_path == "tme" and "did you mean 'time'?" in err.reason


@pytest.mark.parametrize("override, key, words", [
    ("time.dt='0.01'", "time.dt", "must be a number (got '0.01')"),
    ("time.frames=2.5", "time.frames", "must be an integer"),
    ("time.frames=true", "time.frames", "must be an integer"),
    ("fluid.transfer=flop", "fluid.transfer", "must be one of"),
    ("domain.upper=[1, 1]", "domain.upper", "list of 3 numbers"),
    ("domain.upper=1", "domain.upper", "list of 3 numbers"),
    ("foam.enabled=1", "foam.enabled", "true or false"),
    ("name=3", "name", "must be a string"),
    ("pressure=5", "pressure", "mapping"),
    ("solids=[5]", "solids[0]", "mapping"),
])
def test_wrong_types(tmp_path, override, key, words):
    err = error_of(write(tmp_path, MINIMAL), [override])
    assert err.key_path == key and words in err.reason, str(err)


def test_int_accepted_where_float_expected(tmp_path):
    scene = load_scene(write(tmp_path, MINIMAL), ["time.cfl=2"])
    assert scene.time.cfl == 2.0 and isinstance(scene.time.cfl, float)


@pytest.mark.parametrize("value", [".inf", "-.inf", ".nan", "1e999"])
def test_non_finite_rejected(tmp_path, value):
    err = error_of(write(tmp_path, MINIMAL), [f"fluid.gravity=[0, {value}, 0]"])
    assert err.key_path == "fluid.gravity[1]" and "finite" in err.reason


@pytest.mark.parametrize("override, key", [
    ("time.dt=0", "time.dt"),
    ("time.dt=0.1", "time.dt"),             # longer than a frame at 30 fps
    ("time.fps=-30", "time.fps"),
    ("time.frames=0", "time.frames"),
    ("time.cfl=0", "time.cfl"),
    ("domain.resolution=3", "domain.resolution"),
    ("domain.resolution=1025", "domain.resolution"),
    ("domain.upper=[1, 0, 1]", "domain.upper[1]"),
    ("fluid.flip_ratio=1.5", "fluid.flip_ratio"),
    ("fluid.particles_per_cell=0", "fluid.particles_per_cell"),
    ("fluid.particles_per_cell=65", "fluid.particles_per_cell"),
    ("pressure.tolerance=1", "pressure.tolerance"),
    ("pressure.max_iterations=0", "pressure.max_iterations"),
    ("camera.fov_deg=180", "camera.fov_deg"),
    ("camera.near=0", "camera.near"),
    ("camera.far=0.01", "camera.far"),
    ("screen.resolution=[1, 100]", "screen.resolution[0]"),
    ("screen.spacing=0", "screen.spacing"),
    ("screen.particle_radius=-0.01", "screen.particle_radius"),
    ("screen.filter.alpha=-1", "screen.filter.alpha"),
    ("screen.filter.eta=-1", "screen.filter.eta"),
    ("screen.filter.max_size=1", "screen.filter.max_size"),
    ("screen.filter.max_size=8", "screen.filter.max_size"),
    ("foam.rate=-1", "foam.rate"),
    ("foam.acceleration=[-1, 2]", "foam.acceleration[0]"),
    ("foam.curvature=[5, 2]", "foam.curvature"),
    ("foam.weber=[1]", "foam.weber"),
    ("foam.max_particles=-1", "foam.max_particles"),
    ("foam.lifetime=[2, 1]", "foam.lifetime"),
    ("foam.lifetime=[0, 1]", "foam.lifetime[0]"),
    ("solids[0].radius=0", "solids[0].radius"),
    ("emitters[0].rate=0", "emitters[0].rate"),
    ("emitters[0].stop=0", "emitters[0].stop"),
    ("seed=-1", "seed"),
])
def test_out_of_range(tmp_path, override, key):
    err = error_of(write(tmp_path, MINIMAL), [override])
    assert err.key_path == key, str(err)


def test_all_problems_are_listed(tmp_path):
    err = error_of(write(tmp_path, MINIMAL), ["time.frames=0", "foam.rate=-1"])
    assert [k for k, _ in err.problems] == ["time.frames", "foam.rate"]
    assert str(err) == f"{err.file}: time.frames: must be >= 1 (got 0) (set by --set) (and 1 more problem)"


@pytest.mark.parametrize("override, key", [
    ("fluid.blocks[0].upper=[1.2, 0.5, 1]", "fluid.blocks[0].upper"),
    ("fluid.blocks[0].lower=[-0.1, 0, 0]", "fluid.blocks[0].lower"),
    ("fluid.blocks[0]={shape: sphere, center: [0.9, 0.5, 0.5], radius: 0.2}", "fluid.blocks[0].center"),
    ("solids[0].center=[1.15, 0.3, 0.5]", "solids[0].center"),
    ("solids[0]={shape: box, center: [0.5, 1.7, 0.5], size: [0.2, 1.2, 0.2]}", "solids[0].center"),
    ("solids[0]={shape: cylinder, center: [0.5, -0.6, 0.5], radius: 0.3, height: 0.9, axis: [1, 1, 0]}",
     "solids[0].center"),
    ("emitters[0].center=[0.5, 1.1, 0.5]", "emitters[0].center"),
])
def test_objects_outside_domain(tmp_path, override, key):
    err = error_of(write(tmp_path, MINIMAL), [override])
    assert err.key_path == key and "outside the domain" in err.reason, str(err)


@pytest.mark.parametrize("override", [
    "solids[0].center=[0.95, 0.3, 0.5]",
    "solids[0]={shape: box, center: [0.5, 0.5, 0.5], size: [0.2, 1.2, 0.2]}",
    "solids[0]={shape: cylinder, center: [0.5, 0.5, 0.5], radius: 0.3, height: 0.9, axis: [1, 1, 0]}",
])
def test_solids_may_cross_the_walls(tmp_path, override):
    """The walls clip a solid as they clip the water: only one wholly outside is refused."""
    load_scene(write(tmp_path, MINIMAL), [override])


def test_emitters_cannot_pour_more_water_than_the_domain_holds(tmp_path):
    """A rate typed as litres instead of m^3/s (1000 into a 1 m^3 box) is refused at load, naming
    the emitter's rate, instead of piling millions of particles a frame into the closed domain."""
    err = error_of(write(tmp_path, MINIMAL), ["emitters[0].rate=1000"])
    assert err.key_path == "emitters[0].rate" and "m^3" in err.reason and "holds" in err.reason, str(err)
    load_scene(write(tmp_path, MINIMAL), ["emitters[0].rate=0.01"])   # a real rate still loads


def test_rotated_box_bounding_box(tmp_path):
    # A 0.9 m square plate 1.1 m above the floor of the 1 m cube is outside it upright; turned
    # 45 degrees about z its diagonal (half 0.64 m) reaches back in.
    box = "{shape: box, size: [0.9, 0.9, 0.1], motion: {type: keyframes, keyframes: [%s]}}"
    turned = "{time: 0, position: [0.5, 1.55, 0.5], rotation_deg: [0, 0, 45]}"
    upright = "{time: 1, position: [0.5, 1.55, 0.5]}"
    scene = load_scene(write(tmp_path, MINIMAL), ["solids[0]=" + box % turned])
    assert scene.solids[0].center == (0.5, 1.55, 0.5)
    err = error_of(write(tmp_path, MINIMAL), ["solids[0]=" + box % f"{turned}, {upright}"])
    assert err.key_path == "solids[0].motion.keyframes[1].position"


def test_mesh_bounding_box_and_missing_file(tmp_path):
    (tmp_path / "tri.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    mesh = "solids[0]={shape: mesh, path: tri.obj, center: [0.1, 0.1, 0.1], scale: %s}"
    assert load_scene(write(tmp_path, MINIMAL), [mesh % 0.5]).solids[0].scale == 0.5
    assert error_of(write(tmp_path, MINIMAL), [(mesh % 1.0).replace("[0.1, 0.1", "[1.05, 0.1")]).key_path == "solids[0].center"
    err = error_of(write(tmp_path, MINIMAL), ["solids[0]={shape: mesh, path: nope.obj, center: [0, 0, 0]}"])
    assert err.key_path == "solids[0].path" and "not found" in err.reason


@pytest.mark.parametrize("solid, key, words", [
    ("{shape: box, center: [0.5, 0.5, 0.5]}", "solids[0].size", "required for shape box"),
    ("{shape: sphere, center: [0.5, 0.5, 0.5]}", "solids[0].radius", "required for shape sphere"),
    ("{shape: cylinder, center: [0.5, 0.5, 0.5], radius: 0.1}", "solids[0].height", "required for shape cylinder"),
    ("{shape: mesh, center: [0.5, 0.5, 0.5]}", "solids[0].path", "required for shape mesh"),
    ("{shape: sphere, center: [0.5, 0.5, 0.5], radius: 0.1, size: [1, 1, 1]}", "solids[0].size", "not used by shape sphere"),
    ("{shape: sphere, radius: 0.1}", "solids[0].center", "required"),
    ("{shape: sphere, center: [0.5, 0.5, 0.5], radius: 0.1, motion: {type: rotate}}",
     "solids[0].motion.angular_velocity", "required for type rotate"),
    ("{shape: sphere, center: [0.5, 0.5, 0.5], radius: 0.1, motion: {type: translate}}",
     "solids[0].motion.velocity", "required for type translate"),
    ("{shape: sphere, center: [0.5, 0.5, 0.5], radius: 0.1, motion: {type: static, angular_velocity: 1}}",
     "solids[0].motion.angular_velocity", "not used by type static"),
    ("{shape: sphere, radius: 0.1, motion: {type: keyframes, keyframes: []}}",
     "solids[0].motion.keyframes", "at least one"),
    ("{shape: sphere, radius: 0.1, motion: {type: keyframes, keyframes: [{time: 1, position: [0.5, 0.5, 0.5]},"
     " {time: 0.5, position: [0.5, 0.5, 0.5]}]}}", "solids[0].motion.keyframes[1].time", "must be >"),
    ("{shape: sphere, center: [0.4, 0.5, 0.5], radius: 0.1, motion: {type: keyframes, keyframes:"
     " [{time: 0, position: [0.5, 0.5, 0.5]}]}}", "solids[0].center", "keyframes[0].position"),
    ("{shape: sphere, center: [0.5, 0.5, 0.5], radius: 0.1, motion: {type: rotate, angular_velocity: 1, axis: [0, 0, 0]}}",
     "solids[0].motion.axis", "zero vector"),
    ("{name: 'bad name', shape: sphere, center: [0.5, 0.5, 0.5], radius: 0.1}", "solids[0].name", "must match"),
])
def test_shape_and_motion_specific_keys(tmp_path, solid, key, words):
    err = error_of(write(tmp_path, MINIMAL), ["solids[0]=" + solid])
    assert err.key_path == key and words in err.reason, str(err)


def test_motion_defaults_resolved(tmp_path):
    scene = load_scene(write(tmp_path, MINIMAL), ["solids[0].motion={type: rotate, angular_velocity: 2, axis: [0, 2, 0]}"])
    motion = scene.solids[0].motion
    assert motion.pivot == scene.solids[0].center and motion.axis == (0.0, 1.0, 0.0)
    cyl = load_scene(write(tmp_path, MINIMAL), ["solids[0]={shape: cylinder, center: [0.5, 0.5, 0.5], radius: 0.1, height: 0.2}"])
    assert cyl.solids[0].axis == (0.0, 1.0, 0.0)
    upright = "solids[0]={shape: cylinder, center: [0.5, 0.5, 0.5], radius: 0.3, height: 0.9}"
    assert load_scene(write(tmp_path, MINIMAL), [upright]).solids[0].height == 0.9  # tilted, it is outside


def test_duplicate_solid_names(tmp_path):
    text = MINIMAL.replace("radius: 0.1}", "radius: 0.1, name: s}\n  - {name: s, shape: sphere, center: [0.2, 0.7, 0.5], radius: 0.1}")
    err = error_of(write(tmp_path, text))
    assert err.key_path == "solids[1].name"


def test_yaml_numbers_and_booleans():
    data = parse_yaml("a: 1e-5\nb: 1E+3\nc: -2e4\nd: 3\ne: 0.5\nf: yes\ng: no\nh: on\ni: off\nj: true\nk: False\nl: null\n", "t")
    assert data["a"] == 1e-5 and data["b"] == 1000.0 and data["c"] == -20000.0
    assert all(isinstance(data[k], float) for k in "abce") and isinstance(data["d"], int)
    assert [data[k] for k in "fghi"] == ["yes", "no", "on", "off"]
    assert data["j"] is True and data["k"] is False and data["l"] is None


def test_exponent_without_dot_in_a_scene(tmp_path):
    scene = load_scene(write(tmp_path, MINIMAL + "pressure: {tolerance: 1e-5}\n"))
    assert scene.pressure.tolerance == 1e-5


def test_yes_is_not_a_boolean(tmp_path):
    err = error_of(write(tmp_path, MINIMAL + "foam: {enabled: yes}\n"))
    assert err.key_path == "foam.enabled" and "true or false" in err.reason and "'yes'" in err.reason


def test_duplicate_key_rejected_with_line(tmp_path):
    path = write(tmp_path, MINIMAL + "time:\n  dt: 0.01\n  fps: 30\n  dt: 0.02\n")
    err = error_of(path)
    assert err.key_path == "time.dt"
    lines = path.read_text().splitlines()
    second = lines.index("  dt: 0.02") + 1
    first = lines.index("  dt: 0.01") + 1
    assert f"line {second}" in err.reason and f"line {first}" in err.reason
    assert error_of(write(tmp_path, MINIMAL + "name: again\n")).key_path == "name"


def test_file_level_errors(tmp_path):
    missing = error_of(tmp_path / "absent.yaml")
    assert missing.key_path is None and "not found" in str(missing) and str(tmp_path / "absent.yaml") in str(missing)
    syntax = error_of(write(tmp_path, "name: x\ndomain: {upper: [1, 1, 1]\n"))
    assert "line " in syntax.reason
    assert "mapping" in error_of(write(tmp_path, "- 1\n- 2\n")).reason
    assert "mapping" in error_of(write(tmp_path, "")).reason
    version = error_of(write(tmp_path, "version: 2\n" + MINIMAL))
    assert version.key_path == "version" and "unsupported" in version.reason


def test_overrides_nested_and_indexed(tmp_path):
    path = write(tmp_path, MINIMAL)
    scene = load_scene(path, ["time.dt=1e-3", "solids.0.center=[0.6, 0.3, 0.5]", "emitters[0].rate=2e-3",
                              "domain.upper.1=1.5", "foam.lifetime=[1, 2]", "output.dir=elsewhere"])
    assert scene.time.dt == 1e-3
    assert scene.solids[0].center == (0.6, 0.3, 0.5)
    assert scene.emitters[0].rate == 2e-3
    assert scene.domain.upper == (1.0, 1.5, 1.0)
    assert scene.foam.lifetime == (1.0, 2.0) and scene.output.dir == "elsewhere"
    # A section absent from the file is created.
    assert load_scene(path, ["screen.filter.alpha=3"]).screen.filter.alpha == 3.0


@pytest.mark.parametrize("override, words", [
    ("time.dtt=1", "unknown key 'dtt'"),
    ("nope=1", "unknown key 'nope'"),
    ("solids[5].center=[0, 0, 0]", "out of range"),
    ("time.dt.x=1", "has no keys"),
    ("time[0]=1", "not a list"),
    ("time.dt", "KEY=VALUE"),
    ("time..dt=1", "malformed"),
    ("forces[0].strength=1", "forces is not in the file"),
])
def test_bad_override_paths(tmp_path, override, words):
    err = error_of(write(tmp_path, MINIMAL), [override])
    assert words in str(err), str(err)


def test_override_value_error_is_marked(tmp_path):
    err = error_of(write(tmp_path, MINIMAL), ["time.dt=-1"])
    assert err.key_path == "time.dt" and "(set by --set)" in err.reason


def test_override_by_another_option_names_it(tmp_path):
    err = error_of(write(tmp_path, MINIMAL), [("time.frames=0", "--frames")])
    assert err.key_path == "time.frames" and err.reason.endswith("(set by --frames)"), err.reason


def test_shipped_scenes_load():
    from pathlib import Path

    for path in sorted((Path(__file__).parents[1] / "scenes").glob("*.yaml")):
        scene = load_scene(path)
        assert scene.name == path.stem


def test_memory_check_names_the_key(tmp_path):
    scene = load_scene(write(tmp_path, MINIMAL))
    dx = scene.grid().dx
    expected = (0.5 * 0.5 * 1.0 + 0.001 * scene.duration()) / dx**3 * scene.fluid.particles_per_cell
    assert estimate_particles(scene) == round(expected)
    check_memory_fit(scene, "cpu", free=10**12)
    big_grid = load_scene(write(tmp_path, MINIMAL), ["domain.resolution=1024", "foam.enabled=false"])
    with pytest.raises(DeviceError) as info:
        check_memory_fit(big_grid, "cpu", free=2**30)
    assert info.value.key_path == "fluid.particles_per_cell"
    dense = load_scene(write(tmp_path, MINIMAL), ["domain.resolution=512", "fluid.blocks=[]", "emitters=[]"])
    with pytest.raises(DeviceError) as info:
        check_memory_fit(dense, "cpu", free=2**30)
    assert info.value.key_path == "domain.resolution" and "domain.resolution" in str(info.value)
    foam = load_scene(write(tmp_path, MINIMAL), ["foam.max_particles=100000000"])
    with pytest.raises(DeviceError) as info:
        check_memory_fit(foam, "cpu", free=2**30)
    assert info.value.key_path == "foam.max_particles"


def test_scene_from_dict_errors_name_the_source():
    with pytest.raises(SceneError) as info:
        validate_scene({"name": "x"})
    assert str(info.value) == "<scene>: domain: required key is missing"
    assert isinstance(validate_scene({"name": "x", "domain": {"upper": [1, 1, 1]}}), Scene)


def test_show_value_stays_short_for_huge_values():
    from foam_warp.scene.errors import show_value

    shared = list(range(1000))
    huge = [shared] * 10**6  # a million references: rendering must stop after a few
    text = show_value(huge)
    assert len(text) <= 60 and text.startswith("[[0, 1, 2")
    assert show_value("x" * 10**7) == "'" + "x" * 56 + "..."
