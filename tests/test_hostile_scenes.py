"""Degenerate scenes and denoiser checkpoints that load but cannot be right: one error line naming
the file, the key and the reason, exit code 2, no traceback, nothing written, before anything is
simulated. Several problems in one file make one line that names the first and counts the rest.
Solids may cross the domain's walls (clipped like the water); only one wholly outside is refused.

The cases go through ``foam_warp.run.main``; a NaN-weights checkpoint and a file with several
problems also run as real processes, with warnings shown, to see that the line comes alone."""
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch

from foam_warp import run
from foam_warp.denoise.checkpoint import DEFAULT_WEIGHTS, load_checkpoint
from foam_warp.scene.loader import load_scene, validate_scene
from child_env import child_env
from tiny_scenes import TINY

OBJS = {
    "coincident.obj": "v 0.1 0.1 0.1\nv 0.1 0.1 0.1\nv 0.1 0.1 0.1\nv 0.1 0.1 0.1\nf 1 2 3\nf 1 3 4\n",
    "collinear.obj": "v 0 0 0\nv 0.1 0 0\nv 0.2 0 0\nf 1 2 3\n",
    "minute.obj": "v 0 0 0\nv 1e-40 0 0\nv 0 1e-40 0\nf 1 2 3\n",
}


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> Path:
    """Damaged copies of the shipped weights: a 100001-wide kernel, NaN and Inf weights, complex
    weights and a config with a zero-width level (torch warned before it failed)."""
    folder = tmp_path_factory.mktemp("checkpoints")
    ckpt = load_checkpoint(DEFAULT_WEIGHTS)
    weights = ckpt["model"]

    def save(name, config=None, **changed):
        torch.save({**ckpt, "config": {**ckpt["config"], **(config or {})}, "model": {**weights, **changed}},
                   folder / name)

    save("wide.pt", {"kernel": 100001})
    save("nan.pt", **{"encoder.0.0.bias": torch.full_like(weights["encoder.0.0.bias"], float("nan"))})
    inf = weights["head.weight"].clone()
    inf.view(-1)[7] = float("inf")
    save("inf.pt", **{"head.weight": inf})
    save("complex.pt", **{"stem.weight": weights["stem.weight"].to(torch.complex64)})
    save("zero_width.pt", {"channels": [64, 0, 128]})
    return folder


def _network(folder: Path, name: str) -> list[str]:
    return ["--set", f"denoiser={{kind: network, checkpoint: {folder / name}}}"]


def _keyframes(*frames) -> list[str]:
    kf = ", ".join(f"{{time: {t}, position: {p}}}" for t, p in frames)
    return ["--set", f"solids=[{{shape: box, size: [0.1, 0.1, 0.1], motion: {{type: keyframes, keyframes: [{kf}]}}}}]"]


def _mesh(name: str, extra: str = "") -> list[str]:
    return ["--set", f"solids=[{{shape: mesh, path: {name}, center: [0.2, 0.2, 0.2]{extra}}}]"]


