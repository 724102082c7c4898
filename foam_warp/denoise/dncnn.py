"""DnCNN (Zhang et al. 2017, "Beyond a Gaussian denoiser"), the image-denoising baseline.

17 layers of 3x3 convolutions with 64 channels: conv + ReLU, 15 x (conv + batch norm + ReLU),
conv. Residual learning as in the original: the network predicts the residual, here with the
same input (normalised D, Z, M) and output (D, Z residual) convention and normalisation as the
paper's network (see ``model.py``), and the same zero-initialised last layer. Fully
convolutional with no pooling, so any map size works without padding.
"""
from __future__ import annotations

import torch
from torch import nn
from torch.nn.utils.fusion import fuse_conv_bn_eval

from .model import NetworkConfig, ResidualNet, _conv, _zero_conv


class DnCNN(ResidualNet):
    def __init__(self, config: NetworkConfig):
        super().__init__()
        if config.arch != "dncnn":
            raise ValueError(f"DnCNN needs arch 'dncnn', got {config.arch!r}")
        self.config = config
        k, f, layers = config.kernel, config.channels[0], config.convs[0]
        self.stem = _conv(config.in_channels, f, k)
        body: list[nn.Module] = []
        for _ in range(layers - 2):
            body += [_conv(f, f, k, bias=False), nn.BatchNorm2d(f), nn.ReLU(inplace=True)]
        self.body = nn.Sequential(*body)
        self.head = _zero_conv(f, 2, k)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return self.head(self.body(self._run_stem(x))).float()

    def fuse_batchnorm(self) -> None:
        """Fold each batch norm into its convolution (eval mode only; for inference copies)."""
        if self.training:
            raise RuntimeError("fuse_batchnorm needs eval mode")
        mods = list(self.body)
        fused: list[nn.Module] = []
        i = 0
        while i < len(mods):
            if isinstance(mods[i], nn.Conv2d) and i + 1 < len(mods) and isinstance(mods[i + 1], nn.BatchNorm2d):
                fused.append(fuse_conv_bn_eval(mods[i], mods[i + 1]))
                i += 2
            else:
                fused.append(mods[i])
                i += 1
        self.body = nn.Sequential(*fused)
