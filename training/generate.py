"""Generate denoiser training data: (raw, adaptive-filtered) map pairs from Warp simulations.

    python -m training.generate --scenes a.yaml b.yaml ... --out DIR [--seeds N] [--frames F]
        [--shard I/N] [--device D] [--jitter J] [--set KEY=VALUE]...

The job list is the deterministic product scenes x seeds: job j runs scene j // seeds with seed
index s = j % seeds (scene seed = the scene's seed + s) and, for s > 0, a camera jittered about
its look-at point (azimuth, elevation, distance and look-at offset drawn from a generator seeded
by the job; s = 0 keeps the scene's camera). Job j belongs to shard I of N when j % N == I, so any
scheduler can spread the work: one process (or machine, or GPU via CUDA_VISIBLE_DEVICES) per I.

Every output frame of a job contributes the raw maps D, Z, M and the adaptive-filtered targets
(the filter of Eq 6, ``ScreenMaps.filter("adaptive")``). A job writes ``DIR/shard-NNNNN.npz``
(NNNNN = j, five digits) atomically; a rerun skips jobs whose file exists. At the end
``DIR/manifest.json`` is rebuilt from all shard files present. The runs use ``denoiser.kind =
adaptive`` and ``foam.enabled = false`` (foam does not change the water or its maps); ``--set``
options apply after those, then the seed and camera overrides of the job.
"""
from __future__ import annotations

import argparse
import math
import sys
import time
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from foam_warp.scene.errors import UserError
from training.dataset import SHARD_ARRAYS, DatasetError, shard_name, write_manifest, write_shard

BASE_OVERRIDES = ("denoiser.kind=adaptive", "foam.enabled=false")


def _load_backend():
    """(load_scene, Simulation): the simulator, imported on use (tests substitute a fake)."""
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    return load_scene, Simulation


@dataclass(frozen=True)
class Job:
    index: int
    scene_path: str
    seed_index: int


def job_list(scenes: list[str], seeds: int) -> list[Job]:
    """Every (scene, seed index) job, in a fixed order."""
    return [Job(i * seeds + s, str(path), s) for i, path in enumerate(scenes) for s in range(seeds)]


def parse_shard(text: str) -> tuple[int, int]:
    """``"I/N"`` -> (I, N) with 0 <= I < N."""
    try:
        i, n = (int(v) for v in text.split("/"))
    except ValueError:
        raise argparse.ArgumentTypeError(f"--shard expects I/N (e.g. 0/4), got {text!r}") from None
    if not (n >= 1 and 0 <= i < n):
        raise argparse.ArgumentTypeError(f"--shard {text}: needs 0 <= I < N")
    return i, n


def shard_jobs(jobs: list[Job], shard: tuple[int, int]) -> list[Job]:
    i, n = shard
    return [j for j in jobs if j.index % n == i]


def jitter_camera(position, look_at, job: Job, amount: float) -> tuple[list[float], list[float]]:
    """Camera (position, look_at) of a job: unchanged for seed index 0, else rotated about the
    look-at point by up to 30*amount degrees in azimuth (about y) and 10*amount in elevation, its
    distance scaled by up to 1 +- 0.2*amount and the look-at point moved by up to 0.05*amount of
    the distance, all drawn from a generator seeded by (scene path, seed index)."""
    p, t = np.asarray(position, np.float64), np.asarray(look_at, np.float64)
    if job.seed_index == 0 or amount <= 0.0:
        return p.tolist(), t.tolist()
    rng = np.random.default_rng([zlib.crc32(Path(job.scene_path).name.encode()), job.seed_index])
    az, el = np.radians(rng.uniform(-30, 30) * amount), np.radians(rng.uniform(-10, 10) * amount)
    scale = 1.0 + rng.uniform(-0.2, 0.2) * amount
    v = p - t
    dist = float(np.linalg.norm(v))
    ca, sa = math.cos(az), math.sin(az)
    v = np.array([ca * v[0] + sa * v[2], v[1], -sa * v[0] + ca * v[2]])
    horiz = math.hypot(v[0], v[2])
    elev = math.atan2(v[1], horiz) + el
    elev = max(min(elev, math.radians(80)), math.radians(-80))
    r = float(np.linalg.norm(v)) * scale
    if horiz > 1e-12:
        v = np.array([v[0] / horiz * r * math.cos(elev), r * math.sin(elev), v[2] / horiz * r * math.cos(elev)])
    t_new = t + rng.uniform(-1, 1, 3) * 0.05 * amount * dist
    return (t_new + v).tolist(), t_new.tolist()


