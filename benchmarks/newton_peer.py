"""Same-GPU peer: Newton's implicit-MPM water dam break against our FLIP on the same column.

Newton 1.8.0 (a Warp-based physics engine; an optional benchmark dependency, never a runtime one)
ships ``newton/examples/mpm/example_mpm_water_dam_break.py``: a 2 x 1 x 1 m water column
(x in [-2, 0], full 1 m width, z from -0.01 to 1.0, z up) in a 4 x 1 x 4 m tank, gravity 10 m/s^2,
60 frames per second of ``--substeps 2``. ``run_newton`` builds that example headless (Newton's
null viewer), with ``-dx DX --particles-per-cell 2`` (2 per cell axis: 8 per cell) and times
``Example.simulate()`` (one 1/60 s frame, the example's own loop) on the device clock after a
warm-up. ``run_ours`` builds the same column (x in [0, 2], height 1.01 m, full width) and tank
(4 x 4 x 1 m, y up) at the same cell size, 8 particles per cell, the same gravity, and times
``FlipSolver.step(1/60)`` (CFL substeps, one CUDA graph per step). Both run from t = 0 to
``frames / 60`` s (the warm-up frames are the first of them, so both end at the same time) and
report ms per frame (median of the timed frames), particles, substeps, and the water front at
the end: the largest x of any particle from the tank's inner left wall, and the 99.9th
percentile (which ignores lone spray); the front reaches the far wall (4 m) before t = 1 s, so
the time the 99.9% front first reaches 3 m is reported too (read between frames, untimed).

Run it alone: ``python -m benchmarks.newton_peer --device cuda --dx 0.0212`` (1.72M Newton
particles, the size of issue 13); the suites ``paper`` and ``full`` on CUDA run it as the case
``frame_newton_dam_break`` with Newton as its peer (skipped with a note where newton does not
import).
"""
from __future__ import annotations

import argparse
import json
import statistics
import time

import numpy as np
import warp as wp

FPS = 60.0
GRAVITY = 10.0
TANK = (4.0, 4.0, 1.0)  # length, height, width (m); Newton's tank half extents (2, 0.5, 2), z up
COLUMN = (2.0, 1.01, 1.0)  # Newton's --emit-lo (-2, -0.5, -0.01) to --emit-hi (0, 0.5, 1.0)
NEWTON_SUBSTEPS = 2  # the example's default --substeps


FRONT_MARK = 3.0  # m from the left wall: the time the front reaches it is reported


def _front(x_from_wall: np.ndarray) -> dict:
    return {"front_x_m": float(x_from_wall.max()), "front_x_p999_m": float(np.percentile(x_from_wall, 99.9))}


def _timed_frames(advance, positions_x, device, frames: int, warmup: int) -> tuple[list[float], dict]:
    """Runs ``frames`` frames, synchronising around each; the ms of those after ``warmup``, and
    the front at the end (``positions_x()``: particle x from the left wall, read outside the
    timed part of every frame) with the time it first reached ``FRONT_MARK``."""
    times, reached = [], None
    for f in range(frames):
        wp.synchronize_device(device)
        t0 = time.perf_counter()
        advance()
        wp.synchronize_device(device)
        if f >= warmup:
            times.append((time.perf_counter() - t0) * 1e3)
        x = positions_x()
        if reached is None and np.percentile(x, 99.9) >= FRONT_MARK:
            reached = (f + 1) / FPS
    return times, {**_front(x), f"t_front_{FRONT_MARK:g}m_s": reached}


def _summary(times: list[float]) -> dict:
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "repeat": len(times)}


def ours_scene(dx: float, cfl: float):
    """The tank and column as a scene of cubic cells of ``dx``."""
    from foam_warp.scene.schema import Scene

    cells = [max(4, round(n / dx)) for n in TANK]
    upper = [c * dx for c in cells]  # the tank rounded to whole cells; the column clipped to it
    return Scene.model_validate({
        "name": "newton_dam_break",
        "time": {"dt": 1.0 / FPS, "fps": FPS, "frames": 60, "cfl": cfl},
        "domain": {"lower": [0, 0, 0], "upper": upper, "resolution": max(cells)},
        "fluid": {"transfer": "flip", "flip_ratio": 0.97, "particles_per_cell": 8, "gravity": [0.0, -GRAVITY, 0.0],
                  "blocks": [{"shape": "box", "lower": [0, 0, 0], "upper": [min(c, u) for c, u in zip(COLUMN, upper)]}]},
        "pressure": {"preconditioner": "mg", "tolerance": 1e-4, "max_iterations": 200},
    })


