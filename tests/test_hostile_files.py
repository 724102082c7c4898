"""Damaged files a run reads: a water cache (``--water-from``), a checkpoint (``--resume``), the
records (``frames.jsonl``) and the summary (``run.json``) of an earlier run.

Each case runs the command line as a real process and checks the promise: one line
``error: <file>: <what>: <reason>``, exit code 2 before anything is simulated (1 for a cache
frame found damaged mid-run), no traceback, and the files read left as they were (nothing
renamed, nothing lost). One small run (foam on, three frames, a checkpoint at frame 2) is the
cache and the earlier run of every case. The cases the issue names run as processes; their
variants go through ``foam_warp.run.main`` in this process (the same code, without the seconds
of imports a process costs)."""
import hashlib
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest

from child_env import child_env
from tiny_scenes import still_tank

SCENE = still_tank("tiny", 3).replace("foam: {enabled: false}", "foam: {enabled: true}")
EVERY = ["--set", "output.checkpoint_every=2"]
CHECKPOINT = "checkpoints/0002.npz"


def cli(cwd: Path, *args):
    return subprocess.run([sys.executable, "-m", "foam_warp.run", "tiny.yaml", "--device", "cpu", *map(str, args)],
                          cwd=cwd, capture_output=True, text=True, timeout=300, env=child_env())


@pytest.fixture
def main(monkeypatch, capsys):
    """``cli`` through ``foam_warp.run.main`` in this process."""
    from foam_warp import run

    def call(cwd: Path, *args):
        monkeypatch.chdir(cwd)
        code = run.main(["tiny.yaml", "--device", "cpu", *map(str, args)])
        return SimpleNamespace(returncode=code, stderr=capsys.readouterr().err)

    return call


@pytest.fixture(scope="module")
def base(tmp_path_factory) -> Path:
    """The folder of the earlier run (``base/run``), its scene beside it (``base/tiny.yaml``)."""
    folder = tmp_path_factory.mktemp("hostile_files")
    (folder / "tiny.yaml").write_text(SCENE)
    done = cli(folder, "--out", "run", *EVERY)
    assert done.returncode == 0, done.stderr
    assert (folder / "run" / CHECKPOINT).is_file() and (folder / "run" / "frames" / "0003.usdc").is_file()
    return folder


@pytest.fixture
def work(base, tmp_path) -> Path:
    """A copy of ``base`` to damage (``work/run``)."""
    shutil.copy(base / "tiny.yaml", tmp_path / "tiny.yaml")
    shutil.copytree(base / "run", tmp_path / "run")
    return tmp_path


def contents(folder: Path) -> dict[str, str]:
    """Relative path -> digest of every file under ``folder``."""
    return {str(p.relative_to(folder)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(folder.rglob("*")) if p.is_file()}


def one_error(result, code: int) -> str:
    """The error line of a run that ended with ``code``; checks it is the only one and the last
    (before it a mid-run failure may have drawn the progress bar; Warp's note on a machine
    without a CUDA driver is not foam_warp's; a resume says where it restarts before its checks)."""
    assert result.returncode == code, result.stderr
    assert "Traceback" not in result.stderr, result.stderr
    lines = [line for line in result.stderr.splitlines() if line.strip() and not line.startswith(("Warp CUDA warning", "resuming from frame "))]
    errors = [line for line in lines if line.startswith("error: ")]
    assert len(errors) == 1 and lines[-1] == errors[0], result.stderr
    if code == 2:
        assert lines == errors, result.stderr
    return errors[0]


# --water-from a damaged cache ------------------------------------------------------------------

def _truncate(path: Path) -> None:
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 3])


def _random(path: Path) -> None:
    path.write_bytes(np.random.default_rng(7).bytes(path.stat().st_size))


@pytest.mark.parametrize("process, rel, damage, words", [
    (True, "frames/0002.usdc", _truncate, "run/frames/0002.usdc: --water-from frame 2: not a readable USD layer (Sdf"),
    (True, "frames/0001.usdc", _random, "run/frames/0001.usdc: --water-from frame 1: not a readable USD layer (Sdf"),
    (True, "tiny.usda", _random, "run/tiny.usda: --water-from root stage: not a readable USD layer"),
    (False, "tiny.usda", _truncate, "run/tiny.usda: --water-from root stage: not a readable USD layer"),
], ids=["truncated_frame", "random_frame", "random_root", "truncated_root"])
def test_damaged_cache_is_refused_before_the_run(work, main, process, rel, damage, words):
    damage(work / "run" / rel)
    before = contents(work / "run")
    line = one_error((cli if process else main)(work, "--out", "foam", "--water-from", "run"), 2)
    assert line.startswith("error: " + words), line
    assert contents(work / "run") == before and not (work / "foam").exists()


