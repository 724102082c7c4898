"""Benchmark cases of the foam stage: candidates plus marching squares, emission, advection.

``python -m benchmarks.foam_cases --device cuda`` prints every case's JSON. On CUDA the timed
work is captured once in a CUDA graph and replayed (as the frame loop does after warm-up);
the CPU runs the same stages uncaptured.
"""
from __future__ import annotations

import argparse
import json
import tempfile
from types import SimpleNamespace

import numpy as np
import warp as wp

from benchmarks.timing import measure
from foam_warp.foam.state import TriangleState
from foam_warp.foam.system import FoamSystem
from foam_warp.kernels import marching_squares
from foam_warp.kernels.common import FLUID
from foam_warp.screen.camera import Camera
from foam_warp.screen.maps import MapState
from foam_warp.sim.grid import Grid


def _timed(fn, device, repeat: int) -> dict:
    """``measure`` of ``fn``, replayed from a CUDA graph on CUDA devices."""
    device = wp.get_device(device)
    if device.is_cuda:
        fn()
        with wp.ScopedCapture(device=device) as capture:
            fn()
        graph = capture.graph
        result = measure(lambda: wp.capture_launch(graph), device, warmup=3, repeat=repeat)
        result["graph"] = True
        return result
    result = measure(fn, device, warmup=1, repeat=repeat)
    result["graph"] = False
    return result


def _camera(nx: int, ny: int):
    return Camera(
        SimpleNamespace(position=(0.75, 1.35, 2.3), look_at=(0.75, 0.15, 0.5), up=(0.0, 1.0, 0.0),
                        fov_deg=45.0, near=0.05, far=20.0),
        SimpleNamespace(resolution=(nx, ny), spacing=2.0),
    )


def _synthetic_maps(camera, device, seed: int = 0) -> MapState:
    """Maps of a water surface seen from ``camera``: everything covered at 2 m view depth, with
    random discs of fast flow, each a cap of curvature 20 1/m towards the camera (about a fifth
    of the nodes), as the candidate region."""
    nx, ny = camera.nodes
    rng = np.random.default_rng(seed)
    j, i = np.mgrid[0:ny, 0:nx]
    fast = np.zeros((ny, nx), bool)
    w = np.full((ny, nx), 2.0)
    footprint = 2.0 * 2.0 / (nx * float(camera.projection[0, 0]))  # m per node at 2 m
    for _ in range(40):
        cx, cy, r = rng.uniform(0, nx), rng.uniform(0, ny), rng.uniform(0.02, 0.08) * nx
        d2 = (i - cx) ** 2 + (j - cy) ** 2
        fast |= d2 <= r * r
        w = np.minimum(w, 2.0 - np.maximum(r * r - d2, 0.0) * footprint**2 / (2.0 * 0.05))
    maps = MapState.allocate(nx, ny, device)
    maps.mask.fill_(1.0)
    maps.depth_f.assign(wp.array((camera.depth_scale * w + camera.depth_offset).astype(np.float32), device=device))
    maps.accel_f.assign(wp.array(np.where(fast, 0.5, 0.0).astype(np.float32), device=device))
    return maps


def _fields(grid: Grid, device, seed: int = 0):
    """Grid state with fluid below y = 0.3 m and a smooth swirling velocity (about 1 m/s)."""
    nx, ny, nz = grid.shape
    cell = np.zeros(grid.shape, np.int32)
    yc = grid.lower[1] + grid.dx * (np.arange(ny) + 0.5)
    cell[:, yc < 0.3, :] = FLUID

    def swirl(shape, phase):
        a = [np.linspace(0.0, 2.0 * np.pi, n, dtype=np.float32) for n in shape]
        x, y, z = np.meshgrid(*a, indexing="ij")
        return np.sin(x + phase) * np.cos(z - phase) + 0.3 * np.sin(y)

    return SimpleNamespace(
        face_u=wp.array(swirl(grid.u_shape, 0.0), dtype=float, device=device),
        face_v=wp.array(0.3 * swirl(grid.v_shape, 1.0), dtype=float, device=device),
        face_w=wp.array(swirl(grid.w_shape, 2.0), dtype=float, device=device),
        cell_type=wp.array(cell, dtype=wp.int32, device=device),
    )


def _foam_config(max_particles: int):
    from foam_warp.scene.schema import FoamConfig

    return FoamConfig(max_particles=max_particles)


