"""A word where a user would want one: one ``warning:`` line and a run that still succeeds when the
camera sees no water, sits inside a solid or sees no foam candidate, when water blocks lose
particles to a solid, and before a run that would take hours; ``--profile`` prints its table;
a CPU run prints no line about a missing CUDA driver.

Real CLI processes on tiny scenes, started together (each spends seconds importing)."""
import re
import subprocess
import sys
import threading
from concurrent.futures import ThreadPoolExecutor

import pytest

from child_env import child_env
from foam_warp.preflight import SLOW_RUN_S, slow_run_warning
from foam_warp.scene.loader import validate_scene
from tiny_scenes import TINY

ENV = child_env(PYTHONWARNINGS="ignore,default::RuntimeWarning")   # this project's warnings, nobody else's
NO_FOAM = "foam: {enabled: false}\n"
CASES = {
    "no_water": (TINY + "camera: {position: [0.25, 0.3, 1.3], look_at: [0.25, 0.3, 3.0]}\n", [],
                 "warning: frame 1: the camera sees no water (its depth map is empty)"),
    "in_solid": (TINY + "camera: {position: [0.25, 0.4, 0.44], look_at: [0.25, 0.1, 0.25]}\n"
                 "solids: [{shape: box, center: [0.25, 0.4, 0.44], size: [0.08, 0.08, 0.08]}]\n", [],
                 "warning: frame 1: camera.position [0.25, 0.4, 0.44] lies inside solids[0] (solid_0) at t = 0"),
    "no_candidate": (TINY.replace(NO_FOAM, "foam: {enabled: true, max_particles: 1000, acceleration: [100, 200]}\n"),
                     ["--profile"], "warning: frame 1: foam is enabled, but no water in view is a foam candidate "
                                    "(C* is 0 everywhere"),
    "clipped": (TINY + "solids: [{shape: box, center: [0.25, 0.1, 0.25], size: [0.2, 0.2, 0.2]}]\n", [],
                "warning: fluid.blocks[0]: 64 of 409 particles lie inside solids[0] and were removed"),
}
SLOW = TINY.replace("resolution: 8", "resolution: 64").replace("frames: 2", "frames: 5000")
SLOW_LINE = re.compile(r"warning: about [0-9.]+ s a frame on cpu: 5,000 frames would take about [0-9]+ minutes; "
                       r"use --device cuda or a smaller domain\.resolution")


def warning_lines(stderr: str) -> list[str]:
    """The warning lines of a run's stderr (the progress bar redraws with carriage returns)."""
    return [line for line in re.split(r"[\r\n]", stderr) if line.startswith("warning: ")]


def _run_case(tmp_path, name: str) -> subprocess.CompletedProcess:
    scene, args, _ = CASES[name]
    folder = tmp_path / name
    folder.mkdir()
    (folder / "tiny.yaml").write_text(scene)
    return subprocess.run([sys.executable, "-m", "foam_warp.run", "tiny.yaml", "--device", "cpu", "--out", "out",
                           *args], cwd=folder, capture_output=True, text=True, timeout=600, env=ENV)


def _run_slow(tmp_path) -> tuple[str, int]:
    """Starts the slow scene, reads stderr up to its first warning, then stops the run (SIGTERM)."""
    folder = tmp_path / "slow"
    folder.mkdir()
    (folder / "tiny.yaml").write_text(SLOW)
    proc = subprocess.Popen([sys.executable, "-m", "foam_warp.run", "tiny.yaml", "--device", "cpu", "--out", "out"],
                            cwd=folder, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, env=ENV)
    timer = threading.Timer(300, proc.kill)
    timer.start()
    seen = []
    try:
        for line in proc.stderr:
            seen.append(line)
            if line.startswith("warning: ") or line.startswith("error: "):
                break
    finally:
        proc.terminate()
        seen.append(proc.communicate()[1])
        timer.cancel()
    return "".join(seen), proc.returncode


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    tmp_path = tmp_path_factory.mktemp("warnings")
    with ThreadPoolExecutor(max_workers=len(CASES) + 1) as pool:
        slow = pool.submit(_run_slow, tmp_path)
        done = {name: pool.submit(_run_case, tmp_path, name) for name in CASES}
        return {"slow": slow.result(), **{name: f.result() for name, f in done.items()}}


@pytest.mark.parametrize("name", list(CASES))
def test_one_warning_line_and_the_run_succeeds(runs, name):
    result = runs[name]
    assert result.returncode == 0, result.stderr
    assert "Traceback" not in result.stderr
    lines = warning_lines(result.stderr)
    assert len(lines) == 1 and lines[0].startswith(CASES[name][2]), result.stderr
    assert "NVIDIA CUDA driver" not in result.stderr   # Warp's notice: only when the run asks for CUDA


def test_profile_prints_its_table(runs):
    out = runs["no_candidate"].stdout
    header = next(line for line in out.splitlines() if line.startswith("stage"))
    assert header.split() == ["stage", "calls", "total", "ms", "mean", "ms", "share"]
    assert re.search(r"^flip_step +4 +[0-9.,]+ +[0-9.]+ +[0-9.]+%$", out, re.M), out
    assert out.rstrip().endswith("wrote out")


def test_a_run_of_hours_is_announced(runs):
    stderr, _ = runs["slow"]
    lines = warning_lines(stderr)
    assert lines and SLOW_LINE.fullmatch(lines[0]), stderr
    assert "Traceback" not in stderr


def test_slow_run_estimate():
    import yaml

    scene = validate_scene(yaml.safe_load(TINY))
    assert slow_run_warning(scene, "cpu", scene.time.frames) is None
    big = validate_scene(yaml.safe_load(SLOW))
    assert SLOW_LINE.fullmatch("warning: " + slow_run_warning(big, "cpu", big.time.frames))
    assert slow_run_warning(big, "cuda:0", big.time.frames) is None   # a GPU is hundreds of times faster
    assert slow_run_warning(big, "cpu", 10) is None                   # a resume with 10 frames left
    per_frame = float(re.search(r"about ([0-9.]+) s a frame", slow_run_warning(big, "cpu", 5000)).group(1))
    assert slow_run_warning(big, "cpu", int(SLOW_RUN_S / per_frame * 0.9)) is None
