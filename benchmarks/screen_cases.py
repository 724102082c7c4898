"""Benchmark cases of the screen-space maps: splat (Eq 1-5), filters (Eq 6), curvature (Eq 11).

The scene is the paper's two-boxes tank seen by its camera (scenes/two_boxes.yaml): a water
slab of 1.5 x 0.4 x 1.0 m filled with ``n_particles`` jittered particles (radius = their
spacing, as the default ``0.5 dx`` at 8 particles per cell), in shuffled memory order as
after some simulated mixing, splatted into ``nx x ny`` nodes spaced 2 pixels apart.

On CUDA each case is captured once in a CUDA graph and every repetition is one graph
launch timed by CUDA events (device time, no Python launch overhead); on the CPU each
repetition is timed on the host around a device synchronisation. Results in milliseconds:
``median_ms, min_ms, max_ms`` after warm-up, with the sizes and the device.

``python -m benchmarks.screen_cases --device cuda --particles 2000000 [--out FILE]`` writes them as JSON.
"""
from __future__ import annotations

import argparse
import json
import statistics
from types import SimpleNamespace

import numpy as np
import warp as wp

from foam_warp.screen.camera import Camera
from foam_warp.screen.maps import ScreenMaps

from .timing import measure

WATER_LOWER = (0.0, 0.0, 0.0)
WATER_UPPER = (1.5, 0.4, 1.0)


def _camera_and_screen(nx: int, ny: int, radius: float):
    camera = SimpleNamespace(position=(0.75, 1.6, 2.6), look_at=(0.75, 0.2, 0.5), up=(0.0, 1.0, 0.0), fov_deg=45.0,
                             near=0.05, far=20.0)
    screen = SimpleNamespace(resolution=[nx, ny], spacing=2.0, particle_radius=radius,
                             filter=SimpleNamespace(alpha=12.0, eta=0.05, max_size=15))
    return Camera(camera, screen), screen


def water_particles(n_particles: int, seed: int = 0, shuffle: bool = True):
    """Jittered particles filling the water slab: positions (n, 3) float32, d (n,) float32, spacing (m)."""
    lo, hi = np.asarray(WATER_LOWER), np.asarray(WATER_UPPER)
    ext = hi - lo
    spacing = float((np.prod(ext) / n_particles) ** (1.0 / 3.0))
    counts = np.maximum(1, np.ceil(ext / spacing).astype(int))
    rng = np.random.default_rng(seed)
    idx = np.stack(np.meshgrid(*(np.arange(c) for c in counts), indexing="ij"), axis=-1).reshape(-1, 3)[:n_particles]
    x = lo + (idx + rng.uniform(0.25, 0.75, size=idx.shape)) * (ext / counts)
    if shuffle:
        x = x[rng.permutation(len(x))]
    d = rng.gamma(2.0, 0.2, size=len(x))  # mostly slow, a tail of fast particles: adaptive sizes 3..15
    return x.astype(np.float32), d.astype(np.float32), spacing


class ScreenScene:
    """The benchmark scene on one device: particles on the device and the maps that receive them."""

    def __init__(self, device, n_particles: int = 200_000, nx: int = 400, ny: int = 300, shuffle: bool = True,
                 flow_iterations: int = 0):
        self.device = wp.get_device(device)
        x, d, spacing = water_particles(n_particles, shuffle=shuffle)
        self.camera, screen = _camera_and_screen(nx, ny, spacing)
        self.maps = ScreenMaps(self.camera, screen, 2.0 * spacing, len(x), self.device,
                               flow_iterations=flow_iterations)
        self.particle_x = wp.array(x, dtype=wp.vec3, device=self.device)
        self.particle_dv = wp.array(d, dtype=float, device=self.device)
        self.particle_count = wp.array([len(x)], dtype=wp.int32, device=self.device)
        self.sizes = {"particles": len(x), "nx": nx, "ny": ny, "particle_radius_m": spacing}

    def project(self):
        self.maps.project(self.particle_x, self.particle_dv, self.particle_count)


