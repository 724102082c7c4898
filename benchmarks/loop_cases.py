"""Benchmark cases for the frame loop's writing (issue 12 points 1-2): outputs on against off, and
the cost of a frame against the frame count.

``outputs``: ``Simulation.run`` of a scene twice in one process, once writing its outputs with
``output.usd=true`` (frames written by the writer thread from host snapshots, USD layers by worker
processes on CUDA, the scene's maps, previews and checkpoints: ``output.checkpoint_every``
defaults to 10) and once writing nothing (``write_outputs=False``: the same stages and blow-up
guard), after a warm-up run that loads every module.
The frame time is the median interval between consecutive frames handed to the progress callback
after ``skip`` frames (graph capture), and ``run_ms_per_frame`` is the whole run (the writer's
final drain included) over its frames. ``writer_ms`` is the writer thread's own time per frame:
when it exceeds the simulation's frame time, the run goes at the writer's pace.

``flat``: a tiny CPU scene for ``--frames`` (2000) frames with USD on: median frame interval and
writer time per frame over frames 10-60 and over the last 50 frames.

    python -m benchmarks.loop_cases outputs --device cuda --scene two_boxes --frames 30 --out results/cuda_loop_h100.json
    python -m benchmarks.loop_cases outputs --device cpu --scene dam_break --frames 30 --set domain.resolution=48
    python -m benchmarks.loop_cases flat --frames 2000 --out results/cpu_loop_flat.json
"""
from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from pathlib import Path

import warp as wp

SCENES = Path(__file__).resolve().parents[1] / "scenes"
FLAT_SCENE = """\
name: flat
time: {dt: 0.02, fps: 25, frames: 10}
domain: {upper: [0.5, 0.5, 0.5], resolution: 8}
fluid: {particles_per_cell: 2, blocks: [{lower: [0, 0, 0], upper: [0.5, 0.2, 0.5]}]}
foam: {enabled: false}
denoiser: {kind: none}
"""


def _timed_run(scene, path, device, write_outputs: bool = True) -> dict:
    from foam_warp.simulation import Simulation

    sim = Simulation(scene, scene_path=path, device=device, write_outputs=write_outputs)
    stamps = []
    t0 = time.perf_counter()
    sim.run(progress=lambda stats: stamps.append(time.perf_counter()))
    wp.synchronize_device(device)
    t1 = time.perf_counter()
    return {"stamps": stamps, "t0": t0, "t1": t1, "writer_ms": list(sim.writer_ms),
            "particles": sim.frame_records[-1]["particles"],
            "foam": sim.frame_records[-1].get("foam", {}).get("foam_count", 0)}


def _intervals(stamps, lo, hi):
    return [(b - a) * 1e3 for a, b in zip(stamps[lo:hi - 1], stamps[lo + 1:hi])]


def bench_outputs(device, scene_name: str, frames: int, overrides: list[str], skip: int = 3,
                  out_dir: str | None = None) -> dict:
    """Frame time with USD on and off (see the module docstring)."""
    from foam_warp.scene.loader import load_scene

    path = SCENES / f"{scene_name}.yaml"
    device = str(wp.get_device(device))
    result = {"case": "outputs", "scene": scene_name, "device": device, "frames": frames, "skip": skip,
              "overrides": list(overrides)}
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        warm = load_scene(path, list(overrides) + ["time.frames=2", f"output.dir={Path(tmp) / 'warm'}"])
        _timed_run(warm, path, device)
        for label in ("on", "off"):
            scene = load_scene(path, list(overrides) + [f"time.frames={frames}", "output.usd=true",
                                                         f"output.dir={Path(tmp) / label}"])
            r = _timed_run(scene, path, device, write_outputs=label == "on")
            iv = _intervals(r["stamps"], skip, len(r["stamps"]))
            timed = len(r["stamps"]) - skip
            result[label] = {
                "frame_ms_median": statistics.median(iv),
                "run_ms_per_frame": (r["t1"] - r["stamps"][skip - 1]) * 1e3 / timed,
                "writer_ms_median": statistics.median(r["writer_ms"][skip:]) if r["writer_ms"] else 0.0,
                "particles": r["particles"], "foam": r["foam"],
            }
    result["ratio_on_off"] = result["on"]["run_ms_per_frame"] / result["off"]["run_ms_per_frame"]
    return result


