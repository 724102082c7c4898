"""Denoiser checkpoints: atomic save, safe load (``weights_only=True``), clear errors.

A checkpoint is a dict of plain data and tensors::

    {"format": "foam_warp.denoise/1", "config": NetworkConfig.to_dict(), "model": state_dict,
     "optimizer": state_dict | None, "scheduler": state_dict | None, "step": int, "extra": dict}

``extra`` must be JSON-serialisable (training arguments, data summary, metrics). Every failure to
use a checkpoint (missing file, truncated or corrupt file, foreign content, a config of the wrong
types, weights that do not match the architecture, are not real floating-point numbers or are not
finite) raises CheckpointError(path, reason), which the CLIs print without a traceback, and is found
before the network is allocated: the architecture is laid out on torch's ``meta`` device first
(no memory), which is also how ``foam_warp.device`` sizes a network for the memory check. Torch's
warnings while a checkpoint is read or laid out are silenced: the one line is the error, if any.
"""
from __future__ import annotations

import contextlib
import dataclasses
import json
import math
import pickle
import re
import warnings
import zipfile
from pathlib import Path

import torch
from torch import nn
from torch.overrides import TorchFunctionMode

from ..io.atomic import atomic_write
from ..scene.errors import UserError
from .model import NetworkConfig, ResidualNet, build_model

FORMAT = "foam_warp.denoise/1"
DEFAULT_WEIGHTS = Path(__file__).resolve().parent / "weights" / "default.pt"
MAX_LEVELS = 13
"""Most U-Net levels: each halves the map, and 2^13 = 8192 is the largest map (fields.MAX_MAP_NODES)."""
MAX_LAYERS = 1024
"""Most convolutions of a network (the presets have at most 31): bounds the time taken to lay it out."""
WEIGHT_DTYPES = (torch.float16, torch.bfloat16, torch.float32, torch.float64)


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


def load_checkpoint(path, map_location="cpu", mmap: bool = False) -> dict:
    """Read and check a checkpoint written by save_checkpoint; raises CheckpointError.

    ``mmap``: map the tensors' data instead of reading it (for the config and the shapes alone;
    torch maps only zip archives, so any other file is read, and judged, as without it)."""
    path = resolve_checkpoint_path(path)
    if not path.exists():
        hint = " (the default weights are not installed)" if path == DEFAULT_WEIGHTS else ""
        raise CheckpointError(path, f"no such file{hint}")
    if not path.is_file():
        raise CheckpointError(path, "not a file")
    if path.stat().st_size == 0:
        raise CheckpointError(path, "empty file")
    try:
        with _quiet():
            ckpt = torch.load(path, map_location=map_location, weights_only=True, mmap=mmap and zipfile.is_zipfile(path))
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


