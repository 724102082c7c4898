"""Foam re-run from a water cache (issue 11 point 4): with unchanged settings the re-run's foam
is the original run's (bit for bit on the CPU), a changed foam key changes it, and caches that
cannot stand in for the scene are refused with one line and exit code 2."""
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from foam_warp import run as cli
from foam_warp.foam.rerun import WaterCache
from foam_warp.foam.rerun import rerun_simulation
from foam_warp.scene.loader import load_scene
from foam_warp.simulation import Simulation

ROOT = Path(__file__).resolve().parents[1]
SCENE = ROOT / "scenes" / "two_boxes.yaml"
TINY = ["domain.resolution=16", "screen.resolution=[80, 60]", "time.frames=3", "time.dt=0.0166667",
        "denoiser.kind=adaptive", "foam.rate=1.0e7", "foam.max_particles=50000",
        "solids[0].motion.angular_velocity=8", "solids[1].motion.angular_velocity=-8"]  # foam from frame 1


def read_frames(out: Path, frames: int, prim: str, attrs=("positions", "ids")) -> list[dict]:
    from pxr import Sdf

    result = []
    for f in range(1, frames + 1):
        layer = Sdf.Layer.FindOrOpen(str(out / "frames" / f"{f:04d}.usdc"))
        result.append({a: np.asarray(layer.QueryTimeSample(Sdf.Path(f"{prim}.{a}"), f)) for a in attrs})
    return result


_FULL_RUNS: dict = {}


def full_run(device, tmp_path_factory) -> Path:
    """A full run of the tiny two_boxes scene on ``device`` (the cache the re-runs read), once per device."""
    if device not in _FULL_RUNS:
        out = tmp_path_factory.mktemp(f"full_{device.replace(':', '_')}") / "out"
        scene = load_scene(SCENE, TINY + [f"output.dir={out}"])
        Simulation(scene, SCENE, device=device).run()
        _FULL_RUNS[device] = out
    return _FULL_RUNS[device]


@pytest.fixture
def cached(tmp_path_factory):
    return full_run("cpu", tmp_path_factory)


def rerun(cached, out, device, extra=()):
    scene = load_scene(SCENE, TINY + [f"output.dir={out}", *extra])
    cache = WaterCache(cached)
    cache.check(scene, out)
    return rerun_simulation(scene, cache, SCENE, device=device).run()


def test_rerun_with_unchanged_settings_gives_the_same_foam(tmp_path_factory, tmp_path, device):
    cached = full_run(device, tmp_path_factory)
    records = rerun(cached, tmp_path / "re", device)
    assert [r["frame"] for r in records] == [1, 2, 3]
    full = read_frames(cached, 3, "/World/Foam")
    again = read_frames(tmp_path / "re", 3, "/World/Foam")
    assert sum(len(f["ids"]) for f in full) > 0
    for a, b in zip(full, again):
        if device == "cpu":
            np.testing.assert_array_equal(a["ids"], b["ids"])
            np.testing.assert_array_equal(a["positions"], b["positions"])
        else:  # P2G's atomic float sums are order-dependent on CUDA: the same foam within float tolerance
            assert abs(len(a["ids"]) - len(b["ids"])) <= 0.005 * len(a["ids"]) + 1
            if len(a["ids"]) == len(b["ids"]):
                np.testing.assert_allclose(a["positions"], b["positions"], atol=1e-3)
    water = read_frames(cached, 3, "/World/Water", ("positions", "accelerations"))
    water_again = read_frames(tmp_path / "re", 3, "/World/Water", ("positions", "accelerations"))
    for a, b in zip(water, water_again):
        for k in a:
            np.testing.assert_array_equal(a[k], b[k])
    assert (tmp_path / "re" / "two_boxes.usda").exists() and (tmp_path / "re" / "run.json").exists()


def test_rerun_with_a_changed_foam_key_differs(cached, tmp_path):
    rerun(cached, tmp_path / "re", "cpu", ["foam.rate=2.0e7"])
    full = read_frames(cached, 3, "/World/Foam")
    more = read_frames(tmp_path / "re", 3, "/World/Foam")
    assert len(more[-1]["ids"]) > len(full[-1]["ids"]) > 0


