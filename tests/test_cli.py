"""The command line: user errors exit with code 2 and a one-line message, never a traceback."""
import importlib.util
import subprocess
import sys
from pathlib import Path

import pytest
import warp as wp

from foam_warp import run
from child_env import child_env
from tiny_scenes import TINY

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
