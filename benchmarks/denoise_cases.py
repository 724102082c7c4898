"""Benchmark cases of the map denoiser (stage 6): one MapDenoiser call on H x W maps.

The call is what the simulation pays per frame: normalisation, the network, de-normalisation
and the writes into D*, Z*, reading and writing Warp arrays zero-copy. The maps are synthetic
(a covered blob with noisy D and Z, about 60% coverage); the weights are the untrained network's
(the time does not depend on their values). Target: 400x300 under 1 ms on an H100 for the shipped
preset (issue 14; the shipped weights are ``compact3``, ``compact``'s first three levels;
``compact_half``, ``compact`` at half resolution, has 3.6 times fewer operations; ``--compile
MODE`` adds compiled networks, ``--profile`` the kernels of one call).

On CUDA each repetition is timed by CUDA events on Warp's stream (the denoiser runs its captured
graph there); on the CPU by the host clock around a synchronisation. Results in milliseconds:
``median_ms, min_ms, max_ms`` after warm-up, with the sizes, precision and device.

``bench_model`` times the same work on torch tensors alone (no Warp arrays): the network's own
cost, and a check that runs where Warp is not installed.

``python -m benchmarks.denoise_cases --device cuda [--torch-only]`` prints them as JSON.
"""
from __future__ import annotations

import argparse
import json
import statistics

import numpy as np


def synthetic_arrays(H: int = 300, W: int = 400, seed: int = 0):
    """NumPy maps (D, Z, M) of H x W nodes: a covered blob with noisy D (m/s) and Z (clip depth)."""
    rng = np.random.default_rng(seed)
    y, x = np.mgrid[0:H, 0:W]
    r = np.hypot((x - W / 2) / (0.45 * W), (y - H / 2) / (0.4 * H))
    M = (r < 1.0).astype(np.float32)
    D = np.where(M > 0, np.abs(rng.normal(0.3, 0.2, (H, W))), 0).astype(np.float32)
    Z = np.where(M > 0, 2.0 + 0.3 * r + rng.normal(0, 0.003, (H, W)), np.inf).astype(np.float32)
    return D, Z, M


def synthetic_maps(device, H: int = 300, W: int = 400, seed: int = 0):
    """A MapState holding synthetic_arrays."""
    from foam_warp.screen.maps import MapState

    D, Z, M = synthetic_arrays(H, W, seed)
    maps = MapState.allocate(W, H, device)
    maps.accel.assign(D)
    maps.depth.assign(Z)
    maps.mask.assign(M)
    return maps


def bench_network(device, preset: str = "paper", H: int = 300, W: int = 400, dtype: str = "auto",
                  arch: str = "unet", graph: bool = True, warmup: int = 10, repeat: int = 50,
                  temporal: bool = False, compile_mode: str | None = None) -> dict:
    """One MapDenoiser call (network ``arch``/``preset`` at ``dtype``, with the previous frame's
    maps as input when ``temporal``, compiled with ``compile_mode``) on H x W maps."""
    import warp as wp

    from foam_warp.denoise.infer import MapDenoiser
    from foam_warp.denoise.model import build_model, count_parameters, network_config

    device = wp.get_device(device)
    model = build_model(network_config(arch, preset, temporal=temporal))
    den = MapDenoiser(model, device, precision=dtype, graph=graph, compile_mode=compile_mode)
    maps = synthetic_maps(device, H, W)
    if device.is_cuda:
        den(maps)  # compile, capture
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
        from .timing import measure

        result = measure(lambda: den(maps), device, warmup=min(warmup, 2), repeat=repeat) | {
            "timing": "host clock around sync"}
    name = f"denoise_{arch}_{preset}" + ("_temporal" if temporal else "") + (f"_compiled_{compile_mode}" if compile_mode else "")
    return {"case": name, "device": f"{device.alias} ({device.name})", "H": H, "W": W,
            "arch": arch, "preset": preset, "precision": den.precision, "graph": den._graph is not None,
            "compiled": den.compiled, "parameters": count_parameters(model), **result}


