"""Benchmark cases of the FLIP core: P2G, G2P plus advection, and a whole solver step.

The water is a dam-break column (x in [0, 0.4], full depth z, height chosen so that
8 particles per cell give about ``n_particles``) in the unit cube at ``res^3`` cells, seeded
in cell order as ``seed_blocks`` writes it (``shuffle=True`` permutes the particles, as after
long mixing). On CUDA the P2G and G2P cases are captured once in a CUDA graph and every
repetition is one graph launch; the step runs as ``FlipSolver.step`` does (its speed readback,
then the captured substep replayed). Every repetition is timed on the host between device
synchronisations (``benchmarks.timing.measure``). Results in milliseconds: ``median_ms,
min_ms, max_ms`` after warm-up, with the sizes and the device.

``python -m benchmarks.flip_cases --device cuda --res 128 --particles 2000000`` prints JSON;
``python -m benchmarks.flip_cases --device cuda --res 150 --particles 1700000 --p2g`` times P2G by both
methods in seeding order and shuffled and prints its per-kernel breakdown.
"""
from __future__ import annotations

import argparse
import json
import statistics

import numpy as np
import warp as wp

from foam_warp.kernels import advect, g2p
from foam_warp.scene.schema import Scene
from foam_warp.sim.emitters import seed_blocks
from foam_warp.sim.grid import Grid
from foam_warp.sim.solver import FlipSolver
from foam_warp.sim.state import GridState, TransferState, WaterState
from foam_warp.sim.transfer import METHODS, default_method, particles_to_grid

from . import timing
from .timing import measure

PARTICLES_PER_CELL = 8
COLUMN_WIDTH = 0.4


def column_upper(n_particles: int, res: int) -> tuple[float, float, float]:
    """Upper corner of the dam-break column that holds about ``n_particles`` at 8 per cell."""
    height = n_particles / (PARTICLES_PER_CELL * COLUMN_WIDTH * res**3)
    if height > 1.0:
        raise ValueError(f"{n_particles} particles do not fit a {COLUMN_WIDTH} m column of the unit cube at {res}^3")
    return (COLUMN_WIDTH, height, 1.0)


def _timed(fn, device, warmup: int, repeat: int) -> dict:
    """``measure`` of ``fn``; on CUDA of one launch of ``fn`` captured as a graph."""
    device = wp.get_device(device)
    if device.is_cuda:
        fn()  # loads the modules before the capture
        with wp.ScopedCapture(device, force_module_load=False) as capture:
            fn()
        graph = capture.graph

        def fn():
            wp.capture_launch(graph)

    return measure(fn, device, warmup=warmup, repeat=repeat) | {"graph": device.is_cuda}


class FlipArrays:
    """Particles and grid of the benchmark column on one device, with a smooth swirl on the faces."""

    def __init__(self, device, n_particles: int, res: int, shuffle: bool = False, seed: int = 0):
        self.device = wp.get_device(device)
        self.grid = Grid.from_domain((0.0, 0.0, 0.0), (1.0, 1.0, 1.0), res)
        block = {"shape": "box", "lower": (0.0, 0.0, 0.0), "upper": column_upper(n_particles, res)}
        x = seed_blocks([block], self.grid, PARTICLES_PER_CELL, seed)
        if shuffle:
            x = x[np.random.default_rng(seed).permutation(len(x))]
        n = len(x)
        self.water = WaterState.allocate(n, self.device)
        self.water.particle_x.assign(x)
        self.water.particle_count.fill_(n)
        self.fields = GridState.allocate(self.grid, self.device)
        self.scratch = TransferState.allocate(self.grid, n, self.device)
        self.dt = wp.array([1.0 / 240.0], dtype=float, device=self.device)
        for axis, face in enumerate((self.fields.face_u, self.fields.face_v, self.fields.face_w)):
            idx = np.indices(face.shape, dtype=np.float32) + 0.5
            idx[axis] -= 0.5
            pos = idx * self.grid.dx
            face.assign(np.sin(2.0 * np.pi * pos[(axis + 1) % 3]).astype(np.float32))
        self.sizes = {"particles": n, "res": res, "cells": self.grid.cell_count, "shuffled": shuffle}

    def p2g(self, method: str | None = None) -> None:
        particles_to_grid(self.grid, self.water, self.fields, self.scratch, False, method)

    def g2p_advect(self) -> None:
        w, f, s = self.water, self.fields, self.scratch
        g2p.g2p(
            w.particle_x, w.particle_count, f.face_u, f.face_v, f.face_w, s.face_u_old, s.face_v_old, s.face_w_old,
            self.grid.lower, self.grid.dx, "flip", 0.97, w.particle_v, w.particle_affine, s.particle_dv_sum,
        )
        advect.advect_rk2(
            w.particle_count, f.face_u, f.face_v, f.face_w, self.grid.lower, self.grid.upper, self.grid.dx,
            1e-3 * self.grid.dx, self.dt, w.particle_x,
        )


def _record(case: str, device, sizes: dict, result: dict) -> dict:
    device = wp.get_device(device)
    return {"case": case, "device": f"{device.alias} ({device.name})", **sizes, **result}


def bench_p2g(device, n_particles: int = 2_000_000, res: int = 128, shuffle: bool = False,
              warmup: int = 3, repeat: int = 20, method: str | None = None) -> dict:
    """Trilinear P2G of the column onto the three face arrays (``sim/transfer.py``: on CUDA by default
    the cell sort and the gather, on the CPU the atomic scatter; ``method`` forces one)."""
    arrays = FlipArrays(device, n_particles, res, shuffle)
    method = default_method(arrays.device) if method is None else method
    result = _timed(lambda: arrays.p2g(method), device, warmup, repeat)
    return _record("p2g", device, arrays.sizes | {"method": method}, result)


