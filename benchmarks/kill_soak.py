"""Kill a run at random moments, resume it, and check what a user would find after every kill.

``python -m benchmarks.kill_soak [--seeds 6] [--frames 60] [--signal KILL|TERM|INT] [--out DIR]``
runs the dam break at 12 cells (CPU, adaptive filter, foam on, USD on) once uninterrupted, then,
per seed, starts it and sends the signal at a random moment 1 to 3.2 s after each start (the start
takes about 1 s; TERM and INT must end it with 143 and 130 and no traceback, unless the run had
completed and was exiting),
resuming with ``--resume`` (or starting over while no checkpoint exists) until a run completes.
The checkpoint interval cycles through 1, 2 and 3 frames with the seed. After every kill the cache
must be truthful: the records name frames 1..n without a gap, the root ends at n or n - 1 (a kill
between a frame's record and its root), and every frame the records name is on disk. At the end
every frame layer must equal the uninterrupted run's bit for bit, and so must the records'
particle and foam counts. It prints one line per kill and per seed, and exits 1 at the first
failure (the failed run's folder is kept).
"""
from __future__ import annotations

import argparse
import json
import random
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
DAM = ROOT / "scenes" / "dam_break.yaml"
SMALL = ["--device", "cpu", "--set", "domain.resolution=12", "--set", "screen.resolution=[40, 30]",
         "--set", "foam.max_particles=20000", "--set", "denoiser.kind=adaptive"]
ARRAYS = ("positions", "velocities", "ids", "protoIndices", "scales", "accelerations")


def records(out: Path) -> list[dict]:
    """The frame records of a run (a torn last line, an append in progress, left out)."""
    from foam_warp.io.manifest import read_records

    return read_records(Path(out) / "frames.jsonl")


def root_end(out: Path, name: str = "dam_break") -> int:
    """The root stage's end time code (the last frame it names)."""
    from pxr import Sdf

    return int(Sdf.Layer.OpenAsAnonymous(str(Path(out) / f"{name}.usda")).endTimeCode)


def frame_arrays(path: Path) -> dict:
    """Every time-sampled array of a frame layer: (prim, attribute) -> NumPy array."""
    from pxr import Sdf

    layer = Sdf.Layer.OpenAsAnonymous(str(path))
    out = {}
    for prim in ("/World/Water", "/World/Foam"):
        for attr in ARRAYS:
            p = Sdf.Path(prim).AppendProperty(attr)
            times = layer.ListTimeSamplesForPath(p)
            if times:
                out[(prim, attr)] = np.asarray(layer.QueryTimeSample(p, times[0]))
    return out


def truthful(out: Path, name: str = "dam_break") -> str | None:
    """None when the cache in ``out`` is truthful (module docstring), else what is wrong."""
    out = Path(out)
    frames = [int(r["frame"]) for r in records(out)]
    last = frames[-1] if frames else 0
    if frames != list(range(1, last + 1)):
        return f"records name frames {frames[:3]}..{frames[-3:]}"
    end = root_end(out, name)
    if not (last - 1 <= end <= last or (end == 1 and last == 0)):
        return f"root ends at {end}, records at {last}"
    missing = [f for f in range(1, last + 1) if not (out / "frames" / f"{f:04d}.usdc").is_file()]
    return f"frames {missing[:5]} named but missing" if missing else None


def _default_sigint():
    # A child that inherits an ignored SIGINT keeps it ignored (Python installs no handler then):
    # 3 of 7 full test runs lost a test's SIGINT so. A shell starts a foreground job with SIGINT at
    # its default: so does this.
    signal.signal(signal.SIGINT, signal.SIG_DFL)


def start(args, cwd: Path, env=None) -> subprocess.Popen:
    """``python -m foam_warp.run *args`` in ``cwd``, as a shell's foreground job (stderr piped)."""
    return subprocess.Popen([sys.executable, "-m", "foam_warp.run", *map(str, args)], cwd=cwd, env=env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True, preexec_fn=_default_sigint)


SIGNALS = {"KILL": (signal.SIGKILL, -signal.SIGKILL), "TERM": (signal.SIGTERM, 143), "INT": (signal.SIGINT, 130)}
"""--signal name -> (signal sent, the exit status it must end the run with)."""