def test_cache_frame_damaged_mid_run_exits_1(work):
    """Frame 2's layer opens, but its water has 10 ids for 409 positions: frames before it are written."""
    from pxr import Sdf, Vt

    layer = Sdf.Layer.FindOrOpen(str(work / "run" / "frames" / "0002.usdc"))
    ids = Sdf.Path("/World/Water.ids")
    layer.SetTimeSample(ids, 2.0, Vt.Int64Array(list(layer.QueryTimeSample(ids, 2.0))[:10]))
    layer.Save()
    del layer
    before = contents(work / "run")
    line = one_error(cli(work, "--out", "foam", "--water-from", "run"), 1)
    assert line.startswith("error: run/frames/0002.usdc: --water-from frame 2: /World/Water.positions: expected 10 "
                           "vectors (one per id)"), line
    assert contents(work / "run") == before
    assert (work / "foam" / "frames" / "0001.usdc").is_file() and not (work / "foam" / "frames" / "0002.usdc").exists()
    assert json.loads((work / "foam" / "run.json").read_text())["status"] == "failed"


def test_unreadable_frame_value_is_a_cache_frame_error(base, tmp_path):
    """A layer damaged after the checks (between them and its frame): CacheFrameError, the file named."""
    from foam_warp.foam.rerun import CacheFrameError, WaterCache

    shutil.copytree(base / "run", tmp_path / "run")
    cache = WaterCache(tmp_path / "run")
    _random(tmp_path / "run" / "frames" / "0003.usdc")
    with pytest.raises(CacheFrameError, match=r"0003\.usdc: --water-from frame 3: not a readable USD layer"):
        cache.load(3, SimpleNamespace(capacity=10**6), None)


# --resume from a damaged checkpoint ------------------------------------------------------------

def _set(work: Path, key: str, value) -> None:
    path = work / "run" / CHECKPOINT
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files}
    a = arrays[key].copy()
    a.flat[0] = value
    arrays[key] = a
    with open(path, "wb") as f:
        np.savez(f, **arrays)


@pytest.mark.parametrize("process, key, value, words", [
    (True, "water.particle_count", 2**31 - 1, "water.particle_count: 2147483647 is outside [0, 409]"),
    (True, "host.frame", -7, "host.frame: -7 is outside the run's frames [0, 3]"),
    (False, "host.frame", 1, "host.frame: 1 is not the frame the file's name says"),
    (False, "water.particle_v", np.nan, "water.particle_v: 1 of 1227 values are not finite"),
    (False, "foam.foam_count", 5, "foam.foam_count: is 5, but foam.foam_x holds 0 entries"),
    (False, "triangles.tri_count", -1, "triangles.tri_count: -1 is outside [0, "),
    (False, "format", "foam_warp.checkpoint/1",
     "format: the checkpoint has format 'foam_warp.checkpoint/1'; this version reads foam_warp.checkpoint/2 only"),
    (False, "maps.depth_f", -np.inf, "maps.depth_f: 1 of "),
], ids=["count_past_capacity", "negative_frame", "frame_not_the_name", "nan_velocity", "count_without_particles",
        "negative_count", "other_version", "depth_minus_inf"])
def test_damaged_checkpoint_is_refused(work, main, process, key, value, words):
    _set(work, key, value)
    before = contents(work / "run")
    line = one_error((cli if process else main)(work, "--out", "run", "--resume", *EVERY), 2)
    assert line.startswith(f"error: run/{CHECKPOINT}: {words}"), line
    assert contents(work / "run") == before


# frames.jsonl and run.json --------------------------------------------------------------------

def _records(work: Path, edit) -> None:
    path = work / "run" / "frames.jsonl"
    lines = path.read_text().split("\n")[:-1]
    path.write_bytes(edit(lines))


RECORD_DAMAGE = {   # (process, damage, words)
    "random_bytes": (True, lambda lines: np.random.default_rng(3).bytes(2000), "line 1: not UTF-8"),
    "truncated_line": (True, lambda lines: "\n".join([lines[0][:40]] + lines[1:]).encode() + b"\n",
                       "line 1: not JSON ("),
    "not_an_object": (False, lambda lines: "\n".join([lines[0], "[1, 2, 3]"] + lines[2:]).encode() + b"\n",
                      "line 2: a frame record is a JSON object, this line holds a list"),
    "wrong_type": (False, lambda lines: "\n".join([lines[0].replace('"frame": 1,', '"frame": "1",')] + lines[1:])
                   .encode() + b"\n", "line 1: 'frame' must be an integer >= 0, not the string '1'"),
}


