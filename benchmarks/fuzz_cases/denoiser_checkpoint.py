"""The network denoiser from a damaged checkpoint: one that loads but cannot be right (NaN
weights, impossible kernels or layer sizes, wrong config) or does not load at all. It must be
refused in one line, not fail mid-run.
"""
from __future__ import annotations

from pathlib import Path

from .common import BASE_SCENE, BASE_TEXT, Case, pick


def _denoiser_damage(kind):
    def damage(folder: Path, ctx, rng):
        target = folder / "den.pt"
        with ctx.lock:
            import torch

            from foam_warp.denoise.checkpoint import DEFAULT_WEIGHTS

            if kind in ("truncated", "random_bytes", "text_file", "npz_file", "empty", "folder"):
                data = DEFAULT_WEIGHTS.read_bytes()
                if kind == "truncated":
                    target.write_bytes(data[: int(len(data) * rng.uniform(0.1, 0.9))])
                elif kind == "random_bytes":
                    target.write_bytes(rng.randbytes(4096))
                elif kind == "text_file":
                    target.write_text("these are not the weights you are looking for\n")
                elif kind == "npz_file":
                    import numpy as np

                    with open(target, "wb") as f:
                        np.savez(f, stem=np.zeros(3))
                elif kind == "empty":
                    target.write_bytes(b"")
                else:
                    target.mkdir()
                return
            ckpt = torch.load(DEFAULT_WEIGHTS, map_location="cpu", weights_only=True)
            state, config = ckpt["model"], ckpt["config"]
            if kind == "nan_weights":
                state["stem.weight"][0, 0, 0, 0] = float("nan")
            elif kind == "all_nan":
                for v in state.values():
                    if v.is_floating_point():
                        v.fill_(float("nan"))
            elif kind == "inf_bias":
                state["head.bias"][0] = float("inf")
            elif kind == "huge_weights":
                state["stem.weight"].fill_(torch.finfo(state["stem.weight"].dtype).max)
            elif kind == "kernel_100001":
                config["kernel"] = 100001
            elif kind == "kernel_even":
                config["kernel"] = 4
            elif kind == "channels_huge":
                config["channels"] = [1_000_000, 1_000_000, 1_000_000]
            elif kind == "convs_huge":
                config["convs"] = [100_000, 2, 3]
            elif kind == "config_wrong_types":
                config["kernel"], config["channels"] = "5", "many"
            elif kind == "config_missing":
                ckpt.pop("config")
            elif kind == "format_wrong":
                ckpt["format"] = "other/9"
            elif kind == "weights_wrong_shape":
                state["stem.weight"] = torch.zeros(3, 3, 3, 3)
            elif kind == "weights_missing":
                state.pop("head.weight")
            elif kind == "weights_extra":
                state["evil.weight"] = torch.zeros(1)
            elif kind == "half":
                for key, v in state.items():
                    if v.is_floating_point():
                        state[key] = v.half()
            elif kind == "d_scale_nan":
                config["d_scale"] = float("nan")
            elif kind == "z_eps_zero":
                config["z_eps"] = 0.0
            elif kind != "intact":
                raise ValueError(kind)
            torch.save(ckpt, target)
    return damage


DENOISERS = [
    ("intact", "run"), ("half", "run"), ("nan_weights", "refuse"), ("all_nan", "refuse"), ("inf_bias", "refuse"),
    ("huge_weights", "clean"), ("kernel_100001", "refuse"), ("kernel_even", "refuse"), ("channels_huge", "refuse"),
    ("convs_huge", "refuse"), ("config_wrong_types", "refuse"), ("config_missing", "refuse"),
    ("format_wrong", "refuse"), ("weights_wrong_shape", "refuse"), ("weights_missing", "refuse"),
    ("weights_extra", "refuse"), ("d_scale_nan", "refuse"), ("z_eps_zero", "clean"), ("truncated", "refuse"),
    ("random_bytes", "refuse"), ("text_file", "refuse"), ("npz_file", "refuse"), ("empty", "refuse"),
    ("folder", "refuse"),
]


def gen_denoiser_checkpoint(rng, k):
    """The network denoiser from a checkpoint that loads but cannot be right (NaN weights, a
    100001-wide kernel, layers that cannot fit) or does not load at all."""
    variant, expect = pick(rng, DENOISERS, k, "denoiser")
    args = [BASE_SCENE, "--set", "denoiser={kind: network, checkpoint: den.pt}", "--out", "out"]
    return Case("denoiser_checkpoint", variant, expect, args, files={BASE_SCENE: BASE_TEXT},
                setup=_denoiser_damage(variant))
