"""The network denoiser in the simulation loop (stage 6 of docs/design.md#stages).

MapDenoiser reads the raw maps D, Z, M of a MapState and writes D*, Z* into its accel_f and
depth_f arrays. Warp kernels (``map_io.py``) normalise the maps straight into the network's
padded input tensor and de-normalise its residual straight into D*, Z* (and a temporal
network's state): six Warp launches around the network where torch needed about forty
(2026-12-25, H100: 0.024 ms against 0.127 ms). Warp and torch share the memory (zero-copy on
the simulation's device) and run on Warp's current stream, so no copy and no host
synchronisation sits between projection, denoising and curvature. ``denoise_arrays`` is the
same computation in torch on batches of tensors (training, evaluation, the reference of the
tests).

On CUDA the fast path is: a copy of the network with its body in bf16 (stem as precise as fp32,
see model.py and fused.py), channels-last memory, cuDNN autotuning, and the whole call (Warp's
kernels and the network) captured once in a torch CUDA graph and replayed afterwards. The first
call on a given MapState captures (it synchronises the device once); if capture fails the
denoiser warns and runs eagerly. The inference copy's convolution + ReLU pairs run as one cuDNN
kernel each, and its poolings as strided maxima (``fused.py``). On CPU it runs eagerly in float32.
``compile_mode="default"`` (or another ``torch.compile`` mode) compiles the unfused network
instead, fusing its element-wise work (the ReLUs, padding, concatenations) into few kernels; the
first call then takes the compilation's seconds to minutes, and if compiling fails the denoiser
warns and runs the network uncompiled.

A temporal network (``config.temporal``) also reads the previous frame's D*, Z* and writes this
frame's into its ``TemporalState`` (Warp arrays, so a simulation checkpoint saves them and a
resumed run continues exactly). ``reset()`` forgets the previous frame (a camera cut); a call
with another camera than the last resets by itself.
"""
from __future__ import annotations

import dataclasses
import os
import warnings
from typing import Any

import torch
from torch import nn

from .checkpoint import build_model_from_checkpoint
from .model import ResidualNet, apply_residual, normalize_maps, prepare_inference

_PRECISIONS = {"fp32": torch.float32, "bf16": torch.bfloat16, "fp16": torch.float16}


def denoise_arrays(model: ResidualNet, D: torch.Tensor, Z: torch.Tensor, M: torch.Tensor,
                   z_stats=None, prev=None) -> tuple[torch.Tensor, torch.Tensor]:
    """Denoised (D*, Z*) of maps of shape (H, W) or (B, H, W), float32, on the model's device.

    Uses the normalisation constants of ``model.config``; no gradient bookkeeping is switched
    off here (wrap in torch.no_grad() for inference). prev: the previous frame's (D*, Z*, valid)
    for a temporal network (``model.normalize_maps``), maps shaped like D, valid a scalar tensor
    per map; None: no previous frame.
    """
    squeeze = D.dim() == 2
    if squeeze:
        D, Z, M = D.unsqueeze(0), Z.unsqueeze(0), M.unsqueeze(0)
        if prev is not None:
            prev = (prev[0].unsqueeze(0), prev[1].unsqueeze(0), prev[2].reshape(1, 1, 1))
    D, Z, M = D.float(), Z.float(), M.float()
    norm = normalize_maps(model.config, D, Z, M, z_stats, prev)
    r = model(norm.x)
    Ds, Zs = apply_residual(model.config, norm, D, Z, r)
    if squeeze:
        return Ds[0], Zs[0]
    return Ds, Zs


@dataclasses.dataclass
class TemporalState:
    """What a temporal network keeps between frames: the last refined maps, shape (Ny, Nx)."""

    prev_D: Any  # wp.array: D* of the previous frame
    prev_Z: Any  # wp.array: Z* of the previous frame (+inf where uncovered)
    valid: Any   # wp.array (1,) float32: 1 once a frame was denoised since the last reset

    @classmethod
    def zeros(cls, shape, device) -> "TemporalState":
        import warp as wp

        return cls(wp.zeros(shape, dtype=float, device=device), wp.full(shape, float("inf"), dtype=float, device=device),
                   wp.zeros(1, dtype=float, device=device))


