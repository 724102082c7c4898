"""The network denoiser's input and output for one map size, as Warp kernels on preallocated arrays.

``MapIO(config, shape, device)`` does for maps of ``shape`` (H, W) what ``model.normalize_maps``
and ``model.apply_residual`` do (``kernels/denoise_io.py``): ``prepare`` in five launches,
``finish`` in one, on the current Warp stream of ``device``, without allocation or host
synchronisation, so both can sit inside a CUDA graph capture with the network:

    io = MapIO(config, (H, W), device)
    io.prepare(D, Z, M, prev)          # depth statistics, then io.x: the network's input
    r = network(io.x)                  # (1, 2, Hp, Wp), or cropped to (H, W); any strides
    io.finish(r, out_D, out_Z, prev)   # D*, Z*; a temporal network's state takes them too

``x`` is a zero-padded (1, C, Hp, Wp) float32 channels-last torch tensor on the torch device of
``device``, (Hp, Wp) = (H, W) rounded up to a multiple of unshuffle x 2^levels, so the network's
own padding adds nothing. ``prev`` is a temporal network's state (prev_D, prev_Z, valid) as Warp
arrays (``infer.TemporalState``): ``prepare`` reads it, ``finish`` overwrites it with this frame's
maps and valid = 1, so both must see the same state in that order; None: no previous frame (the
previous-frame channels are 0) and no state to write.

In a torch CUDA graph capture, Warp's current stream must be the capturing one (enter
``wp.ScopedStream(wp.stream_from_torch(stream))`` before the capture begins: entering it syncs the
two streams), and the kernels must be loaded before it (any eager call, e.g. the warm-up: the
first launch compiles and loads the module). The graph keeps the arrays of the captured call.
"""
from __future__ import annotations

import torch

from ..kernels import denoise_io
from .model import NetworkConfig


class MapIO:
    """Normalisation and residual of the network ``config`` for maps of ``shape`` (module docstring).

    Attributes: ``x`` (the network's input, torch), ``stats`` (Warp (2,) float32: this frame's
    depth mean and standard deviation after ``prepare``), ``shape``, ``padded_shape``.
    """

    def __init__(self, config: NetworkConfig, shape: tuple[int, int], device):
        import warp as wp

        self.config = config
        self.device = wp.get_device(device)
        h, w = (int(s) for s in shape)
        m = config.unshuffle * 2 ** config.levels
        self.shape = (h, w)
        self.padded_shape = (h + (-h) % m, w + (-w) % m)
        self.x = torch.zeros((1, config.in_channels, *self.padded_shape), dtype=torch.float32,
                             device=wp.device_to_torch(self.device)).contiguous(memory_format=torch.channels_last)
        self._x = wp.from_torch(self.x.permute(0, 2, 3, 1)[0])  # (Hp, Wp, C), the same memory
        self.stats = wp.zeros(2, dtype=float, device=self.device)
        self._partials = wp.zeros(denoise_io.partials_shape(self.shape, self.device), dtype=wp.float64,
                                  device=self.device)
        self._inputs = None  # the maps of the last prepare, which finish de-normalises

    def _check(self, *arrays) -> None:
        for a in arrays:
            if a is not None and tuple(a.shape) != self.shape:
                raise ValueError(f"map of shape {tuple(a.shape)}, MapIO made for {self.shape}")

    def prepare(self, D, Z, M, prev=None) -> torch.Tensor:
        """Depth statistics of Z over M > 0.5 into ``stats`` and the network input into ``x``
        (returned). D, Z, M: Warp float32 (H, W) maps; prev: (prev_D, prev_Z, valid) or None."""
        self._check(D, Z, M, *(prev[:2] if prev is not None else ()))
        c = self.config
        self._inputs = (D, Z, M)
        denoise_io.depth_statistics(Z, M, c.z_eps, self._partials, self.stats)
        denoise_io.network_input(D, Z, M, prev if c.temporal else None, self.stats, c.d_scale, self._x)
        return self.x

    def finish(self, r, out_D, out_Z, prev=None) -> None:
        """Denoised maps into out_D, out_Z (Warp (H, W)) from the residual r of the maps of the last
        ``prepare``: (2, H', W') or (1, 2, H', W') with H' >= H and W' >= W, a Warp array or a torch
        tensor (any strides, e.g. a cropped channels-last view). prev: as in ``prepare`` (the same
        arrays), which takes D*, Z* and valid = 1."""
        import warp as wp

        if isinstance(r, torch.Tensor):
            r = wp.from_torch(r)
        if r.ndim == 4 and r.shape[0] == 1:
            r = r[0]
        if r.ndim != 3 or r.shape[0] != 2 or r.shape[1] < self.shape[0] or r.shape[2] < self.shape[1]:
            h, w = self.shape
            raise ValueError(f"residual of shape {tuple(r.shape)}, expected (2, >= {h}, >= {w})")
        self._check(out_D, out_Z, *(prev[:2] if prev is not None else ()))
        if self._inputs is None:
            raise RuntimeError("MapIO.finish before prepare")
        c = self.config
        D, Z, M = self._inputs
        denoise_io.apply_residual(D, Z, M, r, self.stats, c.d_scale * c.res_scale_d, c.res_scale_z, out_D, out_Z,
                                  prev if c.temporal else None)
