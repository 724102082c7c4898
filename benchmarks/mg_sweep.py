"""Multigrid parameter sweep and per-kernel breakdown of one pressure solve.

    python -m benchmarks.mg_sweep --device cuda --res 150 64 256 --out results/mg_sweep.json
    python -m benchmarks.mg_sweep --device cuda --res 150 256 64 --configs default --out results/mg_default.json

For every (smooth sweeps, coarse sweeps, coarsest size) in ``CONFIGS`` and every grid size, times
one projection of the res^3 dam break (``pressure_cases.bench_pressure``, preconditioner mg) and
records its CG iterations (``--configs default``: only the default, once with the coarse levels
in one block and once launched level by level). On CUDA it then breaks one solve of the default
configuration at the first size down by kernel, memset and copy (``timing.kernel_breakdown``,
printed and written): the solve runs eagerly for that, one launch at a time with the condition
read on the host, so the sum is above the graph-launched time and shows where the time goes and
how many launches there are rather than what it totals.
"""
from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import warp as wp

from foam_warp.io.atomic import atomic_write_json

from . import timing
from .pressure_cases import bench_pressure, projection_case

# (smooth sweeps per level and direction, sweeps each way on the coarsest level, coarsest size)
CONFIGS = [(2, 2, 4), (1, 2, 4), (3, 2, 4), (2, 4, 8), (2, 8, 8), (1, 4, 8), (2, 8, 16), (1, 8, 16), (2, 16, 16)]


def sweep(device, sizes, configs=CONFIGS, repeat: int = 10, log=print, block_levels: bool = True) -> list[dict]:
    rows = []
    for res in sizes:
        for smooth, coarse, coarsest in configs:
            r = bench_pressure(device, res, "mg", warmup=2, repeat=repeat, smooth_sweeps=smooth,
                               coarse_sweeps=coarse, coarsest_size=coarsest, block_levels=block_levels)
            row = {"res": res, "smooth": smooth, "coarse": coarse, "coarsest": coarsest, "block_levels": block_levels,
                   "median_ms": r["median_ms"], "iterations": r.get("iterations"),
                   "converged": r.get("converged"), "levels": r.get("levels")}
            log(json.dumps(row))
            rows.append(row)
    return rows


def kernel_breakdown(device, res: int, **solver_options) -> dict:
    """Per-kernel GPU time and launch count of one eager mg projection of the res^3 dam break."""
    solver, _, _, _, run = projection_case(device, res, "mg", use_graphs=False, **solver_options)
    out = timing.kernel_breakdown(run, device)
    return {"res": res, **solver_options, "solve": solver.read_stats()[-1], **out}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.mg_sweep", description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda")
    p.add_argument("--res", type=int, nargs="+", default=[150, 64, 256])
    p.add_argument("--repeat", type=int, default=10)
    p.add_argument("--configs", choices=["all", "default"], default="all",
                   help="the whole parameter sweep, or only the default (2, 2, 4) with and without the block level")
    p.add_argument("--out", default="mg_sweep.json")
    args = p.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    if args.device.startswith("cuda") and not wp.is_cuda_available():
        p.error("--device cuda: Warp finds no CUDA device here")
    device = wp.get_device(args.device)
    configs = CONFIGS if args.configs == "all" else CONFIGS[:1]
    out = {"device": device.name}
    if args.configs == "default":  # launched first: it does not need the block kernel
        out["sweep_launched_levels"] = sweep(device, args.res, configs, repeat=args.repeat, block_levels=False)
    out["sweep"] = sweep(device, args.res, configs, repeat=args.repeat)
    if device.is_cuda:
        out["breakdown"] = kernel_breakdown(device, args.res[0])
        timing.print_breakdown(f"mg projection {args.res[0]}^3, iterations {out['breakdown']['solve']['iterations']}",
                               out["breakdown"])
    Path(args.out).parent.mkdir(parents=True, exist_ok=True)
    atomic_write_json(args.out, out)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