# (id, arguments (checkpoints folder -> list), key, words in the reason)
CASES = [
    # Denoiser checkpoints that load but cannot be right.
    ("wide_kernel", lambda c: _network(c, "wide.pt"), "denoiser.checkpoint", "kernel 100001"),
    ("nan_weights", lambda c: _network(c, "nan.pt"), "denoiser.checkpoint",
     "nan.pt: weight encoder.0.0.bias holds non-finite values"),
    ("inf_weights", lambda c: _network(c, "inf.pt"), "denoiser.checkpoint",
     "inf.pt: weight head.weight holds non-finite values"),
    ("complex_weights", lambda c: _network(c, "complex.pt"), "denoiser.checkpoint",
     "weight stem.weight is torch.complex64, not a real floating-point tensor"),
    ("zero_width_level", lambda c: _network(c, "zero_width.pt"), "denoiser.checkpoint",
     "channels must be a list of integers >= 1"),
    # The camera and the screen.
    ("tiny_near", lambda c: ["--set", "camera.near=1e-30"], "camera.near", "must be >= 0.0001"),
    ("far_beyond_depth_precision", lambda c: ["--set", "camera={near: 0.001, far: 100000}"], "camera.far",
     "must be <= 1e+07 x near"),
    ("far_at_near", lambda c: ["--set", "camera={near: 1, far: 1.0000001}"], "camera.far", "must be >= 2 x near"),
    ("tiny_fov", lambda c: ["--set", "camera.fov_deg=1e-300"], "camera.fov_deg", "must be >= 1"),
    ("look_at_on_the_eye", lambda c: ["--set", "camera={position: [0.2, 0.3, 2], look_at: [0.2, 0.3, 2.00000001]}"],
     "camera.look_at", "must be at least 0.0001 m from camera.position"),
    ("tiny_spacing", lambda c: ["--set", "screen.spacing=1e-300"], "screen.spacing", "at least 1 pixel a side"),
    ("huge_screen_in_pixels", lambda c: ["--set", "screen={resolution: [8192, 8192], spacing: 9}"], "screen.spacing",
     "at most 65536 pixels a side"),
    ("tiny_splat", lambda c: ["--set", "screen.particle_radius=1e-5"], "screen.particle_radius",
     "must be >= 0.01 cells"),
    ("huge_filter_alpha", lambda c: ["--set", "screen.filter.alpha=1e30"], "screen.filter.alpha", "must be <= 1e+06"),
    # What only multiplies: tolerances, rates, time gaps, lifetimes, ramps.
    ("tolerance_below_float32", lambda c: ["--set", "pressure.tolerance=1e-30"], "pressure.tolerance",
     "must be >= 1e-06"),
    ("keyframes_too_close", lambda c: _keyframes((0, [0.2, 0.2, 0.2]), (1e-300, [0.3, 0.2, 0.2])),
     "solids[0].motion.keyframes[1].time", "must be >= keyframes[0].time + 0.0001 s"),
    ("keyframes_too_fast", lambda c: _keyframes((0, [0.2, 0.2, 0.2]), (0.001, [0.3, 0.2, 0.2]), (0.01, [1e5, 0.2, 0.2])),
     "solids[0].motion.keyframes[2].position", "more than 1e+06 m/s"),
    ("huge_foam_rate", lambda c: ["--set", "foam.rate=1e300"], "foam.rate", "must be <= 2.14748e+09"),
    ("huge_foam_capacity", lambda c: ["--set", "foam.max_particles=100000000000"], "foam.max_particles",
     "must be <= 2147483647"),
    ("tiny_lifetime", lambda c: ["--set", "foam.lifetime=[1e-300, 1]"], "foam.lifetime[0]", "must be >= 0.0001"),
    ("huge_weber", lambda c: ["--set", "foam.weber=[0, 1e300]"], "foam.weber[1]", "must be <= 1e+18"),
    ("huge_acceleration_ramp", lambda c: ["--set", "foam.acceleration=[0, 1e30]"], "foam.acceleration[1]",
     "must be <= 1e+06"),
    ("huge_checkpoint_every", lambda c: ["--set", "output.checkpoint_every=10000000"], "output.checkpoint_every",
     "must be <= 1000000"),
    ("violent_vortex", lambda c: ["--set", "forces=[{type: vortex, center: [0.25, 0, 0.25], strength: 1e30}]"],
     "forces[0].strength", "peak acceleration"),
    ("vortex_without_softening", lambda c: ["--set", "forces=[{type: vortex, center: [0.25, 0, 0.25], strength: 1, "
                                                     "softening: 1e-300}]"], "forces[0].softening", "must be >= 1e-12"),
    ("vortex_softened_too_little", lambda c: ["--set", "forces=[{type: vortex, center: [0.25, 0, 0.25], strength: 1, "
                                                       "softening: 1e-8}]"], "forces[0].strength", "peak acceleration"),
    # Degenerate geometry.
    ("tiny_box", lambda c: ["--set", "solids=[{shape: box, center: [0.2, 0.2, 0.2], size: [1e-300, 0.1, 0.1]}]"],
     "solids[0].size[0]", "must be >= 1e-06"),
    ("coincident_mesh", lambda c: _mesh("coincident.obj"), "solids[0].path", "every face has zero area"),
    ("collinear_mesh", lambda c: _mesh("collinear.obj"), "solids[0].path", "every face has zero area"),
    ("mesh_scaled_to_nothing", lambda c: _mesh("minute.obj", ", scale: 1e-6"), "solids[0].scale",
     "shrinks the mesh minute.obj below float32 precision"),
    ("domain_beyond_float32", lambda c: ["--set", "domain={lower: [99999, 0, 0], upper: [100000, 0.5, 0.5], "
                                                  "resolution: 64}", "--set", "fluid.blocks=[]"],
     "domain.resolution", "too small for float32 positions"),
    # Solids crossing the walls are allowed; one wholly outside is not.
    ("solid_wholly_outside", lambda c: ["--set", "solids=[{shape: box, center: [0.2, -0.5, 0.2], size: [0.3, 0.6, 0.3]}]"],
     "solids[0].center", "lies entirely outside the domain"),
    # Several problems: one line, the first named, the rest counted.
    ("zero_box", lambda c: ["--set", "solids=[{shape: box, center: [0.2, 0.2, 0.2], size: [0, 0, 0]}]"],
     "solids[0].size[0]", "(and 2 more problems)"),
    ("one_by_one_screen", lambda c: ["--set", "screen.resolution=[1, 1]"], "screen.resolution[0]",
     "(and 1 more problem)"),
    ("flat_cylinder_without_axis", lambda c: ["--set", "solids=[{shape: cylinder, center: [0.2, 0.2, 0.2], radius: 0.1, "
                                                       "height: 0, axis: [0, 0, 0]}]"],
     "solids[0].height", "(and 1 more problem)"),
]


def _setup(folder: Path) -> None:
    (folder / "tiny.yaml").write_text(TINY)
    for name, text in OBJS.items():
        (folder / name).write_text(text)