def profile_network(device, preset: str = "fast", H: int = 300, W: int = 400, dtype: str = "auto",
                    temporal: bool = True, compile_mode: str | None = None, calls: int = 10, top: int = 15) -> dict:
    """Where one MapDenoiser call spends its time: torch.profiler over ``calls`` eager calls (no
    CUDA graph, so every kernel is its own event), the ``top`` kernels (CUDA) or operators (CPU)
    by time, per call. ``kernel_ms_per_call`` is the sum over all of them: the graph's floor."""
    import torch
    import warp as wp
    from torch.profiler import ProfilerActivity, profile

    from foam_warp.denoise.infer import MapDenoiser
    from foam_warp.denoise.model import build_model, network_config

    device = wp.get_device(device)
    den = MapDenoiser(build_model(network_config("unet", preset, temporal=temporal)), device, precision=dtype,
                      graph=False, compile_mode=compile_mode)
    maps = synthetic_maps(device, H, W)
    for _ in range(3):
        den(maps)
    wp.synchronize_device(device)
    activities = [ProfilerActivity.CPU] + ([ProfilerActivity.CUDA] if device.is_cuda else [])
    with profile(activities=activities) as prof:
        for _ in range(calls):
            den(maps)
        wp.synchronize_device(device)
    if device.is_cuda:
        rows = [e for e in prof.key_averages() if e.device_type == torch.autograd.DeviceType.CUDA]
        time_us = [e.self_device_time_total for e in rows]
    else:
        rows = list(prof.key_averages())
        time_us = [e.self_cpu_time_total for e in rows]
    order = sorted(range(len(rows)), key=lambda i: -time_us[i])
    return {"case": f"profile_unet_{preset}" + ("_temporal" if temporal else "") + (f"_compiled_{compile_mode}" if compile_mode else ""),
            "device": f"{device.alias} ({device.name})", "precision": den.precision, "compiled": den.compiled,
            "kernel_ms_per_call": sum(time_us) / calls / 1e3,
            "kernels_per_call": sum(rows[i].count for i in range(len(rows))) / calls,
            "top": [{"name": rows[i].key[:120], "per_call": rows[i].count / calls, "ms_per_call": time_us[i] / calls / 1e3}
                    for i in order[:top]]}


def cuda_event_times(fn, warmup: int, repeat: int) -> list[float]:
    """Milliseconds of ``repeat`` calls of ``fn`` after ``warmup``, each timed by CUDA events on
    torch's current stream (torch only: runs where Warp is not installed)."""
    import torch

    for _ in range(warmup):
        fn()
    torch.cuda.synchronize()
    times = []
    for _ in range(repeat):
        start, end = torch.cuda.Event(enable_timing=True), torch.cuda.Event(enable_timing=True)
        start.record()
        fn()
        end.record()
        end.synchronize()
        times.append(start.elapsed_time(end))
    return times


def bench_model(device="cuda", preset: str = "paper", H: int = 300, W: int = 400, dtype: str = "bf16",
                arch: str = "unet", graph: bool = True, warmup: int = 10, repeat: int = 50, fuse: bool = True) -> dict:
    """The denoiser's work (normalise, network, de-normalise, write) on torch tensors, no Warp.
    fuse=False: the inference copy without the CUDA rewrites of ``foam_warp/denoise/fused.py``."""
    import torch

    from foam_warp.denoise.infer import _PRECISIONS, denoise_arrays
    from foam_warp.denoise.model import build_model, count_parameters, network_config, prepare_inference

    dev = torch.device(device)
    cuda = dev.type == "cuda"
    if cuda:
        torch.backends.cudnn.benchmark = True
    model = build_model(network_config(arch, preset))
    net = prepare_inference(model, dev, _PRECISIONS[dtype], channels_last=cuda, fuse=fuse)
    D, Z, M = (torch.from_numpy(a).to(dev) for a in synthetic_arrays(H, W))
    out_D, out_Z = torch.empty_like(D), torch.empty_like(Z)

    def run():
        with torch.no_grad():
            Ds, Zs = denoise_arrays(net, D, Z, M)
            out_D.copy_(Ds)
            out_Z.copy_(Zs)

    fn = run
    if cuda and graph:
        side = torch.cuda.Stream(dev)
        side.wait_stream(torch.cuda.current_stream(dev))
        with torch.cuda.stream(side):
            for _ in range(3):
                run()
        torch.cuda.current_stream(dev).wait_stream(side)
        g = torch.cuda.CUDAGraph()
        with torch.cuda.graph(g, stream=side):
            run()
        fn = g.replay
    if cuda:
        times = cuda_event_times(fn, warmup, repeat)
        name = torch.cuda.get_device_name(dev)
    else:
        import time

        for _ in range(warmup):
            fn()
        times = []
        for _ in range(repeat):
            t0 = time.perf_counter()
            fn()
            times.append((time.perf_counter() - t0) * 1e3)
        name = "cpu"
    return {"case": f"network_{arch}_{preset}" + ("" if fuse else "_unfused"), "device": name, "H": H, "W": W,
            "arch": arch, "preset": preset, "fused": fuse and cuda,
            "precision": dtype, "graph": cuda and graph, "parameters": count_parameters(model),
            "median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "repeat": repeat,
            "timing": "CUDA events" if cuda else "host clock"}


