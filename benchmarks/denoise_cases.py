"""Benchmark cases of the map denoiser (stage 6): one MapDenoiser call on H x W maps.

The call is what the simulation pays per frame: normalisation, the network, de-normalisation
and the writes into D*, Z*, reading and writing Warp arrays zero-copy. The maps are synthetic
(a covered blob with noisy D and Z, about 60% coverage); the weights are the untrained network's
(the time does not depend on their values). Target: 400x300 at or under 2 ms on an H100/H200.

On CUDA each repetition is timed by CUDA events on Warp's stream (the denoiser runs its captured
graph there); on the CPU by the host clock around a synchronisation. Results in milliseconds:
``median_ms, min_ms, max_ms`` after warm-up, with the sizes, precision and device.

``python -m benchmarks.denoise_cases --device cuda`` prints them as JSON.
"""
from __future__ import annotations

import argparse
import json
import statistics

import numpy as np
import warp as wp

from .timing import measure


def synthetic_maps(device, H: int = 300, W: int = 400, seed: int = 0):
    """A MapState of H x W nodes with a covered blob, noisy D (m/s) and Z (clip depth)."""
    from foam_warp.screen.maps import MapState

    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:H, 0:W]
    r = np.hypot((x - W / 2) / (0.45 * W), (y - H / 2) / (0.4 * H))
    M = (r < 1.0).astype(np.float32)
    D = np.where(M > 0, np.abs(rng.normal(0.3, 0.2, (H, W))), 0).astype(np.float32)
    Z = np.where(M > 0, 2.0 + 0.3 * r + rng.normal(0, 0.003, (H, W)), np.inf).astype(np.float32)
    maps = MapState.allocate(W, H, device)
    maps.accel.assign(D)
    maps.depth.assign(Z)
    maps.mask.assign(M)
    return maps


def bench_network(device, preset: str = "paper", H: int = 300, W: int = 400, dtype: str = "auto",
                  arch: str = "unet", graph: bool = True, warmup: int = 10, repeat: int = 50) -> dict:
    """One MapDenoiser call (network ``arch``/``preset`` at ``dtype``) on H x W maps."""
    from foam_warp.denoise.infer import MapDenoiser
    from foam_warp.denoise.model import build_model, count_parameters, network_config

    device = wp.get_device(device)
    model = build_model(network_config(arch, preset))
    den = MapDenoiser(model, device, precision=dtype, graph=graph)
    maps = synthetic_maps(device, H, W)
    if device.is_cuda:
        den(maps)  # capture
        for _ in range(warmup):
            den(maps)
        start = wp.Event(device, enable_timing=True)
        end = wp.Event(device, enable_timing=True)
        times = []
        for _ in range(repeat):
            wp.record_event(start)
            den(maps)
            wp.record_event(end)
            times.append(wp.get_event_elapsed_time(start, end))
        result = {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times),
                  "repeat": repeat, "timing": "CUDA events on Warp's stream"}
    else:
        result = measure(lambda: den(maps), device, warmup=min(warmup, 2), repeat=repeat) | {
            "timing": "host clock around sync"}
    return {"case": f"denoise_{arch}_{preset}", "device": f"{device.alias} ({device.name})", "H": H, "W": W,
            "arch": arch, "preset": preset, "precision": den.precision, "graph": den._graph is not None,
            "parameters": count_parameters(model), **result}


def run_all(device, H: int = 300, W: int = 400, repeat: int = 50) -> list[dict]:
    """Every case of this file on one device (the paper preset only on CUDA: minutes on a CPU)."""
    device = wp.get_device(device)
    out = [bench_network(device, "small", H, W, repeat=repeat if device.is_cuda else 3)]
    if device.is_cuda:
        out += [bench_network(device, "compact", H, W, repeat=repeat),
                bench_network(device, "paper", H, W, repeat=repeat),
                bench_network(device, "paper", H, W, dtype="fp16", repeat=repeat),
                bench_network(device, "paper", H, W, graph=False, repeat=repeat),
                bench_network(device, "paper", H, W, arch="dncnn", repeat=repeat)]
    return out


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if wp.is_cuda_available() else "cpu")
    parser.add_argument("--H", type=int, default=300)
    parser.add_argument("--W", type=int, default=400)
    parser.add_argument("--repeat", type=int, default=50)
    parser.add_argument("--preset", default=None, help="only this preset (default: run_all)")
    parser.add_argument("--arch", default="unet")
    parser.add_argument("--dtype", default="auto")
    args = parser.parse_args(argv)
    if args.preset:
        results = [bench_network(args.device, args.preset, args.H, args.W, args.dtype, args.arch, repeat=args.repeat)]
    else:
        results = run_all(args.device, args.H, args.W, args.repeat)
    import torch

    print(json.dumps({"warp": wp.__version__, "torch": torch.__version__, "results": results}, indent=2))


if __name__ == "__main__":
    main()
