"""Benchmark cases for the frame output (step 13): one USD frame written through UsdWriter.

``python -m benchmarks.io_cases --water 100000 --foam 20000`` prints the case's JSON.
"""
from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np

QUICK_SIZES = [(10_000, 1_000), (100_000, 10_000)]


def _frame_arrays(n_water: int, n_foam: int, seed: int = 0):
    rng = np.random.default_rng(seed)
    water = {"positions": rng.random((n_water, 3), dtype=np.float32),
             "velocities": rng.standard_normal((n_water, 3), dtype=np.float32),
             "ids": np.arange(n_water, dtype=np.int64)}
    foam = {"positions": rng.random((n_foam, 3), dtype=np.float32),
            "velocities": rng.standard_normal((n_foam, 3), dtype=np.float32),
            "ids": np.arange(n_foam, dtype=np.int64),
            "kinds": rng.integers(0, 3, n_foam, dtype=np.int32),
            "scales": rng.uniform(0.2, 1.0, n_foam).astype(np.float32)}
    return water, foam


def bench_usd_frame(n_water: int, n_foam: int, repeats: int = 5, warmup: int = 1,
                    out_dir: str | Path | None = None) -> dict:
    """Wall time of ``UsdWriter.write_frame`` (clip layer + root rewrite, both atomic, fsync-ed).

    Each call writes a new frame number, as in a real run (the root has a constant size).
    ``out_dir`` picks the file system measured (default: a temporary folder).
    Returns median/min/max in ms over ``repeats`` calls after ``warmup`` calls, and the
    size of one frame file in bytes.
    """
    from foam_warp.io.usd import UsdWriter

    water, foam = _frame_arrays(n_water, n_foam)
    box = {"name": "box", "points": np.array([[x, y, z] for x in (0, 1) for y in (0, 1) for z in (0, 1)], np.float32),
           "face_vertex_counts": [4] * 6,
           "face_vertex_indices": [0, 1, 3, 2, 4, 6, 7, 5, 0, 4, 5, 1, 2, 3, 7, 6, 0, 2, 6, 4, 1, 5, 7, 3]}
    camera = {"focal_length": 24.0, "horizontal_aperture": 20.955, "vertical_aperture": 15.716,
              "clipping_range": (0.05, 20.0), "transform": np.eye(4)}
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        writer = UsdWriter(tmp, "bench", fps=30.0, start_frame=0, camera=camera,
                           solids=[box], foam_kinds=["spray", "surface_foam", "bubble"],
                           water_radius=0.005, foam_radius=0.002)
        times = []
        for frame in range(warmup + repeats):
            t0 = time.perf_counter()
            writer.write_frame(frame, water, foam, [np.eye(4)])
            if frame >= warmup:
                times.append((time.perf_counter() - t0) * 1e3)
        writer.close()
        frame_bytes = (Path(tmp) / "frames" / "0000.usdc").stat().st_size
    return {"case": "usd_frame", "n_water": n_water, "n_foam": n_foam, "repeats": repeats,
            "median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times),
            "frame_bytes": frame_bytes}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--water", type=int, nargs="*", help="water particle counts (default: the quick sizes)")
    parser.add_argument("--foam", type=int, nargs="*", help="foam particle counts, one per --water")
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--out-dir", default=None, help="folder on the file system to measure")
    args = parser.parse_args(argv)
    sizes = list(zip(args.water, args.foam or [n // 10 for n in args.water])) if args.water else QUICK_SIZES
    results = [bench_usd_frame(w, f, repeats=args.repeats, out_dir=args.out_dir) for w, f in sizes]
    print(json.dumps(results, indent=2))


if __name__ == "__main__":
    main()
