"""The command line: user errors exit with code 2 and a one-line message, never a traceback."""
import importlib.util
import json
import subprocess
import sys
from pathlib import Path

import pytest
import warp as wp

from foam_warp import run
from child_env import child_env
from tiny_scenes import TANK, TINY

SCENES = Path(__file__).parents[1] / "scenes"


REPO = Path(__file__).resolve().parents[1]


def cli(*args, cwd):
    """The command line as a real process, importing foam_warp from this checkout."""
    return subprocess.run([sys.executable, "-m", "foam_warp.run", *map(str, args)], cwd=cwd,
                          capture_output=True, text=True, timeout=600, env=child_env())


def assert_user_error(result, *words):
    assert result.returncode == 2, result.stderr
    assert "Traceback" not in result.stderr
    assert "error: " in result.stderr
    for w in words:
        assert w in result.stderr, result.stderr


def test_missing_file(tmp_path):
    assert_user_error(cli("absent.yaml", cwd=tmp_path), "absent.yaml", "not found")


def test_invalid_scene_names_file_and_key(tmp_path):
    (tmp_path / "bad.yaml").write_text(TINY.replace("frames: 2", "frames: -3"))
    assert_user_error(cli("bad.yaml", cwd=tmp_path), "bad.yaml: time.frames: must be >= 1 (got -3)")


def test_bad_override_and_option(tmp_path):
    (tmp_path / "tiny.yaml").write_text(TINY)
    assert_user_error(cli("tiny.yaml", "--set", "time.dtt=1", cwd=tmp_path), "time.dtt", "unknown key")
    frames = cli("tiny.yaml", "--frames", "0", cwd=tmp_path)
    assert_user_error(frames, "time.frames", "(set by --frames)")
    assert "--set" not in frames.stderr
    assert_user_error(cli("tiny.yaml", "--device", "tpu", cwd=tmp_path), "unknown device")


@pytest.mark.skipif(wp.is_cuda_available(), reason="a GPU is present")
def test_cuda_without_gpu(tmp_path):
    (tmp_path / "tiny.yaml").write_text(TINY)
    assert_user_error(cli("tiny.yaml", "--device", "cuda", cwd=tmp_path), "no CUDA device")
    assert not (tmp_path / "out").exists()


def test_scene_too_big_for_memory(tmp_path):
    (tmp_path / "tiny.yaml").write_text(TINY)
    result = cli("tiny.yaml", "--device", "cpu", "--set", "domain.resolution=1024",
                 "--set", "fluid.particles_per_cell=64", cwd=tmp_path)
    assert_user_error(result, "fluid.particles_per_cell", "GiB")
    assert not (tmp_path / "out").exists()


def test_existing_output_dir_is_untouched(tmp_path):
    (tmp_path / "tiny.yaml").write_text(TINY)
    keep = tmp_path / "results" / "keep.txt"
    keep.parent.mkdir()
    keep.write_text("precious")
    before = keep.stat().st_mtime_ns
    result = cli("tiny.yaml", "--device", "cpu", "--out", "results", cwd=tmp_path)
    assert_user_error(result, "results", "--overwrite")
    assert keep.read_text() == "precious" and keep.stat().st_mtime_ns == before
    assert sorted(p.name for p in keep.parent.iterdir()) == ["keep.txt"]


def test_keyboard_interrupt_exits_130(monkeypatch, capsys):
    def interrupted(*args, **kwargs):
        raise KeyboardInterrupt

    monkeypatch.setattr(run, "load_scene", interrupted)
    assert run.main([str(SCENES / "dam_break.yaml")]) == 130
    assert "interrupted" in capsys.readouterr().err


@pytest.mark.skipif(importlib.util.find_spec("foam_warp.simulation") is None, reason="foam_warp.simulation not built yet")
def test_runs_a_tiny_scene(tmp_path):
    (tmp_path / "tiny.yaml").write_text(TINY)
    result = cli("tiny.yaml", "--device", "cpu", "--out", "tiny_out", cwd=tmp_path)
    assert result.returncode == 0, result.stderr
    assert (tmp_path / "tiny_out" / "tiny.usda").is_file()
    again = cli("tiny.yaml", "--device", "cpu", "--out", "tiny_out", "--overwrite", cwd=tmp_path)
    assert again.returncode == 0, again.stderr


def frames_recorded(out):
    return [json.loads(line)["frame"] for line in (out / "frames.jsonl").read_text().splitlines()]


def test_resume_takes_the_runs_own_scene_and_frames_extend_it(tmp_path):
    """The run's --set and --frames are not repeated: --resume continues with run.json's scene;
    --resume --frames N goes on to frame N."""
    (tmp_path / "tank.yaml").write_text(TANK)
    out = tmp_path / "run"
    first = cli("tank.yaml", "--device", "cpu", "--out", "run", "--frames", 5, "--set", "fluid.flip_ratio=0.9",
                "--set", "output.checkpoint_every=4", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    again = cli("tank.yaml", "--device", "cpu", "--out", "run", "--resume", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert "resuming from frame 4 (checkpoints/0004.npz)" in again.stderr
    assert frames_recorded(out) == [1, 2, 3, 4, 5]
    longer = cli("tank.yaml", "--device", "cpu", "--out", "run", "--resume", "--frames", 9, cwd=tmp_path)
    assert longer.returncode == 0, longer.stderr
    assert "resuming from frame 4 (checkpoints/0004.npz)" in longer.stderr
    doc = json.loads((out / "run.json").read_text())
    assert frames_recorded(out) == list(range(1, 10)) and doc["counts"]["frames"] == 9 and doc["complete"]
    assert doc["scene"]["time"]["frames"] == 9 and doc["scene"]["fluid"]["flip_ratio"] == 0.9
    done = cli("tank.yaml", "--device", "cpu", "--out", "run", "--resume", "--frames", 8, cwd=tmp_path)
    assert_user_error(done, "checkpointed at frame 8 and time.frames is 8", "--frames N above 8")


@pytest.mark.skipif(importlib.util.find_spec("pxr") is None, reason="needs usd-core")
def test_water_from_takes_the_caches_water_and_frames(tmp_path):
    """A foam re-run needs neither the cache's water --set nor its --frames; its foam is the scene's."""
    scene = TANK.replace("foam: {enabled: false}", "foam: {enabled: true, max_particles: 1000}")
    (tmp_path / "tank.yaml").write_text(scene)
    made = cli("tank.yaml", "--device", "cpu", "--out", "cache", "--frames", 3, "--set", "fluid.flip_ratio=0.9",
               cwd=tmp_path)
    assert made.returncode == 0, made.stderr
    rerun = cli("tank.yaml", "--device", "cpu", "--water-from", "cache", "--out", "foam", "--set", "foam.rate=2e6",
                cwd=tmp_path)
    assert rerun.returncode == 0, rerun.stderr
    doc = json.loads((tmp_path / "foam" / "run.json").read_text())
    assert doc["scene"]["time"]["frames"] == 3 and doc["scene"]["fluid"]["flip_ratio"] == 0.9
    assert doc["scene"]["foam"]["rate"] == 2e6 and frames_recorded(tmp_path / "foam") == [1, 2, 3]