def bench_g2p_advect(device, n_particles: int = 2_000_000, res: int = 128, shuffle: bool = False,
                     warmup: int = 3, repeat: int = 20) -> dict:
    """FLIP G2P (blend 0.97) followed by RK2 advection of the column's particles."""
    arrays = FlipArrays(device, n_particles, res, shuffle)
    return _record("g2p_advect", device, arrays.sizes, _timed(arrays.g2p_advect, device, warmup, repeat))


def dam_break_scene(res: int, n_particles: int, preconditioner: str, dt: float = 1.0 / 60.0) -> Scene:
    """The benchmark column as a scene: unit cube, ``res^3`` cells, flip, tolerance 1e-4."""
    return Scene.model_validate({
        "name": "bench_dam_break",
        "time": {"dt": dt, "fps": 1.0 / dt, "frames": 100, "cfl": 1.0},
        "domain": {"lower": [0, 0, 0], "upper": [1, 1, 1], "resolution": res},
        "fluid": {"particles_per_cell": PARTICLES_PER_CELL,
                  "blocks": [{"shape": "box", "lower": [0, 0, 0], "upper": list(column_upper(n_particles, res))}]},
        "pressure": {"preconditioner": preconditioner, "tolerance": 1e-4, "max_iterations": 500},
    })


def bench_step(device, res: int = 128, n_particles: int = 2_000_000, preconditioner: str = "mg",
               dt: float = 1.0 / 60.0, warmup: int = 2, repeat: int = 10, stage_steps: int = 3) -> dict:
    """Whole ``FlipSolver.step(dt)`` of the dam break from rest (on CUDA: one graph launch per step).

    Also reports the substeps of the timed steps, the pressure iterations, and a per-stage
    breakdown (ms per substep, median) from ``stage_steps`` further steps run with ``timing``
    (uncaptured, every stage synchronised)."""
    solver = FlipSolver(dam_break_scene(res, n_particles, preconditioner, dt), device)
    result = measure(lambda: solver.step(dt), solver.device, warmup=warmup, repeat=repeat)
    stats = solver.frame_stats()
    timed = stats["substeps"][-repeat:]
    iterations = stats["pressure_iterations"][-sum(timed):]
    result |= {
        "graph": solver.graphs.enabled,
        "substeps": timed,
        "ms_per_substep": result["median_ms"] / statistics.median(timed),
        "pressure_iterations_median": statistics.median(iterations),
        "failed_solves": stats["failed_solves"],
    }
    solver.timing = True
    solver.stage_times.clear()
    for _ in range(stage_steps):
        solver.step(dt)
    result["stages_ms"] = {name: statistics.median(t) for name, t in solver.stage_times.items()}
    sizes = {"particles": stats["particle_count"], "res": res, "cells": solver.grid.cell_count,
             "preconditioner": preconditioner, "dt": dt}
    return _record("step", device, sizes, result)


def run_all(device, n_particles: int = 2_000_000, res: int = 128, repeat: int = 20) -> list[dict]:
    """Every case of this file on one device."""
    return [
        bench_p2g(device, n_particles, res, repeat=repeat),
        bench_p2g(device, n_particles, res, shuffle=True, repeat=repeat),
        bench_g2p_advect(device, n_particles, res, repeat=repeat),
        bench_step(device, res, n_particles, "jacobi", repeat=max(3, repeat // 2)),
        bench_step(device, res, n_particles, "mg", repeat=max(3, repeat // 2)),
    ]


def p2g_report(device, n_particles: int, res: int, repeat: int = 20, log=print) -> list[dict]:
    """P2G by both methods on the column in seeding order and shuffled (graph-launched times), then
    the per-kernel breakdown of the default method on each order (``timing.kernel_breakdown``)."""
    device = wp.get_device(device)
    rows = []
    for shuffle in (False, True):
        for method in METHODS:
            r = bench_p2g(device, n_particles, res, shuffle=shuffle, repeat=repeat, method=method)
            log(json.dumps({k: r[k] for k in ("method", "shuffled", "particles", "res", "median_ms", "min_ms")}))
            rows.append(r)
    if device.is_cuda:
        for shuffle in (False, True):
            arrays = FlipArrays(device, n_particles, res, shuffle)
            breakdown = timing.kernel_breakdown(arrays.p2g, device)
            timing.print_breakdown(f"P2G ({default_method(device)}, {'shuffled' if shuffle else 'seeding order'}, "
                                   f"{arrays.sizes['particles']} particles, {res}^3)", breakdown, log)
            rows.append({"case": "p2g_breakdown", "shuffled": shuffle, **breakdown})
    return rows


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    parser.add_argument("--particles", type=int, default=2_000_000)
    parser.add_argument("--res", type=int, default=128)
    parser.add_argument("--repeat", type=int, default=20)
    parser.add_argument("--p2g", action="store_true",
                        help="only P2G: both methods, seeding order and shuffled, and the per-kernel breakdown")
    args = parser.parse_args(argv)
    if args.p2g:
        p2g_report(args.device, args.particles, args.res, args.repeat)
        return
    results = run_all(args.device, args.particles, args.res, args.repeat)
    print(json.dumps({"warp": wp.__version__, "results": results}, indent=2))


if __name__ == "__main__":
    main()