@contextlib.contextmanager
def _quiet():
    """Silences torch's warnings (its own words on a file or an initialisation) while a checkpoint
    is read or a network laid out, so that a checkpoint's problem is reported in one line."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


_FIELD_TYPES = {"int": int, "float": float, "bool": bool, "str": str, "tuple[int, ...]": tuple}


def config_from_checkpoint(path, ckpt: dict) -> NetworkConfig:
    """The checkpoint's NetworkConfig, each field of its declared type and the network's depth
    bounded (MAX_LEVELS, MAX_LAYERS); raises CheckpointError."""
    raw = ckpt["config"]
    if not isinstance(raw, dict):
        raise CheckpointError(path, f"invalid network config: a {type(raw).__name__}, not a mapping")
    for field in dataclasses.fields(NetworkConfig):
        if field.name in raw:
            _check_field(path, field.name, _FIELD_TYPES.get(field.type), raw[field.name])
    try:
        config = NetworkConfig.from_dict(raw)
    except (ValueError, TypeError) as e:
        raise CheckpointError(path, f"invalid network config: {e}") from None
    layers = sum(config.convs) + sum(config.decoder_convs)
    if config.levels > MAX_LEVELS or layers > MAX_LAYERS:
        raise CheckpointError(path, f"invalid network config: {config.levels} levels and {layers} convolutions "
                                    f"(at most {MAX_LEVELS} levels, each halving the map, and {MAX_LAYERS} convolutions)")
    return config


def _check_field(path, name: str, kind: type | None, value) -> None:
    def fail(what):
        raise CheckpointError(path, f"invalid network config: {name} must be {what} (got {value!r:.60})")

    def count(v):
        return isinstance(v, int) and not isinstance(v, bool) and v >= 1

    if kind is bool and not isinstance(value, bool):
        fail("true or false")
    elif kind is str and not isinstance(value, str):
        fail("a string")
    elif kind is float and (isinstance(value, bool) or not isinstance(value, (int, float)) or not math.isfinite(value)):
        fail("a finite number")
    elif kind is int and not count(value):
        fail("an integer >= 1")
    elif kind is tuple:
        if name == "decoder_channels" and isinstance(value, int) and not isinstance(value, bool) and value >= 0:
            return   # one width for every level; 0: the encoder's widths (and unused by DnCNN)
        items = value
        if not isinstance(items, (list, tuple)) or not all(count(v) for v in items):
            fail("a list of integers >= 1")


class _SkipMetaInit(TorchFunctionMode):
    """Skips in-place initialisations (``normal_``, ``uniform_``, ``zero_``) of meta tensors: they
    set no values there, and torch's first one loads its meta kernels for seconds."""

    def __torch_function__(self, func, types, args=(), kwargs=None):
        name = getattr(func, "__name__", "")
        if name.endswith("_") and not name.endswith("__") and args and isinstance(args[0], torch.Tensor) \
                and args[0].is_meta:
            return args[0]
        return func(*args, **(kwargs or {}))


def layout(config: NetworkConfig) -> ResidualNet:
    """The network of ``config`` on torch's ``meta`` device: every shape, no memory."""
    with _quiet(), _SkipMetaInit(), torch.device("meta"):
        return build_model(config)


def weight_count(config: NetworkConfig) -> int:
    """Numbers in the network's weights and buffers (its state dict)."""
    return sum(t.numel() for t in layout(config).state_dict().values())


def network_of(path) -> tuple[Path, NetworkConfig]:
    """The resolved path and the NetworkConfig of a checkpoint, without reading its weights."""
    path = resolve_checkpoint_path(path)
    return path, config_from_checkpoint(path, load_checkpoint(path, mmap=True))


def check_state(path, model: nn.Module, state) -> None:
    """CheckpointError unless ``state`` holds exactly ``model``'s weights: the same names and shapes
    (an architecture mismatch), dense tensors of a real floating-point type where the model has
    floating-point ones, and finite values (NaN or Inf weights denoise to garbage, silently).
    ``model`` may be a :func:`layout`, so the check allocates nothing."""
    if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
        raise CheckpointError(path, "the 'model' entry must map weight names to tensors")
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
    for name, mine in own.items():
        theirs = state[name]
        if theirs.layout != torch.strided or theirs.device.type == "meta":
            raise CheckpointError(path, f"weight {name} is not a dense tensor with data ({theirs.layout}, "
                                        f"on {theirs.device.type})")
        if mine.is_floating_point() and theirs.dtype not in WEIGHT_DTYPES:
            raise CheckpointError(path, f"weight {name} is {theirs.dtype}, not a real floating-point tensor "
                                        "(float16, bfloat16, float32 or float64)")
        if mine.is_floating_point() and not bool(torch.isfinite(theirs).all()):
            raise CheckpointError(path, f"weight {name} holds non-finite values (NaN or Inf): the network would "
                                        "denoise every map to garbage; use another checkpoint")


def load_state(path, model: nn.Module, state: dict) -> None:
    """load_state_dict(strict) after :func:`check_state`, whose problems are CheckpointErrors."""
    check_state(path, model, state)
    _unwrap(model).load_state_dict(state, strict=True)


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
    check_state(path, layout(config), ckpt["model"])   # before the network is allocated
    with _quiet():
        model = build_model(config)
    model.load_state_dict(ckpt["model"], strict=True)
    return model.to(map_location).eval()