@pytest.mark.parametrize("case", RECORD_DAMAGE)
def test_damaged_records_refuse_a_resume(work, main, case):
    process, edit, words = RECORD_DAMAGE[case]
    _records(work, edit)
    before = contents(work / "run")
    line = one_error((cli if process else main)(work, "--out", "run", "--resume", *EVERY), 2)
    assert line.startswith(f"error: run/frames.jsonl: {words}"), line
    assert contents(work / "run") == before


def _summary(work: Path, **changes) -> None:
    path = work / "run" / "run.json"
    path.write_text(json.dumps(json.loads(path.read_text()) | changes))


@pytest.mark.parametrize("args, words", [
    (["--out", "run", "--resume", *EVERY], "scene: is str, not a mapping, so --resume cannot tell the run's scene"),
    (["--out", "foam", "--water-from", "run"], "scene: is str, not a mapping (--water-from reads"),
], ids=["resume", "water_from"])
def test_summary_of_the_wrong_type_is_refused(work, args, words):
    _summary(work, scene="tiny", status=5)
    before = contents(work / "run")
    line = one_error(cli(work, *args), 2)
    assert line.startswith(f"error: run/run.json: {words}"), line
    assert contents(work / "run") == before and not (work / "foam").exists()


def test_overwrite_goes_through_damaged_records_and_summary(work):
    """--overwrite removes what the readable parts of the earlier run name and runs."""
    _records(work, RECORD_DAMAGE["random_bytes"][1])
    _summary(work, scene="tiny", status=5, outputs={"files": "everything", "per_frame": ["{frame.__class__}",
                                                                                         "frames/{frame:04d}.usdc"]})
    (work / "run" / "mine.txt").write_text("not the run's")
    done = cli(work, "--out", "run", "--overwrite", *EVERY)
    assert done.returncode == 0 and "Traceback" not in done.stderr, done.stderr
    doc = json.loads((work / "run" / "run.json").read_text())
    assert doc["status"] == "complete" and (work / "run" / "mine.txt").read_text() == "not the run's"
    assert [json.loads(line)["frame"] for line in (work / "run" / "frames.jsonl").read_text().splitlines()] == [1, 2, 3]


# the readers themselves ----------------------------------------------------------------------

def test_read_records_checks_each_line(tmp_path):
    from foam_warp.io import manifest
    from foam_warp.scene.errors import UserError

    path = tmp_path / manifest.RECORDS
    good = {"frame": 1, "particles": 3, "pressure_iterations": [2], "pressure_residuals": ["NaN", 1e-6],
            "pressure_failures": 0}
    path.write_text(json.dumps(good) + "\n" + '{"frame": 2}\n' + "[1]\n" + '{"frame": 10000000}\n' + '{"fra')
    with pytest.raises(UserError, match=r"frames\.jsonl: line 3: a frame record is a JSON object"):
        manifest.read_records(path)
    kept = manifest.read_records(path, strict=False)
    assert [r["frame"] for r in kept] == [1, 2] and np.isnan(kept[0]["pressure_residuals"][0])
    path.write_text(json.dumps(good) + "\n" + '{"frame": 2}\n')
    with pytest.raises(UserError, match="line 2: a frame record needs 'particles'"):
        manifest.read_records(path, required=manifest.RESUME_KEYS)
    assert manifest.keep_records(path, 1)[0]["frame"] == 1
    assert path.read_text() == json.dumps(good) + "\n"     # the line as it was: "NaN" stays a string


def test_summary_value_reads_only_the_expected_type():
    from foam_warp.io.manifest import summary_strings, summary_value

    doc = {"scene": {"time": {"frames": 4, "fps": True}}, "outputs": {"files": ["a", 3, None], "per_frame": "x"}}
    assert summary_value(doc, "scene.time.frames", int, 0) == 4
    assert summary_value(doc, "scene.time.fps", int, 0) == 0          # a bool is not a number of frames
    assert summary_value({"scene": "tiny"}, "scene.time.frames", int, 0) == 0
    assert summary_strings(doc, "outputs.files") == ["a"] and summary_strings(doc, "outputs.per_frame") == []


def test_no_stray_files_in_the_base(base):
    """The cases copy the base run; none of them wrote into it."""
    assert sorted(os.listdir(base)) == ["run", "tiny.yaml"]
