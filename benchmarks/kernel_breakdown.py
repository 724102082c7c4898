"""Per-kernel time of a scene's frames on CUDA (issue 13 point 6: what holds a frame back).

Runs ``--warmup`` frames of a scene (outputs off), then ``--frames`` frames with the step's CUDA
graph off (eager launches, so that Warp's activity timing sees every kernel; the torch denoiser's
kernels are not Warp's and show only in the frame's wall time) under ``wp.timing_begin``. Reports,
per Warp kernel (and memcpy, memset and graph launch), milliseconds and launches per frame,
sorted, with the frame's eager wall time beside their sum; writes JSON and a markdown table.
Outside the step's graph the pressure projection still runs as a graph of its own
(``PressureSolver.project``), so it shows as one graph entry; ``benchmarks.mg_sweep`` splits a
solve by kernel.

    python -m benchmarks.kernel_breakdown --scene dam_break --set domain.resolution=128 --set time.cfl=5 \
        --out results/kernels_dam128.json
"""
from __future__ import annotations

import argparse
import collections
import time
from pathlib import Path

import warp as wp

SCENES = Path(__file__).resolve().parents[1] / "scenes"


def breakdown(scene_name: str, overrides: list[str], frames: int, warmup: int, device: str) -> dict:
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    path = SCENES / f"{scene_name}.yaml"
    scene = load_scene(path, list(overrides) + [f"time.frames={warmup + frames}", "output.dir=/tmp/kernel_breakdown"])
    sim = Simulation(scene, scene_path=path, device=device, write_outputs=False)
    for _ in range(warmup):
        sim.advance_frame()
    sim.solver.graphs.enabled = False
    sim.advance_frame()   # one eager frame first: loads whatever the eager path launches
    wp.synchronize_device(device)
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    t0 = time.perf_counter()
    records = [sim.advance_frame() for _ in range(frames)]
    wp.synchronize_device(device)
    wall_ms = (time.perf_counter() - t0) * 1e3 / frames
    results = wp.timing_end()
    per = collections.defaultdict(lambda: [0.0, 0])
    for r in results:
        key = r.name if r.name else str(r.filter)
        per[key][0] += r.elapsed
        per[key][1] += 1
    rows = sorted(({"name": k, "ms_per_frame": v[0] / frames, "launches_per_frame": v[1] / frames}
                   for k, v in per.items()), key=lambda r: -r["ms_per_frame"])
    total = sum(r["ms_per_frame"] for r in rows)
    for r in rows:
        r["share"] = r["ms_per_frame"] / total if total else 0.0
    last = records[-1]
    return {"scene": scene_name, "overrides": list(overrides), "device": str(wp.get_device(device)),
            "frames": frames, "warmup": warmup, "eager_wall_ms_per_frame": wall_ms,
            "kernel_ms_per_frame": total, "launches_per_frame": sum(r["launches_per_frame"] for r in rows),
            "particles": last["particles"], "substeps": last["substeps"],
            "pressure_iterations": last["pressure_iterations"], "kernels": rows}


def markdown(result: dict, top: int = 25) -> str:
    lines = [f"# Kernels of {result['scene']} {' '.join(result['overrides'])} on {result['device']}", "",
             f"{result['frames']} eager frames after {result['warmup']} warm-up frames; {result['particles']:,} "
             f"particles, substeps {result['substeps']}, pressure iterations {result['pressure_iterations']}.",
             f"Eager wall time {result['eager_wall_ms_per_frame']:.2f} ms a frame, Warp kernels and copies "
             f"{result['kernel_ms_per_frame']:.2f} ms in {result['launches_per_frame']:.0f} launches.", "",
             "| kernel | ms / frame | launches / frame | share |", "|---|---:|---:|---:|"]
    for r in result["kernels"][:top]:
        lines.append(f"| `{r['name']}` | {r['ms_per_frame']:.3f} | {r['launches_per_frame']:.0f} | {100 * r['share']:.1f}% |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--scene", default="two_boxes")
    parser.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    parser.add_argument("--frames", type=int, default=3)
    parser.add_argument("--warmup", type=int, default=3)
    parser.add_argument("--device", default="cuda:0")
    parser.add_argument("--out", default=None, help="JSON here, and the markdown table beside it (.md)")
    args = parser.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    result = breakdown(args.scene, args.overrides, args.frames, args.warmup, args.device)
    text = markdown(result)
    print(text)
    if args.out:
        from foam_warp.io.atomic import atomic_write_json, atomic_write_text

        out = Path(args.out)
        out.parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out, result)
        atomic_write_text(out.with_suffix(".md"), text)


if __name__ == "__main__":
    main()