def precision_error(device="cuda", preset: str = "paper", H: int = 300, W: int = 400, seed: int = 0) -> dict:
    """RMS difference of bf16 / fp16 inference from fp32 over covered nodes, beside the RMS residual.

    The head gets random weights (std 0.01) so the residual is not zero; the numbers show how much
    of a residual of that size the reduced precision loses, for D (m/s) and Z (clip depth).
    """
    import torch

    from foam_warp.denoise.infer import denoise_arrays
    from foam_warp.denoise.model import build_model, network_config, prepare_inference

    dev = torch.device(device)
    torch.manual_seed(seed)
    model = build_model(network_config("unet", preset))
    torch.nn.init.normal_(model.head.weight, std=0.01)
    D, Z, M = (torch.from_numpy(a).to(dev) for a in synthetic_arrays(H, W, seed))
    c = M > 0

    def rms(u, v):
        return float((u - v)[c].double().pow(2).mean().sqrt())

    out = {"case": f"precision_{preset}", "H": H, "W": W}
    with torch.no_grad():
        ref = denoise_arrays(prepare_inference(model, dev, torch.float32), D, Z, M)
        out |= {"residual_rms_D": rms(ref[0], D), "residual_rms_Z": rms(ref[1], Z)}
        for name, dtype in (("bf16", torch.bfloat16), ("fp16", torch.float16)):
            got = denoise_arrays(prepare_inference(model, dev, dtype, channels_last=dev.type == "cuda"), D, Z, M)
            out |= {f"{name}_error_rms_D": rms(got[0], ref[0]), f"{name}_error_rms_Z": rms(got[1], ref[1])}
    return out


def bench_train_step(device="cuda", preset: str = "paper", arch: str = "unet", batch: int = 16, patch: int = 128,
                     warmup: int = 5, repeat: int = 20) -> dict:
    """Training throughput: Adam steps on random patches with bf16 autocast (CUDA), samples per second."""
    import time

    import torch

    from foam_warp.denoise.model import build_model, network_config

    dev = torch.device(device)
    cuda = dev.type == "cuda"
    model = build_model(network_config(arch, preset)).to(dev)
    if cuda:
        model.to(memory_format=torch.channels_last)
        model.memory_format = torch.channels_last
    opt = torch.optim.Adam(model.parameters(), lr=2e-4)
    x = torch.randn(batch, 3, patch, patch, device=dev)
    target = torch.randn(batch, 2, patch, patch, device=dev)

    def step():
        with torch.autocast(dev.type, dtype=torch.bfloat16, enabled=cuda):
            r = model(x)
        loss = (r.float() - target).pow(2).mean()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(warmup):
        step()
    if cuda:
        torch.cuda.synchronize(dev)
    t0 = time.perf_counter()
    for _ in range(repeat):
        step()
    if cuda:
        torch.cuda.synchronize(dev)
    dt = time.perf_counter() - t0
    return {"case": f"train_{arch}_{preset}", "batch": batch, "patch": patch, "amp_bf16": cuda,
            "ms_per_step": 1e3 * dt / repeat, "samples_per_second": batch * repeat / dt}