def bench_candidates_marching(device, nx: int = 400, ny: int = 300, repeat: int = 20) -> dict:
    """Eq 12 candidates plus marching squares (count, scan, write) on an (ny, nx) map."""
    camera = _camera(nx, ny)
    maps = _synthetic_maps(camera, device)
    tris = TriangleState.allocate(nx, ny, device)
    defaults = _foam_config(0)

    def run():
        marching_squares.compute_candidates(maps.mask, maps.accel_f, maps.depth_f, camera, 0.01, defaults.acceleration,
                                            defaults.curvature, maps.candidate)
        marching_squares.marching_squares(maps.candidate, camera.spacing, tris.cell_tris, tris.cell_offset,
                                          tris.tri_xy, tris.tri_count)

    result = _timed(run, device, repeat)
    result.update(case="foam_candidates_marching", nodes=[nx, ny], triangles=int(tris.tri_count.numpy()[0]))
    return result


def bench_emit(device, nx: int = 400, ny: int = 300, resolution: int = 128, repeat: int = 20) -> dict:
    """``FoamSystem.emit`` (steps 8-11) on synthetic maps; the live count is reset before each
    emission, so every call writes the same particles."""
    camera = _camera(nx, ny)
    grid = Grid.from_domain((0.0, 0.0, 0.0), (1.5, 1.0, 1.0), resolution)
    maps = _synthetic_maps(camera, device)
    fields = _fields(grid, device)
    capacity = 2_000_000 if wp.get_device(device).is_cuda else 200_000
    system = FoamSystem(_foam_config(capacity), grid, camera, seed=0, device=device)

    def run():
        system.foam.foam_count.zero_()
        system.emit(maps, fields, frame=1, elapsed=1.0 / 30.0, accel_dt=1.0 / 60.0)

    result = _timed(run, device, repeat)
    stats = system.frame_stats()
    result.update(case="foam_emit", nodes=[nx, ny], grid=list(grid.shape), triangles=stats["foam_triangles"],
                  emitted=stats["foam_emitted"], requested=stats["foam_requested"])
    return result


def bench_advect(device, n_foam: int | None = None, resolution: int = 128, repeat: int = 20,
                 with_solids: bool = True) -> dict:
    """``FoamSystem.advance`` (step 12: classify, advect, push out of two rotating boxes, age,
    compact) of ``n_foam`` particles spread over the domain (1M on CUDA, 100k on CPU), none
    expiring, so each step moves the same count."""
    device = wp.get_device(device)
    if n_foam is None:
        n_foam = 1_000_000 if device.is_cuda else 100_000
    grid = Grid.from_domain((0.0, 0.0, 0.0), (1.5, 1.0, 1.0), resolution)
    fields = _fields(grid, device)
    system = FoamSystem(_foam_config(n_foam), grid, _camera(16, 12), seed=0, device=device)
    rng = np.random.default_rng(0)
    f = system.foam
    x = (np.asarray(grid.lower) + rng.random((n_foam, 3)) * (np.asarray(grid.upper) - np.asarray(grid.lower)))
    f.foam_x.assign(wp.array(x.astype(np.float32), dtype=wp.vec3, device=device))
    f.foam_lifetime.fill_(1.0e9)
    f.foam_id.assign(wp.array(np.arange(n_foam, dtype=np.int64), device=device))
    f.foam_count.fill_(n_foam)
    solids = _two_boxes(grid, device) if with_solids else None
    sim_time = wp.zeros(1, dtype=float, device=device)

    def run():
        system.advance(0.006, fields, solids, sim_time)

    result = _timed(run, device, repeat)
    stats = system.frame_stats()
    assert stats["foam_count"] == n_foam
    result.update(case="foam_advect", foam=n_foam, grid=list(grid.shape), solids=2 if with_solids else 0,
                  spray=stats["foam_spray"], surface=stats["foam_surface"], bubble=stats["foam_bubble"])
    return result


def _two_boxes(grid: Grid, device):
    """The two rotating boxes of scenes/two_boxes.yaml."""
    from foam_warp.scene.objects import SolidConfig
    from foam_warp.sim.solids import SolidSet

    configs = [
        SolidConfig.model_validate_json(json.dumps({
            "name": name, "shape": "box", "center": [cx, 0.25, 0.5], "size": [0.1, 0.45, 0.4],
            "motion": {"type": "rotate", "axis": [0, 1, 0], "angular_velocity": w},
        }))
        for name, cx, w in (("box_a", 0.45, 3.0), ("box_b", 1.05, -3.0))
    ]
    return SolidSet(configs, grid, device, tempfile.gettempdir())


def run_all(device) -> list[dict]:
    device = wp.get_device(device)
    cases = [bench_candidates_marching(device), bench_emit(device), bench_advect(device)]
    for c in cases:
        c["device"] = f"{device.alias} ({device.name})"
    return cases


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    args = parser.parse_args()
    print(json.dumps(run_all(args.device), indent=2))


if __name__ == "__main__":
    main()
