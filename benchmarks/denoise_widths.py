"""Where the denoiser's time goes, and what narrower networks would take (issue 14, point 2).

For each network variant (a temporal network config, random weights: the time does not depend on
them): one ``MapDenoiser`` call on a 400x300 map (bf16, channels-last, fused, CUDA graph) and the
network alone on a ready input tensor (CUDA graph), so the difference is the cost of the
normalisation, de-normalisation and writes around it. ``--profile`` adds the kernels of one eager
call of the first variant, grouped as convolutions, pooling, concatenation and the rest.

``python -m benchmarks.denoise_widths --device cuda [--profile] [--checkpoint default]`` prints JSON.
"""
from __future__ import annotations

import argparse
import json
import statistics

from .denoise_cases import cuda_event_times, profile_network, synthetic_maps

# name: (arch, preset, overrides of the preset's fields); every variant is temporal
VARIANTS = {
    "compact": ("unet", "compact", {}),
    "compact4": ("unet", "compact4", {}),
    "compact3": ("unet", "compact3", {}),
    "slim": ("unet", "slim", {}),
    "slimmer": ("unet", "slimmer", {}),
    "compact_half": ("unet", "compact_half", {}),
    "small": ("unet", "small", {}),
    "fast": ("unet", "fast", {}),
    "top48": ("unet", "compact", dict(channels=(48, 128, 128, 128, 128), decoder_channels=(64, 64, 64, 64, 48))),
    "slim_4lv": ("unet", "slim", dict(channels=(32, 128, 128, 128), convs=(2, 2, 3, 3), decoder_channels=(64, 64, 64, 32),
                                      decoder_convs=(4, 4, 2, 2))),
    "dncnn": ("dncnn", "paper", {}),
}


def _cuda_times(fn, warmup: int, repeat: int) -> dict:
    times = cuda_event_times(fn, warmup, repeat)
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times)}


def time_variant(name: str, device: str = "cuda", H: int = 300, W: int = 400,
                 warmup: int = 20, repeat: int = 100) -> dict:
    import torch
    import warp as wp

    from foam_warp.denoise.infer import MapDenoiser
    from foam_warp.denoise.model import build_model, count_parameters, network_config

    arch, preset, overrides = VARIANTS[name]
    config = network_config(arch, preset, temporal=True, **overrides)
    model = build_model(config)
    torch.nn.init.normal_(model.head.weight, std=0.01)
    den = MapDenoiser(model, device)
    maps = synthetic_maps(device, H, W)
    with torch.cuda.stream(wp.stream_to_torch(wp.get_stream(device))):
        den(maps)
        call = _cuda_times(lambda: den(maps), warmup, repeat)
    net = den.model
    x = torch.zeros(1, config.in_channels, H, W, device=den.torch_device)
    side = torch.cuda.Stream()
    side.wait_stream(torch.cuda.current_stream())
    with torch.no_grad(), torch.cuda.stream(side):
        for _ in range(3):
            net(x)
    torch.cuda.current_stream().wait_stream(side)
    g = torch.cuda.CUDAGraph()
    with torch.no_grad(), torch.cuda.graph(g, stream=side):
        net(x)
    alone = _cuda_times(g.replay, warmup, repeat)
    return {"variant": name, "config": config.to_dict(), "parameters": count_parameters(model),
            "map_denoiser": call, "network_alone": alone, "graph": den._graph is not None,
            "wrapper_ms": call["median_ms"] - alone["median_ms"]}


def group_kernels(profile: dict) -> dict:
    """Sum a profile's kernels into groups by name."""
    groups: dict[str, float] = {}
    for row in profile["top"]:
        n = row["name"].lower()
        g = ("conv" if any(s in n for s in ("conv", "xmma", "fprop", "dgrad", "implicit", "sm90", "cutlass", "gemm"))
             else "cat" if "cat" in n else "reduce" if "reduce" in n else "elementwise")
        groups[g] = groups.get(g, 0.0) + row["ms_per_call"]
    return groups


def main(argv=None) -> None:
    import torch
    import warp as wp

    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda")
    p.add_argument("--variants", nargs="*", default=list(VARIANTS))
    p.add_argument("--profile", action="store_true")
    p.add_argument("--repeat", type=int, default=100)
    args = p.parse_args(argv)
    wp.config.log_level = wp.LOG_WARNING
    torch.backends.cudnn.benchmark = True
    out = {"warp": wp.__version__, "torch": torch.__version__, "gpu": torch.cuda.get_device_name(), "results": []}
    for name in args.variants:
        out["results"].append(time_variant(name, args.device, repeat=args.repeat))
    if args.profile:
        prof = profile_network(args.device, "compact", temporal=True, top=200)
        out["profile"] = prof | {"groups_ms": group_kernels(prof)}
    print(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
