"""run.json (foam_warp.io.manifest) and the atomic writes every output goes through (foam_warp.io.atomic)."""
import json
import os
import subprocess
import sys
from importlib import metadata
from pathlib import Path

import numpy as np
import pytest

from foam_warp.io import atomic, manifest
from foam_warp.io.atomic import atomic_output_path, atomic_write, atomic_write_json, atomic_write_text
from foam_warp.io.manifest import write_manifest


def manifest_args(**over):
    args = dict(
        scene_resolved={"name": "dam_break", "time": {"dt": np.float32(0.004), "fps": 30, "frames": 2},
                        "domain": {"lower": (0.0, 0.0, 0.0), "resolution": np.int64(32)}},
        scene_hash="ab12" * 16,
        device="cpu (CPU)",
        stage_timings={"flip_step": {"total_ms": 12.5, "calls": 8, "mean_ms": 1.5625}},
        solver_stats={"solves": 2, "residual_max": float("nan"),
                      "per_frame": [{"frame": 1, "residuals": np.array([1e-6, np.inf])}]},
        counts=[{"frame": 1, "particles": np.int32(4096), "foam": {"count": 0}}],
        extra={"complete": False, "scene_path": Path("scenes/dam_break.yaml")},
    )
    args.update(over)
    return args


def test_manifest_contents(tmp_path):
    path = tmp_path / "out" / "run.json"
    returned = write_manifest(path, **manifest_args())
    doc = json.loads(path.read_text(), parse_constant=lambda c: pytest.fail(f"non-JSON literal {c}"))
    assert doc == returned
    assert doc["format"] == manifest.FORMAT
    assert doc["scene"]["time"] == {"dt": pytest.approx(0.004), "fps": 30, "frames": 2}
    assert doc["scene"]["domain"] == {"lower": [0.0, 0.0, 0.0], "resolution": 32}
    assert doc["scene_hash"] == "ab12" * 16 and doc["device"] == "cpu (CPU)"
    assert doc["stage_timings"]["flip_step"]["calls"] == 8
    assert doc["solver"]["residual_max"] == "NaN"
    assert doc["solver"]["per_frame"][0]["residuals"] == [1e-6, "Infinity"]
    assert doc["counts"] == [{"frame": 1, "particles": 4096, "foam": {"count": 0}}]
    assert doc["complete"] is False and doc["scene_path"] == "scenes/dam_break.yaml"
    versions = doc["versions"]
    assert versions["numpy"] == np.__version__
    assert versions["warp-lang"] == metadata.version("warp-lang")
    assert versions["usd-core"] == metadata.version("usd-core")
    assert versions["python"] == ".".join(map(str, sys.version_info[:3]))
    assert set(manifest.DISTRIBUTIONS) <= set(versions) and versions["platform"]
    assert doc["created_at"].endswith("+00:00") and doc["created_at"] <= doc["updated_at"]


def test_manifest_rewrite_keeps_created_at_and_refuses_clashing_extra(tmp_path):
    path = tmp_path / "run.json"
    first = write_manifest(path, **manifest_args())
    second = write_manifest(path, **manifest_args(extra={"complete": True}))
    assert second["created_at"] == first["created_at"] and second["complete"] is True
    before = path.read_bytes()
    with pytest.raises(ValueError, match="device"):
        write_manifest(path, **manifest_args(extra={"device": "cuda:0"}))
    with pytest.raises(TypeError, match="object"):
        write_manifest(path, **manifest_args(counts=[object()]))
    assert path.read_bytes() == before
    assert [p.name for p in tmp_path.iterdir()] == ["run.json"]


def test_light_imports():
    """The io helpers import neither torch nor pxr nor OpenEXR (usd.py is the one that imports pxr)."""
    code = ("import sys, foam_warp, foam_warp.io.atomic, foam_warp.io.manifest;"
            "from foam_warp.io.manifest import package_versions; package_versions();"
            "print(sorted(m for m in ('torch', 'pxr', 'OpenEXR') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"


def test_atomic_write_replaces_whole_file(tmp_path):
    path = tmp_path / "a.bin"
    with atomic_write(path) as f:
        f.write(b"first")
    with atomic_write(path) as f:
        f.write(b"second")
        assert path.read_bytes() == b"first"          # readers see the old file until the rename
        temps = [p for p in tmp_path.iterdir() if p != path]
        assert len(temps) == 1 and atomic.is_temp_name(temps[0].name)
    assert path.read_bytes() == b"second"
    assert [p.name for p in tmp_path.iterdir()] == ["a.bin"]
    umask = os.umask(0)
    os.umask(umask)
    assert path.stat().st_mode & 0o777 == 0o666 & ~umask


def test_atomic_write_failure_keeps_old_file(tmp_path):
    path = tmp_path / "a.txt"
    atomic_write_text(path, "old\n")
    with pytest.raises(RuntimeError):
        with atomic_write(path, "w") as f:
            f.write("half of the new")
            raise RuntimeError("crash")
    assert path.read_text() == "old\n"
    assert [p.name for p in tmp_path.iterdir()] == ["a.txt"]
    with pytest.raises(ValueError):
        atomic_write_json(path, {"x": float("nan")})
    with pytest.raises(TypeError):
        atomic_write_json(path, {"x": object()})
    assert path.read_text() == "old\n"
    with pytest.raises(FileNotFoundError):
        with atomic_output_path(path):
            pass                                        # the tool wrote nothing
    assert path.read_text() == "old\n"
    with pytest.raises(ValueError):
        with atomic_write(path, "a"):
            pass


def test_atomic_write_json_and_text_round_trip(tmp_path):
    atomic_write_json(tmp_path / "x.json", {"a": [1, 2.5, None], "b": "é"})
    assert json.loads((tmp_path / "x.json").read_text(encoding="utf-8")) == {"a": [1, 2.5, None], "b": "é"}
    atomic_write_json(tmp_path / "y.json", {"a": np.float32(1.5)}, default=lambda o: o.item())
    assert json.loads((tmp_path / "y.json").read_text()) == {"a": 1.5}


def test_temp_names_and_stale_cleanup(tmp_path):
    target = tmp_path / "frames" / "0007.usdc"
    target.parent.mkdir()
    tmp = atomic.temp_path(target)
    assert tmp.parent == target.parent and tmp.suffix == ".usdc" and tmp.name.startswith(".0007.tmp-")
    assert atomic.temp_path(target) != tmp
    assert atomic.is_temp_name(tmp.name) and not atomic.is_temp_name("0007.usdc")
    assert not atomic.is_temp_name(".hidden_user_file")
    tmp.write_bytes(b"partial")
    keep = target.parent / "0006.usdc"
    keep.write_bytes(b"done")
    assert atomic.remove_stale_temps(target.parent) == [tmp]
    assert [p.name for p in target.parent.iterdir()] == ["0006.usdc"]