@pytest.mark.parametrize("change, fragment", [
    (["time.fps=24"], "time.fps"),
    (["domain.resolution=20"], "different scene: domain.resolution ("),
    (["time.dt=0.01"], "different scene: time.dt ("),
    (["foam.every_step=true"], "foam.every_step"),
    (["time.frames=5"], "lacks frame 4 (it ends at frame 3: pass --frames 3 or fewer)"),
    (["foam.enabled=false"], "two_boxes.yaml: foam.enabled: is false, but --water-from re-runs only the foam"),
])
def test_refusals(cached, tmp_path, capsys, change, fragment):
    args = [str(SCENE), "--device", "cpu", "--out", str(tmp_path / "x"), "--water-from", str(cached)]
    for item in TINY + change:
        args += ["--set", item]
    assert cli.main(args) == cli.EXIT_USER_ERROR
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("error: ") and fragment in err[0]
    assert not (tmp_path / "x").exists()


def test_cache_without_accelerations_is_refused_by_the_cli(cached, tmp_path):
    """A real process: a cache whose frames lack /World/Water.accelerations (an older version's)."""
    from pxr import Sdf

    old = tmp_path / "old"
    shutil.copytree(cached, old)
    layer = Sdf.Layer.FindOrOpen(str(old / "frames" / "0001.usdc"))
    layer.GetPrimAtPath("/World/Water").RemoveProperty(layer.GetAttributeAtPath("/World/Water.accelerations"))
    layer.Save()
    args = [sys.executable, "-m", "foam_warp.run", str(SCENE), "--device", "cpu", "--out", str(tmp_path / "x"),
            "--water-from", str(old)]
    for item in TINY:
        args += ["--set", item]
    p = subprocess.run(args, cwd=ROOT, capture_output=True, text=True, timeout=120)
    assert p.returncode == 2, p.stderr
    lines = p.stderr.strip().splitlines()
    assert len(lines) == 1 and "no water accelerations" in lines[0] and "Traceback" not in p.stderr


def test_rerun_reads_the_frames_the_root_names(cached, tmp_path, capsys):
    """A cache whose root ends at frame 2 (a run stopped there; frame 3's layer may still be on
    disk) lacks frame 3 for a 3-frame re-run."""
    from pxr import Sdf

    stopped = tmp_path / "stopped"
    shutil.copytree(cached, stopped)
    root = Sdf.Layer.FindOrOpen(str(stopped / "two_boxes.usda"))
    world = root.GetPrimAtPath("/World")
    clips = dict(world.GetInfo("clips"))
    clips["default"] = dict(clips["default"], templateEndTime=2.0)
    world.SetInfo("clips", clips)
    root.Save()
    assert WaterCache(stopped).frames.keys() == {1, 2}
    args = [str(SCENE), "--device", "cpu", "--out", str(tmp_path / "x"), "--water-from", str(stopped)]
    for item in TINY:
        args += ["--set", item]
    assert cli.main(args) == cli.EXIT_USER_ERROR
    assert "lacks frame 3" in capsys.readouterr().err


@pytest.mark.parametrize("flags, fragment", [
    (["--resume"], "cannot be resumed"),
    (["--overwrite", "--out", "CACHE"], "is the cache being read"),
    (["--out", "BUSY"], "exists and is not empty"),
])
def test_rerun_output_folder_safety(cached, tmp_path, capsys, flags, fragment):
    """The re-run's output folder goes through the same checks as a run's, after the cache's own:
    --overwrite never reaches the cache."""
    busy = tmp_path / "busy"
    busy.mkdir()
    (busy / "keep.txt").write_text("mine")
    before = sorted(p.name for p in cached.rglob("*"))
    flags = [{"CACHE": str(cached), "BUSY": str(busy)}.get(f, f) for f in flags]
    args = [str(SCENE), "--device", "cpu", "--water-from", str(cached)]
    if "--out" not in flags:
        args += ["--out", str(tmp_path / "x")]
    for item in TINY:
        args += ["--set", item]
    assert cli.main(args + flags) == cli.EXIT_USER_ERROR
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and fragment in err[0], err
    assert sorted(p.name for p in cached.rglob("*")) == before and (busy / "keep.txt").read_text() == "mine"