def _complete(out: Path) -> bool:
    try:
        return json.loads((out / "run.json").read_text())["status"] == "complete"
    except (OSError, ValueError, KeyError):
        return False


def soak(work: Path, seed: int, frames: int, sig: str = "KILL", log=print) -> int:
    """One seed: kills until the run completes, then the comparison. Returns the kill count.

    With ``sig`` TERM or INT the run must also end with its exit status (143, 130) and no
    traceback, whenever the signal comes (while starting, simulating or closing)."""
    sent, status = SIGNALS[sig]
    rng = random.Random(seed)
    args = [str(DAM), *SMALL, "--frames", str(frames), "--set", f"output.checkpoint_every={seed % 3 + 1}"]
    out = work / f"run{seed}"
    kills, fresh = 0, True
    while True:
        flags = ["--overwrite"] if fresh and out.exists() else ([] if fresh else ["--resume"])
        proc = start([*args, "--out", out.name, *flags], work)
        delay = rng.uniform(1.0, 3.2)
        try:
            code = proc.wait(timeout=delay)
        except subprocess.TimeoutExpired:
            proc.send_signal(sent)
            got = proc.wait(timeout=120)
            code = None
        err = proc.stderr.read()
        if code is None:
            if got != status and _complete(out):   # the signal came as the finished run exited
                got = 0
            if got != 0 and (got != status or "Traceback" in err):
                raise AssertionError(f"seed {seed}: SIG{sig} after {delay:.2f} s ended the run with {got}: {err[-800:]}")
            kills += 1
            if (out / "frames.jsonl").exists():
                wrong = truthful(out)
                if wrong:
                    raise AssertionError(f"seed {seed}, kill {kills} after {delay:.2f} s: {wrong}")
                fresh = fresh and not any(p.stem.isdigit() for p in (out / "checkpoints").glob("*.npz"))
            log(f"seed {seed}: SIG{sig} {kills} after {delay:.2f} s, {len(records(out)) if out.exists() else 0} frames")
            if got == 0:
                break
            continue
        if code != 0:
            raise AssertionError(f"seed {seed}: exit {code}: {err[-500:]}")
        break
    doc = json.loads((out / "run.json").read_text())
    assert doc["status"] == "complete", doc["status"]
    assert [int(r["frame"]) for r in records(out)] == list(range(1, frames + 1)) and root_end(out) == frames
    for f in range(1, frames + 1):
        a = frame_arrays(work / "ref" / "frames" / f"{f:04d}.usdc")
        b = frame_arrays(out / "frames" / f"{f:04d}.usdc")
        assert a.keys() == b.keys() and all(np.array_equal(a[k], b[k]) for k in a), f"seed {seed}: frame {f} differs"
    for r1, r2 in zip(records(work / "ref"), records(out)):
        assert r1["particles"] == r2["particles"] and r1["foam"] == r2["foam"], f"seed {seed}: record {r1['frame']}"
    return kills


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, default=6)
    p.add_argument("--frames", type=int, default=60)
    p.add_argument("--out", default="/tmp/kill_soak")
    p.add_argument("--signal", choices=sorted(SIGNALS), default="KILL", help="what to stop the runs with")
    args = p.parse_args(argv)
    work = Path(args.out)
    work.mkdir(parents=True, exist_ok=True)
    again = ["--overwrite"] if (work / "ref").exists() else []
    ref = subprocess.run([sys.executable, "-m", "foam_warp.run", str(DAM), *SMALL, "--frames", str(args.frames),
                          "--out", "ref", *again], cwd=work, capture_output=True, text=True)
    if ref.returncode != 0:
        print(ref.stderr[-1000:], file=sys.stderr)
        return 1
    total = 0
    for seed in range(args.seeds):
        try:
            kills = soak(work, seed, args.frames, args.signal)
        except AssertionError as e:
            print(f"FAILED: {e}", file=sys.stderr)
            return 1
        total += kills
        print(f"seed {seed}: complete after {kills} kills; all {args.frames} frames equal the uninterrupted run",
              flush=True)
    print(f"{args.seeds} soaks, {total} kills: every cache truthful, every run equal to the uninterrupted one")
    return 0


if __name__ == "__main__":
    sys.exit(main())