def bench_flat(frames: int = 2000, window: int = 50, out_dir: str | None = None) -> dict:
    """Per-frame cost at the start and at the end of a long tiny run with USD on (CPU)."""
    from foam_warp.scene.loader import load_scene

    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        path = Path(tmp) / "flat.yaml"
        path.write_text(FLAT_SCENE)
        scene = load_scene(path, [f"time.frames={frames}", f"output.dir={Path(tmp) / 'out'}"])
        r = _timed_run(scene, path, "cpu")
    early, late = (10, 10 + window), (frames - window, frames)
    out = {"case": "flat", "device": "cpu", "frames": frames, "window": window}
    for name, (lo, hi) in (("early", early), ("late", late)):
        out[name] = {"frames": [lo + 1, hi], "frame_ms_median": statistics.median(_intervals(r["stamps"], lo, hi)),
                     "writer_ms_median": statistics.median(r["writer_ms"][lo:hi])}
    out["frame_ratio_late_early"] = out["late"]["frame_ms_median"] / out["early"]["frame_ms_median"]
    out["writer_ratio_late_early"] = out["late"]["writer_ms_median"] / out["early"]["writer_ms_median"]
    out["parts"] = _writer_parts(frames, window, early, late, out_dir)
    return out


def _writer_parts(frames, window, early, late, out_dir) -> dict:
    """The writer's parts alone (a 400-particle layer, the record append, the root rewrite), ms."""
    import numpy as np

    from foam_warp.io.manifest import append_record
    from foam_warp.io.usd import UsdWriter

    camera = {"focal_length": 24.0, "horizontal_aperture": 20.955, "vertical_aperture": 15.716,
              "clipping_range": (0.05, 20.0), "transform": np.eye(4)}
    water = {"positions": np.random.default_rng(0).random((400, 3), dtype=np.float32),
             "velocities": np.zeros((400, 3), np.float32), "ids": np.arange(400)}
    times = {"layer": [], "record": [], "root": []}
    with tempfile.TemporaryDirectory(dir=out_dir) as tmp:
        w = UsdWriter(tmp, "flat", 25.0, 1, camera, [], ["foam"], 0.01, 0.01)
        for f in range(1, frames + 1):
            t0 = time.perf_counter()
            w.write_layer(f, water, None, [])
            t1 = time.perf_counter()
            append_record(Path(tmp) / "frames.jsonl", {"frame": f, "pressure_iterations": list(range(8))})
            t2 = time.perf_counter()
            w.publish(f)
            t3 = time.perf_counter()
            for k, dt in zip(times, (t1 - t0, t2 - t1, t3 - t2)):
                times[k].append(dt * 1e3)
    return {k: {"early_ms": statistics.median(v[early[0]:early[1]]), "late_ms": statistics.median(v[late[0]:late[1]])}
            for k, v in times.items()}


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("case", choices=["outputs", "flat"])
    parser.add_argument("--device", default="cpu")
    parser.add_argument("--scene", default="two_boxes")
    parser.add_argument("--frames", type=int, default=None, help="frames (outputs: 30, flat: 2000)")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--out-dir", default=None, help="folder on the file system to write to (default: a temporary folder)")
    parser.add_argument("--out", default=None, help="write the result JSON here too")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    if args.case == "outputs":
        result = bench_outputs(args.device, args.scene, args.frames or 30, args.overrides, out_dir=args.out_dir)
    else:
        result = bench_flat(args.frames or 2000, out_dir=args.out_dir)
    result["warp"] = wp.__version__
    from benchmarks.report import emit_json

    emit_json(result, args.out)


if __name__ == "__main__":
    main()