def run_ours(device, dx: float, frames: int = 60, warmup: int = 3, cfl: float = 3.0) -> dict:
    """Our FLIP on the column: ms per 1/60 s frame (one ``FlipSolver.step``), counts, front."""
    from foam_warp.sim.solver import FlipSolver

    device = wp.get_device(device)
    solver = FlipSolver(ours_scene(dx, cfl), device)

    def positions_x():
        n = int(solver.water.particle_count.numpy()[0])
        return solver.water.particle_x.numpy()[:n, 0]

    times, front = _timed_frames(lambda: solver.step(1.0 / FPS), positions_x, device, frames, warmup)
    stats = solver.frame_stats()
    n = stats["particle_count"]
    return {
        "case": "newton_dam_break_ours", "dx": solver.grid.dx, "grid": list(solver.grid.shape), "cfl": cfl,
        "particles": n, "frames": frames, "warmup_frames": warmup, "t_end_s": frames / FPS, **_summary(times),
        "substeps": stats["substeps"], "substeps_per_frame_median": statistics.median(stats["substeps"]),
        "pressure_iterations_median": statistics.median(stats["pressure_iterations"]),
        "failed_solves": stats["failed_solves"], "graph": solver.graphs.enabled, **front,
    }


def run_newton(device, dx: float, frames: int = 60, warmup: int = 3, particles_per_axis: int = 2) -> dict:
    """Newton's example as shipped (null viewer): ms per ``simulate()``, counts, front.

    Raises ImportError where newton is not installed."""
    import newton
    import newton.viewer
    from newton.examples.mpm.example_mpm_water_dam_break import Example

    device = wp.get_device(device)
    args = Example.create_parser().parse_args(
        ["-dx", str(dx), "--particles-per-cell", str(particles_per_axis), "--substeps", str(NEWTON_SUBSTEPS),
         "--fps", str(FPS)])
    with wp.ScopedDevice(device):
        t0 = time.perf_counter()
        example = Example(newton.viewer.ViewerNull(num_frames=frames), args)
        build_s = time.perf_counter() - t0

        def positions_x():
            return example.state_0.particle_q.numpy()[:, 0] + 0.5 * TANK[0]

        times, front = _timed_frames(example.simulate, positions_x, device, frames, warmup)
    return {
        "peer": f"newton {newton.__version__} implicit MPM (example_mpm_water_dam_break, null viewer)",
        "dx": dx, "particles": int(example.model.particle_count), "frames": frames, "warmup_frames": warmup,
        "t_end_s": frames / FPS, "substeps_per_frame": NEWTON_SUBSTEPS, "build_s": build_s, **_summary(times),
        **front,
    }


def _t(t: float | None) -> str:
    return "never" if t is None else f"{t:.3f} s"


def newton_peer(device, ours: dict, frames: int = 60, warmup: int = 3) -> list[dict]:
    """Newton's record as a peer of ``ours`` (``run_ours``'s record), with its speedup and a note
    comparing counts, substeps and fronts; skipped with a note where newton does not import."""
    try:
        peer = run_newton(device, ours["dx"], frames=frames, warmup=warmup)
    except ImportError as e:
        return [{"peer": "newton implicit MPM", "skipped": f"newton not installed ({e}); pip install newton==1.8.0"}]
    if peer.get("median_ms") and ours.get("median_ms"):
        peer["speedup"] = peer["median_ms"] / ours["median_ms"]
    mark = f"t_front_{FRONT_MARK:g}m_s"
    peer["note"] = (f"particles newton {peer['particles']:,}, ours {ours['particles']:,}; substeps per frame newton "
                    f"{peer['substeps_per_frame']}, ours {ours['substeps_per_frame_median']:g} (CFL {ours['cfl']:g}); "
                    f"front at t = {peer['t_end_s']:g} s newton {peer['front_x_m']:.3f} m "
                    f"(99.9% {peer['front_x_p999_m']:.3f}), ours {ours['front_x_m']:.3f} m "
                    f"(99.9% {ours['front_x_p999_m']:.3f}); 99.9% front at {FRONT_MARK:g} m at t = newton "
                    f"{_t(peer[mark])}, ours {_t(ours[mark])}")
    return [peer]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    parser.add_argument("--dx", type=float, default=0.0212, help="cell size, m (0.0212: 1.72M Newton particles)")
    parser.add_argument("--frames", type=int, default=60, help="frames of 1/60 s from t = 0 (60: the front at 1 s)")
    parser.add_argument("--warmup", type=int, default=3, help="first frames left out of the timing")
    parser.add_argument("--cfl", type=float, default=3.0, help="our CFL number")
    args = parser.parse_args(argv)
    ours = run_ours(args.device, args.dx, args.frames, args.warmup, args.cfl)
    peer = newton_peer(args.device, ours, args.frames, args.warmup)
    print(json.dumps({"ours": ours, "newton": peer[0]}, indent=1))


if __name__ == "__main__":
    main()
