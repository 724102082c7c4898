"""A trained U-Net's weights as the start of a narrower or shallower one (issue 14, point 2: a
faster preset).

``narrow_state(source, state, target)`` maps the weights of a ``unet`` of config ``source`` onto
one of config ``target`` with the same topology (levels, convolutions per stage, kernel, inputs)
and per-level widths at most the source's. Every convolution's output channels form one group;
a narrower group keeps the source channels that matter most, scored by the norm of the weights
that make each channel times the norm of the weights that read it (a channel nobody reads, or
that is never made, scores 0). The readers of a group (the next convolution, and for an encoder
stage's last one the next stage and the decoder's skip input; for a decoder level's last one
the next up-convolution or the head) then read the kept channels at the same offsets.

Where a source group's dropped channels are never read, the narrower network computes exactly
what the source computed (tests/test_denoise_narrow.py); otherwise it starts close to it, and a
fine-tune (``training.train --init SOURCE --preset NARROWER``, through ``preset_state``) recovers
the rest.

``shallow_state(source, state, target)`` maps them onto a U-Net of the source's first L levels
(presets ``compact4``, ``compact3``): the encoder stages and decoder levels kept are copied; the
deepest kept level's up-convolution, which now reads the pooled encoder features instead of the
dropped levels' decoder output, starts at zero, so the network starts as the source with the
dropped levels' contribution removed. The denoising the adaptive filter teaches is local (a few
nodes), which the kept levels see at full resolution.
"""
from __future__ import annotations

import dataclasses

import torch

from .model import NetworkConfig, network_config


@dataclasses.dataclass
class _Layer:
    name: str            # parameter prefix (name.weight, name.bias)
    out_group: int       # the group of channels this layer makes
    in_groups: list      # the groups its input concatenates, in order (-1: the network's input)
    transposed: bool = False  # ConvTranspose2d: weight is (in, out, kh, kw)


def _layers(config: NetworkConfig) -> tuple[list[_Layer], list[int]]:
    """The U-Net's convolutions in forward order and the width of every group."""
    layers: list[_Layer] = []
    widths: list[int] = []

    def add(name, inputs, width, transposed=False):
        widths.append(width)
        layers.append(_Layer(name, len(widths) - 1, inputs, transposed))
        return len(widths) - 1

    ch = config.channels
    g = add("stem", [-1], ch[0])
    skips = []
    for i, n in enumerate(config.convs):
        for j in range(n - 1 if i == 0 else n):
            g = add(f"encoder.{i}.{2 * j}", [g], ch[i])
        skips.append(g)
    for d, (level, n) in enumerate(zip(reversed(range(len(ch))), config.decoder_convs)):
        dc = config.decoder_channels[d]
        u = add(f"up.{d}", [g], dc, transposed=True)
        g = add(f"decoder.{d}.0", [u, skips[level]], dc)
        for m in range(1, n):
            g = add(f"decoder.{d}.{2 * m}", [g], dc)
    layers.append(_Layer("head", -2, [g]))
    return layers, widths


def _check(source: NetworkConfig, target: NetworkConfig) -> None:
    if source.arch != "unet" or target.arch != "unet":
        raise ValueError("narrowing maps a unet onto a unet")
    same = ("kernel", "convs", "decoder_convs", "temporal", "unshuffle")
    diff = [f for f in same if getattr(source, f) != getattr(target, f)]
    if diff:
        raise ValueError(f"narrowing keeps the topology; {', '.join(diff)} differ")
    if any(t > s for t, s in zip(target.channels + target.decoder_channels, source.channels + source.decoder_channels)):
        raise ValueError(f"narrowing cannot widen: {target.channels}/{target.decoder_channels} "
                         f"against {source.channels}/{source.decoder_channels}")