def _time(fn, device, warmup: int, repeat: int) -> dict:
    device = wp.get_device(device)
    if not device.is_cuda:
        return measure(fn, device, warmup=warmup, repeat=repeat) | {"timing": "host clock around sync"}
    fn()  # loads the modules before the capture
    with wp.ScopedCapture(device) as capture:
        fn()
    for _ in range(warmup):
        wp.capture_launch(capture.graph)
    start = wp.Event(device, enable_timing=True)
    end = wp.Event(device, enable_timing=True)
    times = []
    for _ in range(repeat):
        wp.record_event(start)
        wp.capture_launch(capture.graph)
        wp.record_event(end)
        times.append(wp.get_event_elapsed_time(start, end))
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "repeat": repeat,
            "timing": "CUDA graph launch between CUDA events"}


def _record(scene: ScreenScene, case: str, result: dict) -> dict:
    return {"case": case, "device": f"{scene.device.alias} ({scene.device.name})", **scene.sizes, **result}


def bench_splat(device, n_particles: int = 2_000_000, nx: int = 400, ny: int = 300, shuffle: bool = True,
                warmup: int = 5, repeat: int = 50) -> dict:
    """Splat + resolve (Eq 1-5) of ``n_particles`` water particles into ``nx x ny`` nodes."""
    scene = ScreenScene(device, n_particles, nx, ny, shuffle=shuffle)
    result = _time(scene.project, scene.device, warmup, repeat)
    result["coverage"] = float(scene.maps.maps.mask.numpy().mean())
    result["shuffled"] = shuffle
    return _record(scene, "splat", result)


def bench_filter(device, kind: str = "adaptive", n_particles: int = 200_000, nx: int = 400, ny: int = 300,
                 warmup: int = 5, repeat: int = 50) -> dict:
    """Both passes of the ``binomial`` (n = 3) or ``adaptive`` (Eq 6) filter of D and Z."""
    scene = ScreenScene(device, n_particles, nx, ny)
    scene.project()
    result = _time(lambda: scene.maps.filter(kind), scene.device, warmup, repeat)
    return _record(scene, f"filter_{kind}", result)


def bench_curvature(device, n_particles: int = 200_000, nx: int = 400, ny: int = 300, flow_iterations: int = 0,
                    warmup: int = 5, repeat: int = 50) -> dict:
    """Mean curvature (Eq 11) of the adaptive-filtered depth, after ``flow_iterations`` flow steps."""
    scene = ScreenScene(device, n_particles, nx, ny, flow_iterations=flow_iterations)
    scene.project()
    scene.maps.filter("adaptive")
    result = _time(scene.maps.curvature, scene.device, warmup, repeat)
    result["flow_iterations"] = flow_iterations
    return _record(scene, "curvature", result)


def run_all(device, n_particles: int = 2_000_000, nx: int = 400, ny: int = 300, repeat: int = 50) -> list[dict]:
    """Every case of this file on one device."""
    return [
        bench_splat(device, n_particles, nx, ny, shuffle=True, repeat=repeat),
        bench_splat(device, n_particles, nx, ny, shuffle=False, repeat=repeat),
        bench_filter(device, "binomial", nx=nx, ny=ny, repeat=repeat),
        bench_filter(device, "adaptive", nx=nx, ny=ny, repeat=repeat),
        bench_curvature(device, nx=nx, ny=ny, repeat=repeat),
        bench_curvature(device, nx=nx, ny=ny, flow_iterations=10, repeat=repeat),
    ]


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    parser.add_argument("--particles", type=int, default=2_000_000)
    parser.add_argument("--nx", type=int, default=400)
    parser.add_argument("--ny", type=int, default=300)
    parser.add_argument("--repeat", type=int, default=50)
    parser.add_argument("--out", help="write the JSON here instead of printing it")
    args = parser.parse_args(argv)
    results = run_all(args.device, args.particles, args.nx, args.ny, args.repeat)
    text = json.dumps({"warp": wp.__version__, "results": results}, indent=2)
    if args.out:
        with open(args.out, "w") as f:
            f.write(text + "\n")
    else:
        print(text)


if __name__ == "__main__":
    main()
