"""Inference-only rewrites of a denoiser network for CUDA: fewer kernels a map (issue 14, point 2).

- ``ConvReLU``: a convolution followed by a ReLU as one cuDNN call
  (``torch.cudnn_convolution_relu``: the convolution, its bias and the ReLU in one kernel, rounded
  once), where the plain network launches three kernels: the convolution, the bias addition and
  the ReLU. Off CUDA it is the plain convolution and ReLU.
- ``SplitStemReLU``: the fp32 stem (the first convolution) as one 16-bit convolution of the
  input split into two 16-bit parts, as precise as fp32 for what the stem reads.
- ``MaxPool2x2``: 2x2 max pooling as the maximum of the four strided sub-grids. That is three
  element-wise kernels, and on these channels-last maps they are faster than PyTorch's pooling
  kernel. The maximum is exact, so the result is the same.

Measured on an H200 (2026-12-25, one 400x300 map, bf16, CUDA graph, `MapDenoiser`):

| network (temporal) | plain | fused | fused + pooling |
|---|---:|---:|---:|
| `compact` | 1.71 ms | 1.48 ms | 1.40 ms |
| `compact_half` | 1.18 ms | 1.00 ms | 0.91 ms |
| `small` | 0.98 ms | 0.87 ms | 0.86 ms |
| `fast` | 0.73 ms | 0.67 ms | 0.62 ms |

(`benchmarks/results/cuda_denoise_fused_h200_2026-12-25.json`; with this module in place, on
another H200 the same day: temporal `compact` 1.53 ms, and the network alone on torch tensors
1.48 ms unfused against 1.24 ms fused, `benchmarks/results/cuda_denoise_h200_2026-12-25.json`.)
The fused network's maps equal the plain one's up to bf16 rounding: at most 0.003 in D (m/s) on
the benchmark's maps. ``fuse_for_cuda`` first tries one fused call on the device. If cuDNN
refuses it (an old cuDNN, a dtype it lacks), the convolutions stay as they are, with a warning.
"""
from __future__ import annotations

import warnings

import torch
import torch.nn.functional as F
from torch import nn


class ConvReLU(nn.Module):
    """relu(conv(x)) for a zero-padded nn.Conv2d; one cuDNN kernel on CUDA."""

    def __init__(self, conv: nn.Conv2d):
        super().__init__()
        self.conv = conv

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        c = self.conv
        if not x.is_cuda:
            return F.relu(c(x))
        return torch.cudnn_convolution_relu(x, c.weight, c.bias, c.stride, c.padding, c.dilation, c.groups)


class SplitStemReLU(nn.Module):
    """relu(stem(x)) of an fp32 input in a 16-bit dtype, without losing the input's precision.

    The stem reads depth noise of ~1e-3 of the normalised depth range, below bf16's resolution
    (model.py), so the plain network runs it in fp32: on an H100 an NCHW fp32 kernel with two
    layout conversions, 0.12 ms of a 1.44 ms call (2026-12-25 profile). Here x = hi + lo and
    w = w_hi + w_lo are each split into two 16-bit numbers, and one 16-bit convolution (fp32
    accumulation) of the input channels [hi, lo, hi] with the weights [w_hi, w_hi, w_lo] gives
    hi*w_hi + lo*w_hi + hi*w_lo: the product to about 16 significant bits (lo*w_lo, 2^-16 of it,
    is dropped), rounded once to the 16-bit output the body reads anyway.
    """

    def __init__(self, conv: nn.Conv2d, dtype: torch.dtype, fuse_relu: bool):
        super().__init__()
        w = conv.weight.detach().float()
        w_hi = w.to(dtype)
        weight = torch.cat([w_hi, w_hi, (w - w_hi.float()).to(dtype)], dim=1)
        if conv.weight.is_contiguous(memory_format=torch.channels_last):
            weight = weight.contiguous(memory_format=torch.channels_last)
        self.register_buffer("weight", weight)
        self.register_buffer("bias", conv.bias.detach().to(dtype))
        self.stride, self.padding, self.dilation = conv.stride, conv.padding, conv.dilation
        self.dtype, self.fuse_relu = dtype, fuse_relu

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = x.float()
        hi = x.to(self.dtype)
        x = torch.cat([hi, (x - hi.float()).to(self.dtype), hi], dim=1)
        if self.fuse_relu and x.is_cuda:
            return torch.cudnn_convolution_relu(x, self.weight, self.bias, self.stride, self.padding, self.dilation, 1)
        return F.relu(F.conv2d(x, self.weight, self.bias, self.stride, self.padding, self.dilation))