def narrow_state(source: NetworkConfig, state: dict, target: NetworkConfig) -> dict:
    """The state dict of a ``target`` network from a ``source`` network's (module docstring)."""
    _check(source, target)
    layers, src_w = _layers(source)
    _, dst_w = _layers(target)
    w = {k: v.float() for k, v in state.items()}
    score = [torch.zeros(n) for n in src_w]
    made = [torch.zeros(n) for n in src_w]
    for layer in layers:  # how strongly each channel is made and read
        wt = w[f"{layer.name}.weight"]
        if layer.transposed:
            wt = wt.transpose(0, 1)
        if layer.out_group >= 0:
            made[layer.out_group] += wt.flatten(1).norm(dim=1)
        read = wt.transpose(0, 1).flatten(1).norm(dim=1)
        offset = 0
        for g in layer.in_groups:
            n = src_w[g] if g >= 0 else read.numel()
            if g >= 0:
                score[g] += read[offset:offset + n]
            offset += n
    keep = []
    for g, n_dst in enumerate(dst_w):
        order = torch.argsort(score[g] * made[g], descending=True, stable=True)
        keep.append(torch.sort(order[:n_dst]).values)
    out = {}
    for layer in layers:
        wt, bias = w[f"{layer.name}.weight"], w.get(f"{layer.name}.bias")
        out_dim, in_dim = (1, 0) if layer.transposed else (0, 1)
        if layer.out_group >= 0:
            wt = wt.index_select(out_dim, keep[layer.out_group])
            if bias is not None:
                bias = bias.index_select(0, keep[layer.out_group])
        idx, offset = [], 0
        for g in layer.in_groups:
            n = src_w[g] if g >= 0 else wt.shape[in_dim]
            idx.append(torch.arange(n) + offset if g < 0 else keep[g] + offset)
            offset += n
        out[f"{layer.name}.weight"] = wt.index_select(in_dim, torch.cat(idx)).contiguous()
        if bias is not None:
            out[f"{layer.name}.bias"] = bias.contiguous()
    return out


def shallow_state(source: NetworkConfig, state: dict, target: NetworkConfig) -> dict:
    """The state dict of ``target``, the source's first levels (module docstring)."""
    if source.arch != "unet" or target.arch != "unet":
        raise ValueError("dropping levels maps a unet onto a unet")
    L, S = target.levels, source.levels
    same = ("kernel", "temporal", "unshuffle")
    diff = [f for f in same if getattr(source, f) != getattr(target, f)]
    if (diff or not 1 <= L < S or target.channels != source.channels[:L] or target.convs != source.convs[:L]
            or target.decoder_convs != source.decoder_convs[S - L:]
            or target.decoder_channels != source.decoder_channels[S - L:]):
        raise ValueError(f"{target.preset} is not the first {L} levels of {source.preset}"
                         + (f" ({', '.join(diff)} differ)" if diff else ""))
    out = {}
    for name, v in state.items():
        part, index, rest = (name.split(".", 2) + ["", ""])[:3]
        if part == "encoder" and int(index) >= L:
            continue
        if part in ("decoder", "up"):
            d = int(index) - (S - L)
            if d < 0:
                continue
            name = f"{part}.{d}.{rest}"
            if part == "up" and d == 0:  # reads the pooled encoder features now: starts at zero
                c_in = target.channels[-1]
                v = v.new_zeros((c_in, *v.shape[1:]) if v.dim() == 4 else v.shape)
        out[name] = v.float()
    return out


def preset_state(config: NetworkConfig, state: dict, preset: str) -> tuple[NetworkConfig, dict]:
    """A trained U-Net's config and weights as those of the smaller ``preset`` (its first levels:
    shallow_state, or narrower widths: narrow_state), keeping the normalisation and temporal
    input. ValueError if ``preset`` is not such a network (more levels, wider, another topology)."""
    fields = network_config("unet", preset)
    target = config.replace(preset=preset, channels=fields.channels, convs=fields.convs,
                            decoder_channels=fields.decoder_channels, decoder_convs=fields.decoder_convs)
    if target.levels > config.levels:
        raise ValueError(f"it has {target.levels} levels, the checkpoint {config.levels}: a network starts only "
                         "from the weights of one with as many levels or more")
    if target.levels < config.levels:
        return target, shallow_state(config, state, target)
    return target, narrow_state(config, state, target)