def run_torch_only(device="cuda", H: int = 300, W: int = 400, repeat: int = 50) -> list[dict]:
    """Torch-only cases: every preset in bf16 with a graph, the paper preset's variants, the
    reduced-precision error and the training throughput."""
    out = [bench_model(device, p, H, W, repeat=repeat) for p in ("small", "compact", "paper")]
    out.append(bench_model(device, "compact", H, W, repeat=repeat, fuse=False))
    out += [bench_model(device, "paper", H, W, dtype="fp16", repeat=repeat),
            bench_model(device, "paper", H, W, dtype="fp32", repeat=repeat),
            bench_model(device, "paper", H, W, graph=False, repeat=repeat),
            bench_model(device, "paper", H, W, arch="dncnn", repeat=repeat),
            precision_error(device, "paper", H, W), precision_error(device, "compact", H, W)]
    out += [bench_train_step(device, p) for p in ("paper", "compact", "small")]
    out.append(bench_train_step(device, "paper", arch="dncnn"))
    return out


def run_all(device, H: int = 300, W: int = 400, repeat: int = 50, compile_mode: str | None = None,
            profile: bool = False) -> list[dict]:
    """Every case of this file on one device (the paper preset only on CUDA: minutes on a CPU).
    compile_mode: also the temporal fast and compact_half networks compiled so. profile: also
    profile_network of those two (eager, and compiled with compile_mode)."""
    import warp as wp

    device = wp.get_device(device)
    out = [bench_network(device, p, H, W, repeat=repeat if device.is_cuda else 3, temporal=True)
           for p in ("fast", "small", "compact_half", "slim", "slimmer", "compact3", "compact4", "compact")]
    for p in ("fast", "compact_half") if compile_mode else ():
        out.append(bench_network(device, p, H, W, repeat=repeat if device.is_cuda else 3, temporal=True,
                                 compile_mode=compile_mode))
    for p in ("fast", "compact_half") if profile else ():
        out += [profile_network(device, p, H, W, compile_mode=m) for m in dict.fromkeys([None, compile_mode])]
    if device.is_cuda:
        for p in ("fast", "small", "compact_half"):
            out += [bench_network(device, p, H, W, dtype=d, repeat=repeat, temporal=True) for d in ("fp16", "fp32")]
            out.append(bench_network(device, p, H, W, graph=False, repeat=repeat, temporal=True))
        out.append(bench_network(device, "small", H, W, repeat=repeat))
        out += [bench_network(device, "compact", H, W, repeat=repeat),
                bench_network(device, "paper", H, W, repeat=repeat),
                bench_network(device, "paper", H, W, dtype="fp16", repeat=repeat),
                bench_network(device, "paper", H, W, graph=False, repeat=repeat),
                bench_network(device, "paper", H, W, arch="dncnn", repeat=repeat)]
    return out


def main(argv=None) -> None:
    import torch

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    parser.add_argument("--H", type=int, default=300)
    parser.add_argument("--W", type=int, default=400)
    parser.add_argument("--repeat", type=int, default=50)
    parser.add_argument("--preset", default=None, help="only this preset (default: run_all)")
    parser.add_argument("--arch", default="unet")
    parser.add_argument("--dtype", default="auto")
    parser.add_argument("--torch-only", action="store_true", help="bench_model cases (no Warp)")
    parser.add_argument("--compile", default=None, metavar="MODE",
                        help="also time the networks compiled with this torch.compile mode (e.g. default)")
    parser.add_argument("--profile", action="store_true", help="also the kernels of one call (profile_network)")
    args = parser.parse_args(argv)
    if args.torch_only:
        results = run_torch_only(args.device, args.H, args.W, args.repeat)
        print(json.dumps({"torch": torch.__version__, "results": results}, indent=2))
        return
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # no init banner: stdout is the JSON alone
    if args.preset:
        results = [bench_network(args.device, args.preset, args.H, args.W, args.dtype, args.arch, repeat=args.repeat,
                                 compile_mode=args.compile)]
        if args.profile:
            results.append(profile_network(args.device, args.preset, args.H, args.W, args.dtype, temporal=False,
                                           compile_mode=args.compile))
    else:
        results = run_all(args.device, args.H, args.W, args.repeat, args.compile, args.profile)
    print(json.dumps({"warp": wp.__version__, "torch": torch.__version__, "results": results}, indent=2))


if __name__ == "__main__":
    main()
