"""What one USD frame layer costs the writer, part by part, and how many layers per second the
worker processes sustain (issue 12 point 1: "say how fast the writer is and what limits it").

For ``--particles`` water particles (positions, velocities, accelerations, ids: a paper-scale
frame is 1.6M), on this machine's CPU and disk, medians of ``--repeat`` frames:

- ``shm_put_ms``: the writer thread's copy of the arrays into a reused shared-memory block;
- ``convert_ms``: numpy to ``Vt`` arrays (what pxr does, holding the GIL);
- ``export_ms``: ``Sdf.Layer.Export`` of the layer to ``--out-dir`` (no fsync);
- ``fsync_ms``: flushing that file to disk;
- ``layer_ms``: ``write_frame_layer`` as the writer calls it (validation, extents, atomic rename);
- ``pool``: for each of ``--workers`` (default 4 and what a GPU run uses), that many processes
  writing ``--frames`` layers at once from shared memory, as the frame loop's workers do: wall
  ms per layer, i.e. the writer's pace with that many workers;
- ``disk_mb_s``: sequential write with fsync of a file the size of one layer.

    python -m benchmarks.writer_layer --particles 1600000 --out results/writer_layer.json
"""
from __future__ import annotations

import argparse
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np


def _frame(n: int) -> dict:
    rng = np.random.default_rng(0)
    return {"positions": rng.random((n, 3), dtype=np.float32), "velocities": rng.random((n, 3), dtype=np.float32),
            "ids": np.arange(n, dtype=np.int64), "accelerations": rng.random((n, 3), dtype=np.float32)}


def _median_ms(fn, repeat: int) -> float:
    out = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        out.append((time.perf_counter() - t0) * 1e3)
    return statistics.median(out)


def _fsync(path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def bench(particles: int, repeat: int, frames: int, worker_counts: list[int], out_dir: str | None) -> dict:
    import multiprocessing
    from concurrent.futures import ProcessPoolExecutor

    from pxr import Sdf, Vt

    from foam_warp.io.shm import SharedBlock
    from foam_warp.io.usd_layer import (WATER, LayerSpec, _samples, ignore_signals, write_frame_layer,
                                        write_shared_frame_layer)

    water = _frame(particles)
    result = {"particles": particles, "repeat": repeat, "cpus": os.cpu_count()}
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        spec = LayerSpec(tmp, 24.0, 1, (), ("spray", "surface_foam", "bubble"), 0.01, 0.003)
        block = SharedBlock(sum(a.nbytes for a in water.values()) + 64 * len(water))
        block.put(water)   # first touch of the segment's pages
        result["shm_put_ms"] = _median_ms(lambda: block.put(water), repeat)

        def convert():
            return {k: Vt.Vec3fArray.FromNumpy(water[k]) for k in ("positions", "velocities", "accelerations")} | \
                {"ids": Vt.Int64Array.FromNumpy(water["ids"]), "protoIndices": Vt.IntArray(particles)}
        result["convert_ms"] = _median_ms(convert, repeat)
        layer = Sdf.Layer.CreateAnonymous(".usdc")
        _samples(layer, WATER, 1.0, convert())
        probe = str(Path(tmp) / "probe.usdc")
        result["export_ms"] = _median_ms(lambda: layer.Export(probe), repeat)
        result["fsync_ms"] = _median_ms(lambda: (layer.Export(probe), _fsync(probe)), repeat) - result["export_ms"]
        size = os.path.getsize(probe)
        result["layer_mb"] = size / 1e6
        result["layer_ms"] = _median_ms(lambda: write_frame_layer(spec, 1, water, None, []), repeat)
        blob = np.random.default_rng(1).integers(0, 255, size, dtype=np.uint8).tobytes()

        def raw():
            with open(probe, "wb") as f:
                f.write(blob)
                f.flush()
                os.fsync(f.fileno())
        result["disk_mb_s"] = size / 1e6 / (_median_ms(raw, repeat) / 1e3)

        shared = {f"water.{k}": v for k, v in water.items()}   # the frame loop's keys
        blocks = [block] + [SharedBlock(block.shm.size) for _ in range(max(worker_counts) - 1)]
        layouts = [b.put(shared) for b in blocks]
        result["pool"] = []
        for workers in worker_counts:
            with ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn"),
                                     initializer=ignore_signals) as pool:
                for f in [pool.submit(time.sleep, 0.5) for _ in range(workers)]:
                    f.result()   # every worker started and has imported pxr
                t0 = time.perf_counter()
                futures = [pool.submit(write_shared_frame_layer, spec, 1 + k, blocks[k % workers].name,
                                       layouts[k % workers], []) for k in range(frames)]
                for f in futures:
                    f.result()
                wall = time.perf_counter() - t0
            result["pool"].append({"workers": workers, "frames": frames, "ms_per_layer": wall * 1e3 / frames})
        for b in blocks:
            b.close()
    return result


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--particles", type=int, default=1_600_000)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--frames", type=int, default=16, help="layers the worker pool writes")
    parser.add_argument("--workers", type=int, nargs="+", default=None,
                        help="worker pool sizes to time (default: 4 and the frame loop's count on a GPU)")
    parser.add_argument("--out-dir", default=None, help="folder on the disk to measure (default: a temporary folder)")
    parser.add_argument("--out", default=None, help="write the result JSON here too")
    args = parser.parse_args(argv)
    from benchmarks.report import emit_json
    from foam_warp.io.frame_output import layer_workers

    counts = args.workers or sorted({4, layer_workers("cuda:0")})
    emit_json(bench(args.particles, args.repeat, args.frames, counts, args.out_dir), args.out)


if __name__ == "__main__":
    main()