class MaxPool2x2(nn.Module):
    """nn.MaxPool2d(2) (odd trailing rows and columns dropped, as there) from strided views."""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        h, w = x.shape[-2] // 2 * 2, x.shape[-1] // 2 * 2
        x = x[..., :h, :w]
        return torch.maximum(torch.maximum(x[..., 0::2, 0::2], x[..., 0::2, 1::2]),
                             torch.maximum(x[..., 1::2, 0::2], x[..., 1::2, 1::2]))


def _fusable(conv: nn.Module) -> bool:
    return (isinstance(conv, nn.Conv2d) and conv.padding_mode == "zeros" and isinstance(conv.padding, tuple)
            and conv.bias is not None)


def _is_pool_2x2(m: nn.Module) -> bool:
    return (isinstance(m, nn.MaxPool2d) and m.kernel_size in (2, (2, 2)) and m.stride in (2, (2, 2))
            and m.padding in (0, (0, 0)) and m.dilation in (1, (1, 1)) and not m.ceil_mode)


def _cudnn_fuses(conv: nn.Conv2d) -> bool:
    """Whether torch.cudnn_convolution_relu runs for this convolution's device, dtype and layout."""
    w = conv.weight
    x = torch.zeros(1, conv.in_channels, 8, 8, device=w.device, dtype=w.dtype)
    x = x.contiguous(memory_format=torch.channels_last if w.is_contiguous(memory_format=torch.channels_last)
                     else torch.contiguous_format)
    try:
        with torch.no_grad():
            ConvReLU(conv)(x)
        return True
    except RuntimeError as e:
        warnings.warn(f"fused convolution + ReLU unavailable ({str(e)[:200]}); the network runs unfused",
                      RuntimeWarning, stacklevel=3)
        return False


def _conv_relu_pairs(seq: nn.Sequential) -> list[int]:
    """Indices i of seq's fusable (Conv2d, ReLU) pairs (seq[i], seq[i + 1]), non-overlapping."""
    mods, found, i = list(seq), [], 0
    while i + 1 < len(mods):
        if _fusable(mods[i]) and isinstance(mods[i + 1], nn.ReLU):
            found.append(i)
            i += 2
        else:
            i += 1
    return found


def fuse_modules(model: nn.Module, convs: bool = True) -> nn.Module:
    """In place: every (Conv2d, ReLU) pair of an nn.Sequential becomes a ConvReLU (when ``convs``)
    and every 2x2 nn.MaxPool2d a MaxPool2x2. Returns the model."""
    for parent in list(model.modules()):
        for name, child in list(parent.named_children()):
            if _is_pool_2x2(child):
                setattr(parent, name, MaxPool2x2())
        pairs = _conv_relu_pairs(parent) if convs and isinstance(parent, nn.Sequential) else []
        if pairs:
            mods = list(parent)
            for i in reversed(pairs):
                mods[i:i + 2] = [ConvReLU(mods[i])]
            parent._modules.clear()
            for j, m in enumerate(mods):
                parent.add_module(str(j), m)
    return model


def fuse_for_cuda(model: nn.Module) -> nn.Module:
    """fuse_modules on an inference copy that lives on CUDA, the convolutions only if cuDNN fuses
    them there (tried once on the first convolution that would be fused); a body in a 16-bit
    dtype also gets its fp32 stem as a SplitStemReLU (``model.fused_stem``)."""
    conv = next((seq[i] for seq in model.modules() if isinstance(seq, nn.Sequential)
                 for i in _conv_relu_pairs(seq)), None)
    convs = conv is not None and conv.weight.is_cuda and _cudnn_fuses(conv)
    body = model.head.weight.dtype
    if body in (torch.bfloat16, torch.float16) and _fusable(model.stem):
        model.fused_stem = SplitStemReLU(model.stem, body, fuse_relu=convs)
    return fuse_modules(model, convs=convs)