def _vec(v) -> str:
    return "[" + ", ".join(f"{float(x):.9g}" for x in v) + "]"


def run_job(job: Job, out_dir: Path, device: str, frames: int | None, user_overrides: list[str],
            jitter: float, log=print) -> Path | None:
    """Simulate one job and write its shard; returns the shard path (None if it already existed)."""
    path = out_dir / shard_name(job.index)
    if path.exists():
        log(f"job {job.index}: {path.name} exists, skipped")
        return None
    load_scene, Simulation = _load_backend()
    base = list(BASE_OVERRIDES) + list(user_overrides)
    if frames is not None:
        base.append(f"time.frames={int(frames)}")
    scene = load_scene(job.scene_path, base)
    position, look_at = jitter_camera(scene.camera.position, scene.camera.look_at, job, jitter)
    seed = int(scene.seed) + job.seed_index
    overrides = base + [f"seed={seed}", f"camera.position={_vec(position)}", f"camera.look_at={_vec(look_at)}"]
    scene = load_scene(job.scene_path, overrides)
    sim = Simulation(scene, scene_path=job.scene_path, device=device, write_outputs=False)
    t0 = time.perf_counter()
    data: dict[str, list[np.ndarray]] = {k: [] for k in SHARD_ARRAYS}
    for _ in sim.frames():
        maps = sim.screen.maps
        data["raw_D"].append(maps.accel.numpy().copy())
        data["raw_Z"].append(maps.depth.numpy().copy())
        data["M"].append(maps.mask.numpy().copy())
        sim.screen.filter("adaptive")
        data["tgt_D"].append(maps.accel_f.numpy().copy())
        data["tgt_Z"].append(maps.depth_f.numpy().copy())
    if not data["M"]:
        raise DatasetError(job.scene_path, "the scene produced no frames")
    meta = {
        "job": job.index, "scene": scene.name, "scene_path": job.scene_path, "seed": seed,
        "seed_index": job.seed_index, "camera": {"position": position, "look_at": look_at},
        "fps": float(scene.time.fps), "dt": 1.0 / float(scene.time.fps), "device": str(device),
        "overrides": overrides, "seconds": time.perf_counter() - t0,
    }
    write_shard(path, {k: np.stack(v) for k, v in data.items()}, meta)
    log(f"job {job.index}: {scene.name} seed {seed}: {len(data['M'])} frames in "
        f"{meta['seconds']:.1f} s -> {path.name}")
    return path


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m training.generate", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", nargs="+", required=True, help="scene files")
    p.add_argument("--out", required=True, help="data folder")
    p.add_argument("--seeds", type=int, default=1, help="runs per scene (seed index 0..N-1)")
    p.add_argument("--frames", type=int, default=None, help="output frames per run (default: the scene's)")
    p.add_argument("--shard", type=parse_shard, default=(0, 1), help="I/N: run the jobs j with j %% N == I")
    p.add_argument("--device", default=None, help="Warp device (default cuda:0 if present, else cpu)")
    p.add_argument("--jitter", type=float, default=1.0, help="camera jitter amount (0 = none)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override for every run (repeatable)")
    args = p.parse_args(argv)
    if args.seeds < 1:
        p.error("--seeds must be >= 1")
    if args.frames is not None and args.frames < 1:
        p.error("--frames must be >= 1")
    return args


def generate(args: argparse.Namespace, log=print) -> list[Path]:
    """Run this shard's jobs; returns the shard files written now."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # no banner or per-module load lines between the progress lines
    device = args.device if args.device is not None else ("cuda:0" if wp.is_cuda_available() else "cpu")
    jobs = shard_jobs(job_list(args.scenes, args.seeds), args.shard)
    log(f"{len(jobs)} jobs in shard {args.shard[0]}/{args.shard[1]} on {device}")
    written = []
    for job in jobs:
        path = run_job(job, out, device, args.frames, args.overrides, args.jitter, log)
        if path is not None:
            written.append(path)
    write_manifest(out)
    return written


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        generate(args, log=lambda s: print(s, file=sys.stderr, flush=True))
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
