"""Denoiser checkpoints: atomic save, safe load (``weights_only=True``), clear errors.

A checkpoint is a dict of plain data and tensors::

    {"format": "foam_warp.denoise/1", "config": NetworkConfig.to_dict(), "model": state_dict,
     "optimizer": state_dict | None, "scheduler": state_dict | None, "step": int, "extra": dict}

``extra`` must be JSON-serialisable (training arguments, data summary, metrics). Every failure to
use a checkpoint (missing file, truncated or corrupt file, foreign content, architecture that does
not match) raises CheckpointError(path, reason), which the CLIs print without a traceback.
"""
from __future__ import annotations

import json
import pickle
import re
import zipfile
from pathlib import Path

import torch
from torch import nn

from ..io.atomic import atomic_write
from ..scene.errors import UserError
from .model import NetworkConfig, ResidualNet, build_model

FORMAT = "foam_warp.denoise/1"
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "default.pt"


class CheckpointError(UserError):
    """A denoiser checkpoint that cannot be used: ``path`` and a one-line ``reason``.

    A UserError, so the command line reports it as ``error: <path>: <reason>`` (exit code 2).
    """

    def __init__(self, path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


def resolve_checkpoint_path(checkpoint) -> Path:
    """``"default"`` -> the weights shipped with the package; anything else -> Path(checkpoint)."""
    if str(checkpoint) == "default":
        return DEFAULT_WEIGHTS
    return Path(checkpoint).expanduser()


def _unwrap(model: nn.Module) -> nn.Module:
    return model.module if hasattr(model, "module") else model


def save_checkpoint(path, model: nn.Module, config: NetworkConfig | dict, optimizer=None, step: int = 0,
                    extra: dict | None = None, scheduler=None, half: bool = False) -> Path:
    """Write a checkpoint atomically (temporary file in the same folder, fsync, rename).

    model may be wrapped in DistributedDataParallel. half=True stores floating-point weights as
    float16 (for shipping; they load back into float32 models).
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    cfg = config.to_dict() if isinstance(config, NetworkConfig) else dict(config)
    state = _unwrap(model).state_dict()
    if half:
        state = {k: v.half() if v.is_floating_point() else v for k, v in state.items()}
    state = {k: v.detach().cpu() for k, v in state.items()}
    payload = {
        "format": FORMAT,
        "config": cfg,
        "model": state,
        "optimizer": optimizer.state_dict() if optimizer is not None else None,
        "scheduler": scheduler.state_dict() if scheduler is not None else None,
        "step": int(step),
        "extra": json.loads(json.dumps(extra or {})),
    }
    with atomic_write(path, "wb") as f:
        torch.save(payload, f)
    return path


def load_checkpoint(path, map_location="cpu") -> dict:
    """Read and check a checkpoint written by save_checkpoint; raises CheckpointError."""
    path = resolve_checkpoint_path(path)
    if not path.exists():
        hint = " (the default weights are not installed)" if path == DEFAULT_WEIGHTS else ""
        raise CheckpointError(path, f"no such file{hint}")
    if not path.is_file():
        raise CheckpointError(path, "not a file")
    if path.stat().st_size == 0:
        raise CheckpointError(path, "empty file")
    try:
        ckpt = torch.load(path, map_location=map_location, weights_only=True)
    except pickle.UnpicklingError as e:
        found = re.search(r"GLOBAL ([\w.]+)", str(e))  # torch names the global it refused to import
        if found:
            what = found.group(1)
            raise CheckpointError(path, f"blocked: the file asks to unpickle {what}, which "
                                        "torch.load(weights_only=True) refuses (a checkpoint holds tensors and plain "
                                        "data only; re-save it with save_checkpoint)") from None
        raise CheckpointError(path, "corrupt checkpoint (not a torch.save archive)") from None
    except (RuntimeError, EOFError, ValueError, OSError, zipfile.BadZipFile, KeyError, AttributeError,
            TypeError, IndexError) as e:
        first = str(e).strip().splitlines()[0] if str(e).strip() else type(e).__name__
        raise CheckpointError(path, f"truncated or corrupt checkpoint ({first})") from None
    if not isinstance(ckpt, dict) or "model" not in ckpt or "config" not in ckpt:
        raise CheckpointError(path, "not a foam_warp denoiser checkpoint (no 'model' and 'config' entries)")
    if ckpt.get("format") != FORMAT:
        raise CheckpointError(path, f"unsupported checkpoint format {ckpt.get('format')!r} (expected {FORMAT!r})")
    return ckpt


def config_from_checkpoint(path, ckpt: dict) -> NetworkConfig:
    try:
        return NetworkConfig.from_dict(ckpt["config"])
    except (ValueError, TypeError) as e:
        raise CheckpointError(path, f"invalid network config: {e}") from None


def load_state(path, model: nn.Module, state: dict) -> None:
    """load_state_dict(strict) with mismatches reported as CheckpointError (architecture mismatch)."""
    target = _unwrap(model)
    own = target.state_dict()
    missing = [k for k in own if k not in state]
    unexpected = [k for k in state if k not in own]
    shapes = [f"{k} {tuple(state[k].shape)} vs {tuple(own[k].shape)}"
              for k in own if k in state and tuple(state[k].shape) != tuple(own[k].shape)]
    if missing or unexpected or shapes:
        parts = []
        if missing:
            parts.append(f"{len(missing)} missing weights (e.g. {missing[0]})")
        if unexpected:
            parts.append(f"{len(unexpected)} unexpected weights (e.g. {unexpected[0]})")
        if shapes:
            parts.append(f"{len(shapes)} of other shape (e.g. {shapes[0]})")
        raise CheckpointError(path, "architecture mismatch: " + "; ".join(parts))
    target.load_state_dict(state, strict=True)


def check_architecture(path, config: NetworkConfig, arch: str | None = None, preset: str | None = None) -> None:
    """CheckpointError unless the checkpoint's arch/preset are the expected ones (None: any)."""
    if (arch is not None and config.arch != arch) or (preset is not None and config.preset != preset):
        raise CheckpointError(path, f"architecture mismatch: checkpoint holds {config.arch}/{config.preset}, "
                                    f"expected {arch or config.arch}/{preset or config.preset}")


def build_model_from_checkpoint(path, map_location="cpu", arch: str | None = None,
                                preset: str | None = None) -> ResidualNet:
    """The network stored in a checkpoint, weights loaded, in eval mode on ``map_location``."""
    path = resolve_checkpoint_path(path)
    ckpt = load_checkpoint(path, map_location="cpu")
    config = config_from_checkpoint(path, ckpt)
    check_architecture(path, config, arch, preset)
    model = build_model(config)
    load_state(path, model, ckpt["model"])
    return model.to(map_location).eval()
