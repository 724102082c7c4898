"""Residual CNN that denoises the screen-space projection maps (Kim & Kim 2022, Fig 8-10, Table 2).

The network maps the raw acceleration map D, depth map Z and coverage mask M of one frame to a
residual r in normalised units; the denoised maps are the input plus the residual (Eq 7's
residual learning), so an untrained network (zero last layer) is exactly the identity.

Architecture (``arch="unet"``, preset ``paper``), for an input of H x W nodes:

- encoder: five ConvNet stages (Fig 9: ConvNet 1-2, 2-2, 3-3, 4-3, 5-4 convolutions) of 5x5
  convolutions + ReLU with 64, 128, 256, 512, 512 channels, each stage ending in 2x2 max pooling,
  so the bottleneck sits at 1/32 resolution with 512 channels (Fig 9's 4x4x512 for a 128 patch);
- decoder (Fig 10, Table 2): per level a 2x2 stride-2 transposed convolution to 64 channels, a
  concatenation with the encoder stage's features before its pooling (Table 2's 8x8x(64+512)),
  then 4, 4, 4, 2, 2 5x5 convolutions of 64 channels (ConvNet r1-r5);
- head (ConvNet r7): one 5x5 convolution to the two residual channels (D, Z), zero-initialised.

Presets: ``paper`` (above, 51.6M parameters: 206 MB in float32, 103 MB in float16), ``compact``
(the paper's topology with encoder channels capped at 128: 7.5M parameters, 15 MB in float16),
``compact4`` and ``compact3`` (``compact``'s first 4 or 3 levels: the encoder down to 1/16 or
1/8; 5.2M and 3.4M parameters), ``compact_half`` (``compact`` on the half-resolution map, see
below: 3.6 times fewer operations), ``slim`` and ``slimmer`` (``compact`` with a 32-channel
full-resolution level, and ``slimmer`` 64 channels at half resolution), ``small`` (3 levels, 32
channels, 1.2M parameters) and ``fast`` (4 levels of 3x3 convolutions, 32 to 96 channels, 0.4M
parameters). The shipped weights are ``compact3`` (0.95 ms a 400x300 map on an H100 in the
loop, against ``compact``'s 1.21 ms; narrow.py makes the smaller presets' start from trained
``compact`` weights).

Half resolution (``unshuffle=2``, preset ``compact_half``): the paper's network takes a map of half
the size (below). Here the map is pixel-unshuffled instead of downsampled: each 2x2 block of
nodes becomes one node with 4 times the channels (3 -> 12, or 6 -> 24 when temporal), so nothing
is lost. The U-Net runs at half resolution, its head predicts the 2 x 4 residuals of each block,
and a pixel shuffle puts them back at full resolution (as FFDNet, Zhang et al. 2018, does). No
convolution runs at full resolution, which is where ``compact`` spends half its operations.
DnCNN presets: ``paper`` and ``compact`` are 17 layers of 64 channels, ``small`` 8 of 32.

Temporal input (``temporal=True``, issue 14): three more input channels carry the previous
frame's refined maps D*_{t-1}, Z*_{t-1} and their coverage (normalised like this frame's maps,
with this frame's depth statistics), so the network can keep what it refined a frame ago instead
of re-deciding every frame from the noise (less flicker). The camera is fixed per scene, so the
previous maps need no reprojection; on the first frame of a run, after a camera cut or a
``reset``, the previous-frame channels are all zero (uncovered), which the network is trained on.

Deviations from the paper: the paper feeds a half-size map and upsamples once more (ConvNet r6)
to the full map; here the network runs at the map's own resolution, so r6 is dropped. The head
predicts 2 channels (D, Z), not 3: the mask is an input only and is never changed. The first
convolution (the stem) always runs as precisely as float32, also under autocast or in a bf16
inference copy (there as fused.SplitStemReLU): depth noise is ~1e-3 of the normalised depth
range, below bf16's resolution. The shipped ``compact3`` has 3 of the paper's 5 levels: removing
the two coarsest (encoder stages at 1/8 and 1/16) left the validation loss as it was (issue 14).

Normalisation (the contract between training and inference, constants stored in the
checkpoint's config):

- covered nodes are M > 0.5; uncovered nodes enter the network as 0 in every channel;
- D is divided by a fixed scale ``d_scale`` (the training data's 99th percentile of covered D);
- Z is standardised per map over its covered nodes: (Z - mean) / max(std, z_eps);
- the network's output r is in units of the typical residual: D* = D + d_scale * res_scale_d * r_D
  and Z* = Z + std * res_scale_z * r_Z, where res_scale_* is the RMS of the training residual
  (target - input) in normalised units, so both channels weigh alike in the loss;
- D* is clamped at 0 (an acceleration magnitude); uncovered nodes stay uncovered: D* = 0, Z* = +inf.

Any map size works: the input is zero-padded on the right and bottom to a multiple of
unshuffle x 2^levels (zero is what an uncovered node looks like) and the output cropped back.
"""
from __future__ import annotations

