"""The production frame loop as real processes (issue 12 points 2-4, 6): killed, terminated and
resumed runs, the blow-up guard and --overwrite."""
import json
import math
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

pxr = pytest.importorskip("pxr")
from benchmarks import kill_soak  # noqa: E402
from benchmarks.kill_soak import DAM, SMALL, frame_arrays, records, root_end, truthful  # noqa: E402
from child_env import child_env  # noqa: E402
from tiny_scenes import TANK  # noqa: E402



def env():
    return child_env()


def cli(*args, cwd):
    return subprocess.run([sys.executable, "-m", "foam_warp.run", *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=600, env=env())


def start(*args, cwd):
    return kill_soak.start(args, cwd, env=env())


def wait_for_records(proc, out, n, timeout=120):
    t0 = time.monotonic()
    while len(records(out)) < n:
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() - t0 < timeout
        time.sleep(0.01)


def assert_truthful(out, name):
    """The root ends at the last complete frame; the records name the same frames (a kill between
    the record's append and the root's rename may leave them one ahead); every named file exists."""
    wrong = truthful(out, name)
    assert wrong is None, wrong


def test_resume_after_kill_equals_the_uninterrupted_run(tmp_path, device):
    """Bitwise on the CPU; on CUDA (float atomics) the water within 1e-5 m with the same ids."""
    frames = 40
    small = [a if a != "cpu" else device for a in SMALL]
    args = [DAM, *small, "--frames", frames, "--set", "output.checkpoint_every=4"]
    ref = cli(*args, "--out", "ref", cwd=tmp_path)
    assert ref.returncode == 0, ref.stderr

    proc = start(*args, "--out", "run", cwd=tmp_path)
    wait_for_records(proc, tmp_path / "run", 9)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    run = tmp_path / "run"
    assert_truthful(run, "dam_break")
    killed_at = records(run)[-1]["frame"]
    assert killed_at < frames, "the run finished before it was killed"
    # A kill during a checkpoint write can leave its temporary file (".NNNN.tmp-<hex>.npz"): not a checkpoint.
    saved = [p for p in (run / "checkpoints").glob("*.npz") if p.stem.isdigit()]
    checkpoint = max(int(p.stem) for p in saved)
    # Only the newest is kept (a kill between the new one's rename and the old one's removal leaves two).
    assert checkpoint >= 4 and len(saved) in (1, 2)
    kept = {f: (run / "frames" / f"{f:04d}.usdc").stat().st_mtime_ns for f in range(1, checkpoint + 1)}
    at = {r["frame"]: r for r in records(run)}[checkpoint]
    with np.load(run / "checkpoints" / f"{checkpoint:04d}.npz") as data:   # particle arrays: live heads only
        assert len(data["water.particle_x"]) == at["particles"]
        assert len(data["foam.foam_x"]) == len(data["foam.foam_id"]) == at["foam"]["foam_count"]

    resumed = cli(*args, "--out", "run", "--resume", cwd=tmp_path)
    assert resumed.returncode == 0, resumed.stderr
    assert [r["frame"] for r in records(run)] == list(range(1, frames + 1))
    assert root_end(run, "dam_break") == frames
    doc = json.loads((run / "run.json").read_text())
    assert doc["status"] == "complete" and doc["counts"]["frames"] == frames
    for f, mtime in kept.items():        # frames up to the checkpoint were kept, not rewritten
        assert (run / "frames" / f"{f:04d}.usdc").stat().st_mtime_ns == mtime
    foam_seen = 0
    for f in range(1, frames + 1):
        a = frame_arrays(tmp_path / "ref" / "frames" / f"{f:04d}.usdc")
        b = frame_arrays(run / "frames" / f"{f:04d}.usdc")
        assert a.keys() == b.keys()
        if device == "cpu":
            for key in a:
                assert a[key].dtype == b[key].dtype and np.array_equal(a[key], b[key]), (f, key)
        else:
            water = "/World/Water"
            assert np.array_equal(a[(water, "ids")], b[(water, "ids")]), f
            np.testing.assert_allclose(b[(water, "positions")], a[(water, "positions")], rtol=0, atol=1e-5)
        foam_seen += len(a[("/World/Foam", "ids")])
    assert foam_seen > 0                 # the foam was compared too
    assert ("/World/Water", "accelerations") in a   # and the water's accelerations (foam re-runs read them)
    if device == "cpu":
        for r_ref, r_run in zip(records(tmp_path / "ref"), records(run)):
            assert r_ref["particles"] == r_run["particles"] and r_ref["foam"] == r_run["foam"]

    changed = cli(*args, "--out", "run", "--resume", "--set", "fluid.flip_ratio=0.9", cwd=tmp_path)
    assert changed.returncode == 2 and "Traceback" not in changed.stderr
    assert "fluid.flip_ratio (" in changed.stderr and "-> 0.9)" in changed.stderr, changed.stderr


def test_a_resume_moves_the_root_back_before_the_records(tmp_path):
    """Building a resumed run (seconds: the solver, the kernels) leaves the records and the root as
    the earlier run left them; its writer moves the root back to the checkpoint and then the
    records, so a kill at any moment leaves the records level with the root or ahead of it, as
    between a frame's append and its root. (A soak of kill -9 at random moments found the records
    cut back while the root still named the later frames.)"""
    from foam_warp.io.frame_output import FrameOutputs
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    run = tmp_path / "run"
    sets = [a for a in SMALL[2:] if a != "--set"] + ["output.checkpoint_every=4", "time.frames=10"]
    done = cli(DAM, *SMALL, "--frames", 10, "--set", "output.checkpoint_every=4", "--out", run, cwd=tmp_path)
    assert done.returncode == 0, done.stderr
    assert len(records(run)) == 10 and root_end(run, "dam_break") == 10
    scene = load_scene(DAM, sets + [f"output.dir={run}"])
    sim = Simulation(scene, scene_path=DAM, device="cpu", resume_frame=8)
    assert [r["frame"] for r in sim.frame_records] == list(range(1, 9))
    assert len(records(run)) == 10 and root_end(run, "dam_break") == 10   # untouched so far
    outputs = FrameOutputs(sim, resume_frame=8)
    try:
        assert [r["frame"] for r in records(run)] == list(range(1, 9)) and root_end(run, "dam_break") == 8
    finally:
        outputs.close()


@pytest.mark.parametrize("sig, code, word", [(signal.SIGTERM, 143, "terminated"), (signal.SIGINT, 130, "interrupted")])
def test_terminated_run_ends_at_its_last_frame(tmp_path, sig, code, word):
    proc = start(DAM, *SMALL, "--frames", 200, "--out", "run", cwd=tmp_path)
    wait_for_records(proc, tmp_path / "run", 3)
    proc.send_signal(sig)
    _, err = proc.communicate(timeout=120)
    assert proc.returncode == code, err
    assert word in err and "Traceback" not in err
    last = records(tmp_path / "run")[-1]["frame"]
    assert root_end(tmp_path / "run", "dam_break") == last < 200
    doc = json.loads((tmp_path / "run" / "run.json").read_text())
    assert doc["status"] == "interrupted" and doc["counts"]["frames"] == last


def test_resume_needs_an_earlier_run_with_a_checkpoint(tmp_path):
    (tmp_path / "tank.yaml").write_text(TANK)
    r = cli("tank.yaml", "--device", "cpu", "--out", "empty", "--resume", cwd=tmp_path)
    assert r.returncode == 2 and "holds no earlier foam_warp run" in r.stderr and "without --resume" in r.stderr
    assert cli("tank.yaml", "--device", "cpu", "--out", "run", cwd=tmp_path).returncode == 0
    r = cli("tank.yaml", "--device", "cpu", "--out", "run", "--resume", cwd=tmp_path)
    assert r.returncode == 2 and "no checkpoint" in r.stderr and "Traceback" not in r.stderr
    assert "run again with --overwrite to start over" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    both = cli("tank.yaml", "--device", "cpu", "--out", "run", "--resume", "--overwrite", cwd=tmp_path)
    assert both.returncode == 2 and "exclude each other" in both.stderr
    every = ["--set", "output.checkpoint_every=4"]
    assert cli("tank.yaml", "--device", "cpu", "--out", "gap", *every, cwd=tmp_path).returncode == 0
    (tmp_path / "gap" / "frames" / "0003.usdc").unlink()
    r = cli("tank.yaml", "--device", "cpu", "--out", "gap", "--resume", *every, cwd=tmp_path)
    assert r.returncode == 2 and "frame 3 " in r.stderr and "is missing" in r.stderr, r.stderr


@pytest.mark.parametrize("strength", [3000.0, -3000.0])
def test_blow_up_stops_with_exit_code_3(tmp_path, strength):
    """A vortex at the largest strength the scene bounds admit (its peak acceleration about
    1e6 m/s^2) throws the water past the blow-up bound in the first frame."""
    (tmp_path / "tank.yaml").write_text(TANK.replace("frames: 6", "frames: 8") + (
        f"forces: [{{type: vortex, center: [0.25, 0.1, 0.25], axis: [0, 1, 0], strength: {strength}}}]\n"))
    r = cli("tank.yaml", "--device", "cpu", "--out", "run", cwd=tmp_path)
    assert r.returncode == 3, r.stderr
    assert "Traceback" not in r.stderr
    lines = [line for line in r.stderr.splitlines() if line.startswith("error: ")]
    assert len(lines) == 1 and "frame " in lines[0] and ("speed" in lines[0] or "not finite" in lines[0]), r.stderr
    bad = int(lines[0].split("frame ")[1].split(":")[0])
    run = tmp_path / "run"
    recs = records(run)
    assert [x["frame"] for x in recs] == list(range(1, bad))
    assert root_end(run, "tank") == max(bad - 1, 1)
    assert not (run / "frames" / f"{bad:04d}.usdc").exists()
    doc = json.loads((run / "run.json").read_text())
    assert doc["status"] == "blew_up"
    for x in recs:
        assert math.isfinite(x["max_water_speed"]) and x["max_water_speed"] <= doc["speed_bound"]["bound"]
    for f in range(1, bad):
        for a in frame_arrays(run / "frames" / f"{f:04d}.usdc").values():
            assert np.isfinite(a).all()


def tree(folder):
    return {str(p.relative_to(folder)): (p.read_bytes() if p.is_file() else None)
            for p in sorted(Path(folder).rglob("*")) if not p.is_symlink()}


def test_overwrite_removes_only_the_earlier_runs_files(tmp_path):
    (tmp_path / "tank.yaml").write_text(TANK)
    first = cli("tank.yaml", "--device", "cpu", "--out", "run", "--set", "output.maps=true",
                "--set", "output.preview=true", "--set", "output.checkpoint_every=2", cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    run = tmp_path / "run"
    assert (run / "maps" / "0006_F.png").is_file() and (run / "preview" / "0006.png").is_file()
    (run / "notes.txt").write_text("mine")
    (run / "maps" / "mine.exr").write_text("mine too")
    again = cli("tank.yaml", "--device", "cpu", "--out", "run", "--frames", 3, "--overwrite", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert (run / "notes.txt").read_text() == "mine" and (run / "maps" / "mine.exr").read_text() == "mine too"
    assert sorted(p.name for p in (run / "maps").iterdir()) == ["mine.exr"]   # stale maps gone
    assert not (run / "preview").exists() and not (run / "checkpoints").exists()
    assert sorted(p.name for p in (run / "frames").iterdir()) == ["0001.usdc", "0002.usdc", "0003.usdc", "manifest.usda"]
    assert root_end(run, "tank") == 3 and len(records(run)) == 3


def test_overwrite_removes_the_stages_first_and_run_json_last(tmp_path, monkeypatch):
    """Nothing names the frames while they go, and an --overwrite killed on the way can be run
    again (it needs run.json to know the folder is an earlier run's)."""
    from foam_warp.io import outdir

    (tmp_path / "tank.yaml").write_text(TANK)
    first = cli("tank.yaml", "--device", "cpu", "--out", "run", "--frames", 3, cwd=tmp_path)
    assert first.returncode == 0, first.stderr
    run = tmp_path / "run"
    removed = []
    unlink = outdir.unlink_inside
    monkeypatch.setattr(outdir, "unlink_inside", lambda root, rel: removed.append(rel) if unlink(root, rel) else False)
    outdir.remove_run_files(run, outdir.earlier_run(run))
    frames = [i for i, rel in enumerate(removed) if rel.endswith(".usdc")]
    assert removed.index("tank.usda") < min(frames) and removed[-1] == "run.json", removed
    assert not run.exists() or not any(run.rglob("*"))


def test_overwrite_keeps_a_users_file_named_like_a_frame(tmp_path):
    """frames/0099.usdc was never written by the 6-frame run: --overwrite must leave it."""
    (tmp_path / "tank.yaml").write_text(TANK)
    assert cli("tank.yaml", "--device", "cpu", "--out", "run", cwd=tmp_path).returncode == 0
    run = tmp_path / "run"
    (run / "frames" / "0099.usdc").write_bytes(b"a user's layer")
    again = cli("tank.yaml", "--device", "cpu", "--out", "run", "--frames", 3, "--overwrite", cwd=tmp_path)
    assert again.returncode == 0, again.stderr
    assert (run / "frames" / "0099.usdc").read_bytes() == b"a user's layer"
    assert not (run / "frames" / "0004.usdc").exists() and root_end(run, "tank") == 3


def test_overwrite_never_goes_through_a_link(tmp_path):
    (tmp_path / "tank.yaml").write_text(TANK)
    assert cli("tank.yaml", "--device", "cpu", "--out", "run", cwd=tmp_path).returncode == 0
    elsewhere = tmp_path / "elsewhere"
    (tmp_path / "run" / "frames").rename(elsewhere)
    (elsewhere / ".0007.tmp-0123456789ab.usdc").write_bytes(b"a user's file that looks like a temporary")
    (tmp_path / "run" / "frames").symlink_to(elsewhere)
    before = tree(elsewhere)
    r = cli("tank.yaml", "--device", "cpu", "--out", "run", "--overwrite", cwd=tmp_path)
    assert r.returncode == 2 and "is a link" in r.stderr and "Traceback" not in r.stderr
    assert tree(elsewhere) == before


def test_overwrite_refuses_a_folder_that_is_not_a_run(tmp_path):
    (tmp_path / "tank.yaml").write_text(TANK)
    mine = tmp_path / "mine"
    (mine / "maps").mkdir(parents=True)
    (mine / "run.json").write_text('{"experiment": 7}\n')
    (mine / "tank.usda").write_text("#usda 1.0\n")
    (mine / "maps" / "0001.exr").write_bytes(b"precious")
    before = tree(mine)
    r = cli("tank.yaml", "--device", "cpu", "--out", "mine", "--overwrite", cwd=tmp_path)
    assert r.returncode == 2 and "not the output of an earlier foam_warp run" in r.stderr
    assert tree(mine) == before


def test_overwrite_refuses_root_and_home(tmp_path):
    (tmp_path / "tank.yaml").write_text(TANK)
    r = cli("tank.yaml", "--device", "cpu", "--out", "/", "--overwrite", cwd=tmp_path)
    assert r.returncode == 2 and "root or home folder" in r.stderr and "Traceback" not in r.stderr
    home = tmp_path / "home"
    home.mkdir()
    (home / ".profile").write_text("keep")
    result = subprocess.run([sys.executable, "-m", "foam_warp.run", "tank.yaml", "--device", "cpu", "--out", str(home),
                             "--overwrite"], cwd=tmp_path, capture_output=True, text=True, timeout=600,
                            env={**env(), "HOME": str(home)})
    assert result.returncode == 2 and "root or home folder" in result.stderr
    assert (home / ".profile").read_text() == "keep" and len(list(home.iterdir())) == 1


def test_a_failed_write_exits_1_and_keeps_the_frames_before(tmp_path, monkeypatch, capsys):
    from foam_warp import run
    from foam_warp.io import atomic

    (tmp_path / "tank.yaml").write_text(TANK)
    fsync = atomic._fsync_file

    def disk_full_at_frame_3(path):
        if Path(path).name.startswith(".0003."):
            raise OSError(28, "No space left on device")
        fsync(path)

    monkeypatch.setattr(atomic, "_fsync_file", disk_full_at_frame_3)
    code = run.main([str(tmp_path / "tank.yaml"), "--device", "cpu", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 1 and "No space left on device" in err and "Traceback" not in err
    errors = [line for line in err.splitlines() if line.startswith("error: ")]
    assert len(errors) == 1
    assert [r["frame"] for r in records(tmp_path / "run")] == [1, 2]
    assert root_end(tmp_path / "run", "tank") == 2
    assert json.loads((tmp_path / "run" / "run.json").read_text())["status"] == "failed"


def test_a_failed_record_append_exits_1_with_the_root_at_the_frame_before(tmp_path, monkeypatch, capsys):
    """The publisher thread's error (appending frame 3's record) ends the run like the writer's."""
    from foam_warp import run
    from foam_warp.io import frame_output

    (tmp_path / "tank.yaml").write_text(TANK)
    append = frame_output.append_record

    def disk_full_at_frame_3(path, record):
        if record["frame"] == 3:
            raise OSError(28, "No space left on device")
        append(path, record)

    monkeypatch.setattr(frame_output, "append_record", disk_full_at_frame_3)
    code = run.main([str(tmp_path / "tank.yaml"), "--device", "cpu", "--out", str(tmp_path / "run")])
    err = capsys.readouterr().err
    assert code == 1 and "No space left on device" in err and "Traceback" not in err
    assert len([line for line in err.splitlines() if line.startswith("error: ")]) == 1
    assert "writing outputs failed: writing outputs failed" not in err
    assert [r["frame"] for r in records(tmp_path / "run")] == [1, 2]
    assert root_end(tmp_path / "run", "tank") == 2
    assert json.loads((tmp_path / "run" / "run.json").read_text())["status"] == "failed"