def _check(code: int, err: str, key: str, words: str, folder: Path) -> None:
    assert code == 2, err
    assert "Traceback" not in err
    assert len(err.splitlines()) == 1, err   # no warning before it, no second problem after it
    assert err.startswith(f"error: tiny.yaml: {key}: "), err
    assert words in err, err
    assert sorted(p.name for p in folder.iterdir()) == sorted(["tiny.yaml", *OBJS])   # nothing written


@pytest.mark.parametrize("args, key, words", [c[1:] for c in CASES], ids=[c[0] for c in CASES])
def test_hostile_scene_is_one_line_and_exit_2(tmp_path, monkeypatch, capsys, checkpoints, args, key, words):
    _setup(tmp_path)
    monkeypatch.chdir(tmp_path)
    code = run.main(["tiny.yaml", "--device", "cpu", *args(checkpoints)])
    _check(code, capsys.readouterr().err, key, words, tmp_path)


@pytest.mark.parametrize("case", ["nan_weights", "zero_box"])
def test_hostile_scene_in_a_real_process(tmp_path, checkpoints, case):
    """With every warning shown (the other CLI tests hide them), the error line comes alone."""
    args, key, words = next(c[1:] for c in CASES if c[0] == case)
    _setup(tmp_path)
    result = subprocess.run([sys.executable, "-m", "foam_warp.run", "tiny.yaml", "--device", "cpu", *args(checkpoints)],
                            cwd=tmp_path, capture_output=True, text=True, timeout=300,
                            env=child_env(PYTHONWARNINGS="always"))
    err = "".join(line + "\n" for line in result.stderr.splitlines() if not line.startswith("Warp CUDA warning:"))
    _check(result.returncode, err, key, words, tmp_path)


def test_problems_make_one_line_naming_the_first_and_counting_the_rest(tmp_path):
    from foam_warp.scene.errors import SceneError

    one = SceneError("a.yaml", "time.dt", "must be > 0")
    assert str(one) == "a.yaml: time.dt: must be > 0"
    three = SceneError("a.yaml", "time.dt", "must be > 0", more=[("seed", "x"), (None, "y")])
    assert str(three) == "a.yaml: time.dt: must be > 0 (and 2 more problems)" and len(three.problems) == 3


def test_projection_is_invertible_at_the_bounds():
    """The camera's bounds keep P and Q = P^-1 finite in float32 and inverse to each other in float64."""
    from foam_warp.screen.camera import Camera

    screen = SimpleNamespace(resolution=(400, 300), spacing=2.0)
    for fov in (1.0, 45.0, 170.0):
        for near, far in ((1e-4, 1e3), (1.0, 2.0), (0.1, 1e6)):
            cam = Camera(SimpleNamespace(position=(0.5, 0.5, 3.0), look_at=(0.5, 0.2, 0.5), up=(0.0, 1.0, 0.0),
                                         fov_deg=fov, near=near, far=far), screen)
            assert np.isfinite(cam.P.astype(np.float32)).all() and np.isfinite(cam.Q.astype(np.float32)).all()
            assert np.allclose(cam.Q @ cam.P, np.eye(4), atol=1e-6)


def test_every_shipped_scene_still_loads():
    root = Path(__file__).resolve().parents[1]
    files = sorted((root / "scenes").glob("*.yaml")) + sorted((root / "training" / "heldout").glob("*.yaml"))
    assert files
    for path in files:
        load_scene(path)


def test_solids_crossing_the_floor_and_a_wall_are_clipped_like_the_water():
    """A box through the floor and a sphere through a wall load and run: the water stays in the
    domain and out of the box (the walls clip the solids as they clip the water)."""
    from foam_warp.simulation import Simulation

    scene = validate_scene({
        "name": "clipped", "time": {"dt": 0.02, "fps": 25, "frames": 3},
        "domain": {"upper": [0.5, 0.5, 0.5], "resolution": 8},
        "fluid": {"particles_per_cell": 2, "blocks": [{"lower": [0, 0, 0], "upper": [0.5, 0.2, 0.5]}]},
        "solids": [{"shape": "box", "center": [0.25, 0.05, 0.25], "size": [0.2, 0.4, 0.2]},
                   {"shape": "sphere", "center": [0.5, 0.3, 0.25], "radius": 0.15}],
        "foam": {"enabled": False}, "denoiser": {"kind": "none"}, "output": {"usd": False, "checkpoint_every": 0}})
    sim = Simulation(scene, device="cpu", write_outputs=False)
    for _ in range(3):
        sim.advance_frame()
    water = sim.solver.water
    x = water.particle_x.numpy()[: int(water.particle_count.numpy()[0])]
    assert len(x) > 300 and np.isfinite(x).all()
    assert (x >= 0).all() and (x <= 0.5).all()
    in_box = np.all((x > [0.15, -1.0, 0.15]) & (x < [0.35, 0.25, 0.35]), axis=1)
    assert not in_box.any()