import copy
import dataclasses
import math

import torch
import torch.nn.functional as F
from torch import nn

from .fused import fuse_for_cuda

ARCHS = ("unet", "dncnn")
PRESETS = ("paper", "compact", "compact4", "compact3", "compact_half", "slim", "slimmer", "small", "fast")

_PRESET_FIELDS = {
    ("unet", "paper"): dict(kernel=5, channels=(64, 128, 256, 512, 512), convs=(2, 2, 3, 3, 4),
                            decoder_channels=64, decoder_convs=(4, 4, 4, 2, 2)),
    ("unet", "compact"): dict(kernel=5, channels=(64, 128, 128, 128, 128), convs=(2, 2, 3, 3, 4),
                              decoder_channels=64, decoder_convs=(4, 4, 4, 2, 2)),
    ("unet", "compact_half"): dict(kernel=5, channels=(64, 128, 128, 128, 128), convs=(2, 2, 3, 3, 4),
                                   decoder_channels=64, decoder_convs=(4, 4, 4, 2, 2), unshuffle=2),
    ("unet", "compact4"): dict(kernel=5, channels=(64, 128, 128, 128), convs=(2, 2, 3, 3),
                               decoder_channels=64, decoder_convs=(4, 4, 2, 2)),
    ("unet", "compact3"): dict(kernel=5, channels=(64, 128, 128), convs=(2, 2, 3),
                               decoder_channels=64, decoder_convs=(4, 2, 2)),
    ("unet", "slim"): dict(kernel=5, channels=(32, 128, 128, 128, 128), convs=(2, 2, 3, 3, 4),
                           decoder_channels=(64, 64, 64, 64, 32), decoder_convs=(4, 4, 4, 2, 2)),
    ("unet", "slimmer"): dict(kernel=5, channels=(32, 64, 128, 128, 128), convs=(2, 2, 3, 3, 4),
                              decoder_channels=(64, 64, 64, 64, 32), decoder_convs=(4, 4, 4, 2, 2)),
    ("unet", "small"): dict(kernel=5, channels=(32, 64, 128), convs=(2, 2, 2),
                            decoder_channels=32, decoder_convs=(2, 2, 2)),
    ("unet", "fast"): dict(kernel=3, channels=(32, 48, 64, 96), convs=(2, 2, 2, 2),
                           decoder_channels=32, decoder_convs=(2, 2, 2, 2)),
    ("dncnn", "paper"): dict(kernel=3, channels=(64,), convs=(17,), decoder_channels=(), decoder_convs=()),
    ("dncnn", "compact"): dict(kernel=3, channels=(64,), convs=(17,), decoder_channels=(), decoder_convs=()),
    ("dncnn", "small"): dict(kernel=3, channels=(32,), convs=(8,), decoder_channels=(), decoder_convs=()),
}