class MapDenoiser:
    """Network denoiser of a MapState (interfaces.md).

    checkpoint: "default" (the shipped weights), a checkpoint path, or a ResidualNet instance.
    device: Warp device (or its name) of the maps. precision: "auto" (bf16 on CUDA, fp32 on CPU),
    "bf16", "fp16" or "fp32". graph: capture the call in a CUDA graph on CUDA. shape: the maps'
    (Ny, Nx), so a temporal network's state exists before the first call (a checkpoint restores
    into it); default: allocated at the first call. compile_mode: a ``torch.compile`` mode for the
    network ("default", "max-autotune-no-cudagraphs", ...; the CUDA graph is this class's), None: eager.
    Raises CheckpointError(path, reason) for a missing, corrupt or mismatched checkpoint.
    """

    def __init__(self, checkpoint="default", device="cpu", precision: str = "auto", graph: bool = True,
                 shape: tuple[int, int] | None = None, compile_mode: str | None = None):
        import warp as wp

        self.device = wp.get_device(device)
        self.torch_device = torch.device(wp.device_to_torch(self.device))
        is_cuda = self.torch_device.type == "cuda"
        if precision == "auto":
            precision = "bf16" if is_cuda else "fp32"
        if precision not in _PRECISIONS:
            raise ValueError(f"precision must be one of auto, {', '.join(_PRECISIONS)}; got {precision!r}")
        self.precision = precision
        if isinstance(checkpoint, nn.Module):
            model = checkpoint
            self.checkpoint = None
        else:
            model = build_model_from_checkpoint(checkpoint, map_location="cpu")
            self.checkpoint = str(checkpoint)
        self.config = model.config
        if is_cuda:
            torch.backends.cudnn.benchmark = True
        self.model = prepare_inference(model, self.torch_device, _PRECISIONS[precision], channels_last=is_cuda,
                                       fuse=compile_mode is None)
        self.compiled = compile_mode is not None
        """Whether the network runs compiled (False after a failed compilation)."""
        self._compile_checked = False
        if self.compiled:
            self.model = torch.compile(self.model, mode=compile_mode, dynamic=False)
        self.use_graph = graph and is_cuda and os.environ.get("FOAM_WARP_DENOISE_GRAPH", "1") != "0"
        self._graph = None
        self._graph_key = None
        self.temporal: TemporalState | None = None
        """The previous frame's maps of a temporal network (None otherwise, or before the first call)."""
        if self.config.temporal and shape is not None:
            self.temporal = TemporalState.zeros(tuple(shape), self.device)
        self._camera_key = None
        self._io = None  # map_io.MapIO: the network's input and output kernels for the maps' shape

    def reset(self) -> None:
        """Forget the previous frame (a camera cut): the next call denoises as on a first frame."""
        if self.temporal is not None:
            self.temporal.valid.zero_()

    def _state(self, shape):
        """A temporal network's state (prev_D, prev_Z, valid) for maps of ``shape``, else None."""
        if not self.config.temporal:
            return None
        if self.temporal is None or tuple(self.temporal.prev_D.shape) != tuple(shape):
            self.temporal = TemporalState.zeros(tuple(shape), self.device)
        t = self.temporal
        return t.prev_D, t.prev_Z, t.valid

    def _check_camera(self, camera) -> None:
        if camera is None:
            return
        key = tuple(float(v) for v in camera.P.ravel())
        if self._camera_key is not None and key != self._camera_key:
            self.reset()
        self._camera_key = key

    def _arrays(self, maps):
        arrays = (maps.accel, maps.depth, maps.mask, maps.accel_f, maps.depth_f)
        for a in arrays:
            if a.device != self.device:
                raise ValueError(f"maps live on {a.device}, the denoiser on {self.device}")
            if a.shape != arrays[0].shape:
                raise ValueError(f"map shapes differ: {[x.shape for x in arrays]}")
        if self._io is None or self._io.shape != tuple(arrays[0].shape):
            from .map_io import MapIO  # imports Warp's kernels (denoise_arrays alone needs no Warp)

            self._io = MapIO(self.config, arrays[0].shape, self.device)
        return arrays

    def _network(self, x):
        if not self.compiled or self._compile_checked:
            return self.model(x)
        try:  # the first call compiles; the state is only written after the network returns
            r = self.model(x)
        except Exception as e:  # compiling is an optimisation: any failure falls back to the eager network
            warnings.warn(f"MapDenoiser: torch.compile failed ({type(e).__name__}: {str(e)[:300]}); running uncompiled",
                          RuntimeWarning, stacklevel=4)
            self.model, self.compiled = self.model._orig_mod, False
            r = self.model(x)
        self._compile_checked = True
        return r

    def _run(self, arrays, prev) -> None:
        D, Z, M, out_D, out_Z = arrays
        with torch.no_grad():
            r = self._network(self._io.prepare(D, Z, M, prev))
            self._io.finish(r, out_D, out_Z, prev)

    def _torch_stream(self):
        import warp as wp

        return wp.stream_to_torch(wp.get_stream(self.device))

    def _key(self, arrays, prev):
        return tuple((a.ptr, tuple(a.shape)) for a in arrays + (prev or ())) + (self._io.x.data_ptr(),)

    def _capture(self, arrays, prev) -> None:
        """Warm up on a side stream, then capture one call into a CUDA graph (or give up). Warp's
        kernels (MapIO) launch on the same side stream, so the graph holds them too."""
        import warp as wp

        self._graph, self._graph_key = None, None
        main = self._torch_stream()
        side = torch.cuda.Stream(self.torch_device)
        side.wait_stream(main)
        state = [wp.to_torch(a, requires_grad=False) for a in prev or ()]
        with wp.ScopedStream(wp.stream_from_torch(side)), torch.cuda.stream(side):
            kept = [v.clone() for v in state]  # the warm-up calls must not advance the state
            for _ in range(3):
                self._run(arrays, prev)
            for v, k in zip(state, kept):
                v.copy_(k)
            graph = torch.cuda.CUDAGraph()
            try:
                # thread-local: the writer thread may query CUDA events while this thread captures
                with torch.cuda.graph(graph, stream=side, capture_error_mode="thread_local"):
                    self._run(arrays, prev)
            except Exception as e:  # capture is an optimisation: any failure falls back to eager
                warnings.warn(f"MapDenoiser: CUDA graph capture failed ({type(e).__name__}: {e}); running eagerly",
                              RuntimeWarning, stacklevel=3)
                self.use_graph = False
                torch.cuda.synchronize(self.torch_device)
                return
        main.wait_stream(side)
        self._graph = graph
        self._graph_key = self._key(arrays, prev)

    def __call__(self, maps, camera=None) -> None:
        """Denoise maps.accel/depth/mask into maps.accel_f/depth_f (in place, on the maps' device).

        camera: the maps' camera (``screen.camera.Camera``); a camera other than the last call's
        is a cut (``reset``). None: no check."""
        self._check_camera(camera)
        arrays = self._arrays(maps)
        prev = self._state(arrays[0].shape)
        if self.torch_device.type != "cuda":
            self._run(arrays, prev)
            return
        if self.use_graph and self._graph_key != self._key(arrays, prev):
            self._capture(arrays, prev)
        with torch.cuda.stream(self._torch_stream()):
            if self._graph is not None:
                self._graph.replay()
            else:
                self._run(arrays, prev)