@dataclasses.dataclass(frozen=True)
class NetworkConfig:
    """Architecture and normalisation of a denoiser network (stored in every checkpoint).

    arch: ``unet`` (the paper's network) or ``dncnn`` (Zhang et al. 2017, the baseline).
    preset: ``paper`` or ``small`` (the name the sizes came from; checked on resume).
    kernel: convolution size. For ``unet``: channels/convs per encoder stage, decoder_channels
    (widths; one int: the same for all) and decoder_convs per decoder level from the deepest up. For ``dncnn``: channels = (features,),
    convs = (total conv layers,); the decoder fields are unused ((), ()).
    d_scale: D normalisation (m/s). res_scale_d, res_scale_z: residual units (dimensionless).
    z_eps: floor of the per-map depth standard deviation.
    temporal: the previous frame's refined maps are three more inputs (module docstring).
    unshuffle (unet): the network runs on the map pixel-unshuffled by this factor (1: off; 2: the
    half-resolution map of ``compact_half``, module docstring).
    """

    arch: str = "unet"
    preset: str = "paper"
    kernel: int = 5
    channels: tuple[int, ...] = (64, 128, 256, 512, 512)
    convs: tuple[int, ...] = (2, 2, 3, 3, 4)
    decoder_channels: tuple[int, ...] = (64, 64, 64, 64, 64)
    decoder_convs: tuple[int, ...] = (4, 4, 4, 2, 2)
    d_scale: float = 1.0
    res_scale_d: float = 1.0
    res_scale_z: float = 1.0
    z_eps: float = 1e-6
    temporal: bool = False
    unshuffle: int = 1

    def __post_init__(self):
        if isinstance(self.decoder_channels, int) and not isinstance(self.decoder_channels, bool):
            # one width for every decoder level (the form of checkpoints before 2026-12-25)
            object.__setattr__(self, "decoder_channels", (self.decoder_channels,) * len(self.decoder_convs))
        if self.arch not in ARCHS:
            raise ValueError(f"unknown arch {self.arch!r} (expected one of {ARCHS})")
        if self.kernel < 1 or self.kernel % 2 == 0:
            raise ValueError(f"kernel must be odd and positive, got {self.kernel}")
        if not self.channels or len(self.channels) != len(self.convs) or min(self.convs) < 1:
            raise ValueError("channels and convs must be non-empty, of equal length, convs >= 1")
        if self.arch == "unet" and len(self.decoder_convs) != len(self.channels):
            raise ValueError("unet needs one decoder level per encoder stage")
        if len(self.decoder_channels) != len(self.decoder_convs) or min(self.decoder_channels, default=1) < 1:
            raise ValueError("decoder_channels needs one width >= 1 per decoder level (or one width for all)")
        if self.arch == "dncnn" and self.convs[0] < 2:
            raise ValueError("dncnn needs at least 2 layers")
        if not isinstance(self.temporal, bool):
            raise ValueError(f"temporal must be true or false, got {self.temporal!r}")
        if not isinstance(self.unshuffle, int) or isinstance(self.unshuffle, bool) or self.unshuffle < 1:
            raise ValueError(f"unshuffle must be an integer >= 1, got {self.unshuffle!r}")
        if self.arch == "dncnn" and self.unshuffle != 1:
            raise ValueError("dncnn runs at the map's resolution: unshuffle must be 1")
        for name in ("d_scale", "res_scale_d", "res_scale_z", "z_eps"):
            v = getattr(self, name)
            if not (math.isfinite(v) and v > 0):
                raise ValueError(f"{name} must be finite and > 0, got {v}")

    @property
    def in_channels(self) -> int:
        """D, Z, M of this frame, plus D*, Z*, M of the previous one when temporal."""
        return 6 if self.temporal else 3

    @property
    def levels(self) -> int:
        """Number of 2x poolings (the map is padded to a multiple of unshuffle * 2**levels)."""
        return len(self.channels) if self.arch == "unet" else 0

    def to_dict(self) -> dict:
        """Plain dict of Python scalars and lists (loadable with ``torch.load(weights_only=True)``)."""
        d = dataclasses.asdict(self)
        return {k: list(v) if isinstance(v, tuple) else v for k, v in d.items()}

    @classmethod
    def from_dict(cls, d: dict) -> "NetworkConfig":
        """Inverse of to_dict; raises ValueError on unknown keys or bad values."""
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = set(d) - names
        if unknown:
            raise ValueError(f"unknown network config keys {sorted(unknown)}")
        kw = {k: tuple(v) if isinstance(v, list) else v for k, v in d.items()}
        return cls(**kw)

    def replace(self, **kw) -> "NetworkConfig":
        return dataclasses.replace(self, **kw)


def network_config(arch: str = "unet", preset: str = "paper", **kw) -> NetworkConfig:
    """The NetworkConfig of a named preset; ``kw`` overrides fields (e.g. the normalisation)."""
    if (arch, preset) not in _PRESET_FIELDS:
        raise ValueError(f"unknown arch/preset {arch}/{preset} (archs {ARCHS}, presets {PRESETS})")
    return NetworkConfig(arch=arch, preset=preset, **{**_PRESET_FIELDS[(arch, preset)], **kw})


def _conv(cin: int, cout: int, k: int, bias: bool = True) -> nn.Conv2d:
    conv = nn.Conv2d(cin, cout, k, padding=k // 2, bias=bias)
    nn.init.kaiming_normal_(conv.weight, nonlinearity="relu")
    if bias:
        nn.init.zeros_(conv.bias)
    return conv


def _zero_conv(cin: int, cout: int, k: int) -> nn.Conv2d:
    conv = nn.Conv2d(cin, cout, k, padding=k // 2)
    nn.init.zeros_(conv.weight)
    nn.init.zeros_(conv.bias)
    return conv


class ResidualNet(nn.Module):
    """Base of both architectures: an fp32 stem, a body in any dtype, a zero-initialised head.

    forward(x) takes normalised maps (B, C, H, W) = (D, Z, M[, D*_prev, Z*_prev, M_prev]) and returns the residual
    (B, 2, H, W) in float32, in residual units (see the module docstring).
    """

    config: NetworkConfig
    stem: nn.Conv2d
    head: nn.Conv2d
    memory_format = torch.contiguous_format

    def _run_stem(self, x: torch.Tensor) -> torch.Tensor:
        fused = self._modules.get("fused_stem")  # relu(stem(x)) of a CUDA inference copy (fused.SplitStemReLU)
        if fused is not None:
            return fused(x.contiguous(memory_format=self.memory_format))
        with torch.autocast(x.device.type, enabled=False):
            h = F.relu(self.stem(x.to(self.stem.weight.dtype).contiguous(memory_format=self.memory_format)))
        return h.to(self.head.weight.dtype)


class ResidualUNet(ResidualNet):
    """The paper's denoising network (Fig 8-10, Table 2); see the module docstring."""

    def __init__(self, config: NetworkConfig):
        super().__init__()
        if config.arch != "unet":
            raise ValueError(f"ResidualUNet needs arch 'unet', got {config.arch!r}")
        self.config = config
        k, ch = config.kernel, config.channels
        s = config.unshuffle
        self.stem = _conv(config.in_channels * s * s, ch[0], k)
        self.encoder = nn.ModuleList()
        for i, (c, n) in enumerate(zip(ch, config.convs)):
            cin = ch[0] if i == 0 else ch[i - 1]
            layers: list[nn.Module] = []
            for j in range(n - 1 if i == 0 else n):  # the stem is stage 1's first convolution
                layers += [_conv(cin if j == 0 else c, c, k), nn.ReLU(inplace=True)]
            self.encoder.append(nn.Sequential(*layers))
        self.pool = nn.MaxPool2d(2)
        self.up = nn.ModuleList()
        self.decoder = nn.ModuleList()
        cin = ch[-1]
        for level, n, dc in zip(reversed(range(len(ch))), config.decoder_convs, config.decoder_channels):
            self.up.append(nn.ConvTranspose2d(cin, dc, 2, stride=2))
            layers = [_conv(dc + ch[level], dc, k), nn.ReLU(inplace=True)]
            for _ in range(n - 1):
                layers += [_conv(dc, dc, k), nn.ReLU(inplace=True)]
            self.decoder.append(nn.Sequential(*layers))
            cin = dc
        self.head = _zero_conv(cin, 2 * s * s, k)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        height, width = x.shape[-2:]
        s = self.config.unshuffle
        m = s * 2 ** self.config.levels
        if height % m or width % m:  # MapDenoiser's input comes padded already (map_io.py)
            x = F.pad(x, (0, (-width) % m, 0, (-height) % m))
        if s > 1:
            x = F.pixel_unshuffle(x, s)
        h = self._run_stem(x)
        skips = []
        for stage in self.encoder:
            h = stage(h)
            skips.append(h)
            h = self.pool(h)
        for up, decode, skip in zip(self.up, self.decoder, reversed(skips)):
            h = decode(torch.cat([up(h), skip], dim=1))
        r = self.head(h)
        if s > 1:
            r = F.pixel_shuffle(r, s)
        return r[..., :height, :width].float()


def build_model(config: NetworkConfig) -> ResidualNet:
    """A freshly initialised network of the given config (zero last layer: the identity)."""
    if config.arch == "dncnn":
        from .dncnn import DnCNN

        return DnCNN(config)
    return ResidualUNet(config)


def temporal_state(config: NetworkConfig, state: dict) -> tuple[NetworkConfig, dict]:
    """A non-temporal network's config and weights as a temporal network's that computes the same:
    the stem's weights for the previous frame's three input channels are zero (fine-tuning then
    teaches the network to use them). Both architectures read their input through ``stem``; the
    previous frame's channels come after this frame's, also pixel-unshuffled (channel c of the
    map becomes channels c*s*s .. (c+1)*s*s - 1), so the stem gains as many input channels as it has."""
    w = state["stem.weight"]
    return dataclasses.replace(config, temporal=True), {**state, "stem.weight": torch.cat([w, torch.zeros_like(w)], dim=1)}


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())


def prepare_inference(model: ResidualNet, device, dtype: torch.dtype = torch.float32,
                      channels_last: bool = False, fuse: bool = True) -> ResidualNet:
    """An eval-mode copy of ``model`` on ``device`` with its body in ``dtype`` (stem as precise as fp32).

    Batch norms (DnCNN) are folded into their convolutions first, so a bf16 copy has no bf16
    batch-norm statistics. On CUDA (and ``fuse``) the copy's convolution + ReLU pairs and 2x2
    poolings are rewritten into fewer kernels (``fused.py``); a copy for torch.compile is left
    unfused (``fuse=False``), which fuses them its own way.
    """
    m = copy.deepcopy(model).eval()
    if hasattr(m, "fuse_batchnorm"):
        m.fuse_batchnorm()
    m.to(device=device, dtype=dtype)
    m.stem.float()
    if channels_last:
        m.to(memory_format=torch.channels_last)
        m.memory_format = torch.channels_last
    for p in m.parameters():
        p.requires_grad_(False)
    if fuse and torch.device(device).type == "cuda":
        fuse_for_cuda(m)
    return m


@dataclasses.dataclass
class NormalizedMaps:
    """Network input of a batch of maps and what is needed to undo the normalisation.

    x: (B, C, H, W) normalised D, Z, M (and the previous frame's, when temporal); covered: (B, H, W)
    bool; z_mean, z_std: (B, 1, 1).
    """

    x: torch.Tensor
    covered: torch.Tensor
    z_mean: torch.Tensor
    z_std: torch.Tensor


def z_statistics(Z: torch.Tensor, covered: torch.Tensor, eps: float) -> tuple[torch.Tensor, torch.Tensor]:
    """Mean and standard deviation (floored at eps) of Z over covered nodes, per map: (B, 1, 1)."""
    n = covered.sum(dim=(-2, -1), keepdim=True).clamp_min(1).to(torch.float32)
    mean = torch.where(covered, Z, 0.0).sum(dim=(-2, -1), keepdim=True) / n
    var = torch.where(covered, (Z - mean) ** 2, 0.0).sum(dim=(-2, -1), keepdim=True) / n
    return mean, var.sqrt().clamp_min(eps)


def normalize_maps(config: NetworkConfig, D: torch.Tensor, Z: torch.Tensor, M: torch.Tensor,
                   z_stats: tuple[torch.Tensor, torch.Tensor] | None = None, prev=None) -> NormalizedMaps:
    """Normalised network input of maps D, Z, M of shape (B, H, W) (float32).

    z_stats: per-map (mean, std) of shape (B, 1, 1) to use instead of this map's own, e.g. the
    full frame's statistics for a training patch.
    prev (temporal networks): (D*_prev, Z*_prev, valid) of the previous frame, maps of shape
    (B, H, W) (Z*_prev = +inf where uncovered) and valid of shape (B, 1, 1), 0 where there is no
    previous frame (first frame, cut); None: no previous frame for any map.
    """
    covered = M > 0.5
    z_mean, z_std = z_stats if z_stats is not None else z_statistics(Z, covered, config.z_eps)
    xd = torch.where(covered, D / config.d_scale, 0.0)
    xz = torch.where(covered, (Z - z_mean) / z_std, 0.0)
    channels = [xd, xz, covered.to(torch.float32)]
    if config.temporal:
        if prev is None:
            channels += [torch.zeros_like(xd)] * 3
        else:
            pd, pz, valid = prev
            had = torch.isfinite(pz) & (valid > 0.5)
            channels += [torch.where(had, pd / config.d_scale, 0.0),
                         torch.where(had, (pz - z_mean) / z_std, 0.0), had.to(torch.float32)]
    x = torch.stack(channels, dim=1)
    return NormalizedMaps(x, covered, z_mean, z_std)


def residual_target(config: NetworkConfig, norm: NormalizedMaps, D, Z, target_D, target_Z) -> torch.Tensor:
    """(target - input) in residual units, (B, 2, H, W); 0 on uncovered nodes."""
    rd = (target_D - D) / (config.d_scale * config.res_scale_d)
    rz = (target_Z - Z) / (norm.z_std * config.res_scale_z)
    return torch.stack([torch.where(norm.covered, rd, 0.0), torch.where(norm.covered, rz, 0.0)], dim=1)


def apply_residual(config: NetworkConfig, norm: NormalizedMaps, D, Z, r: torch.Tensor):
    """Denoised maps (D*, Z*) of shape (B, H, W) from the input maps and the residual r."""
    d = (D + (config.d_scale * config.res_scale_d) * r[:, 0]).clamp_min(0.0)
    z = Z + (norm.z_std * config.res_scale_z) * r[:, 1]
    return torch.where(norm.covered, d, 0.0), torch.where(norm.covered, z, math.inf)


def residual_loss(r_pred: torch.Tensor, r_true: torch.Tensor, covered: torch.Tensor) -> torch.Tensor:
    """Eq 7 as a mean: squared residual error averaged over covered nodes and both channels."""
    w = covered.unsqueeze(1).to(r_pred.dtype)
    return ((r_pred - r_true) ** 2 * w).sum() / (2.0 * w.sum()).clamp_min(1.0)
