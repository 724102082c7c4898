"""Evaluate map denoisers in the simulation loop on held-out scene runs (issues 5 and 14).

    python -m training.evaluate --scenes a.yaml ... [--checkpoint CKPT] [--dncnn CKPT] --out REPORT_DIR
        [--methods none binomial adaptive dncnn network] [--variant NAME=CKPT]... [--frames F]
        [--device D] [--repeats N] [--set KEY=VALUE]...

The held-out scenes are training/heldout/*.yaml (never training data, unlike scenes/*.yaml).
``--variant NAME=CKPT`` (repeatable) adds a network method ``network_NAME`` running that
checkpoint, evaluated like ``network`` (NAME: letters, digits and _).

Per scene and method the scene is simulated with ``denoiser.kind`` set to the method (dncnn,
network and network_NAME: ``kind = network`` with ``denoiser.checkpoint`` set to the checkpoint),
each run in a fresh Simulation (so a stateful denoiser starts from nothing), and per frame:

- map error of D* and Z* against the adaptive target (Eq 6 applied to the same raw maps, the
  training target) over covered nodes: MSE and PSNR = 10 log10(peak^2 / MSE), with peak the
  target's range (max - min) over the covered nodes of that frame;
- foam particles (``foam_count`` of the foam statistics) per frame: max and mean (Table 4);
- flicker (Fig 25): the per-node difference of consecutive D* maps divided by the frame time dt,
  over nodes covered in both frames; its variance per frame pair and pooled over the run;
- time per map of the method on the current device (median of repeated calls on the last
  frame's maps, device synchronised; network methods include normalisation and writes).

The water does not depend on the denoiser, so every method sees the same raw maps. Writes
REPORT_DIR/report.md with tables, the issue-14 criteria of every network method (flicker below
adaptive, foam 95-110% of adaptive, MSE D and Z below binomial and dncnn: ``training.eval_report``)
and PNG plots, and REPORT_DIR/results.json.
"""
from __future__ import annotations

import argparse
import math
import re
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from foam_warp.scene.errors import UserError
from training.eval_report import criteria, criteria_table, criteria_verdicts, findings, write_report  # noqa: F401

METHODS = ("none", "binomial", "adaptive", "dncnn", "network")
NETWORK_METHODS = ("dncnn", "network")


def masked_mse(pred: np.ndarray, target: np.ndarray, mask: np.ndarray) -> float:
    """Mean squared error over mask (nan if the mask is empty)."""
    m = mask > 0.5
    if not m.any():
        return math.nan
    d = pred[m].astype(np.float64) - target[m].astype(np.float64)
    return float(np.mean(d * d))


def psnr(pred: np.ndarray, target: np.ndarray, mask: np.ndarray, peak: float | None = None) -> float:
    """10 log10(peak^2 / MSE) over mask; peak defaults to the target's range there (inf if exact)."""
    m = mask > 0.5
    if not m.any():
        return math.nan
    mse = masked_mse(pred, target, mask)
    if peak is None:
        t = target[m].astype(np.float64)
        peak = float(t.max() - t.min())
    if mse == 0.0:
        return math.inf
    if peak <= 0.0:
        return math.nan
    return float(10.0 * np.log10(peak * peak / mse))


class FlickerAccumulator:
    """Variance of (D*_t - D*_{t-1}) / dt over nodes covered in both frames, per pair and pooled."""

    def __init__(self, dt: float):
        self.dt = float(dt)
        self.series: list[float] = []
        self._prev = None
        self._n = 0
        self._sum = 0.0
        self._sumsq = 0.0

    def add(self, D: np.ndarray, M: np.ndarray) -> None:
        D = np.asarray(D, np.float64)
        cov = np.asarray(M) > 0.5
        if self._prev is not None:
            both = cov & self._prev[1]
            rate = (D[both] - self._prev[0][both]) / self.dt
            self.series.append(float(rate.var()) if rate.size else math.nan)
            self._n += rate.size
            self._sum += float(rate.sum())
            self._sumsq += float((rate * rate).sum())
        self._prev = (D, cov)

    @property
    def variance(self) -> float:
        if self._n == 0:
            return math.nan
        mean = self._sum / self._n
        return max(self._sumsq / self._n - mean * mean, 0.0)


def flicker(D_maps, masks, dt: float) -> tuple[np.ndarray, float]:
    """(per-pair variances, pooled variance) of a sequence of D* maps and their masks."""
    acc = FlickerAccumulator(dt)
    for D, M in zip(D_maps, masks):
        acc.add(D, M)
    return np.asarray(acc.series), acc.variance


def foam_summary(counts) -> dict:
    c = np.asarray(counts, np.float64)
    return {"max": int(c.max()) if c.size else 0, "mean": float(c.mean()) if c.size else 0.0}


def _nanmean(v) -> float:
    v = np.asarray(v, np.float64)
    v = v[~np.isnan(v)]
    return float(v.mean()) if v.size else math.nan


@dataclass
class MethodResult:
    """Per-frame measurements of one method on one scene run."""

    scene: str
    method: str
    dt: float
    mse_d: list[float] = field(default_factory=list)
    mse_z: list[float] = field(default_factory=list)
    psnr_d: list[float] = field(default_factory=list)
    psnr_z: list[float] = field(default_factory=list)
    foam: list[int] = field(default_factory=list)
    flicker_series: list[float] = field(default_factory=list)
    flicker_var: float = math.nan
    ms_per_map: float = math.nan
    sample: dict | None = None  # one frame's raw D, D*, M for the figure

    def add_frame(self, D_star, Z_star, target_D, target_Z, M) -> None:
        self.mse_d.append(masked_mse(D_star, target_D, M))
        self.mse_z.append(masked_mse(Z_star, target_Z, M))
        self.psnr_d.append(psnr(D_star, target_D, M))
        finite = np.where(np.isfinite(target_Z), target_Z, 0.0)
        self.psnr_z.append(psnr(np.where(np.isfinite(Z_star), Z_star, 0.0), finite, M))

    def summary(self) -> dict:
        psnr_d = [p for p in self.psnr_d if not math.isinf(p)]
        psnr_z = [p for p in self.psnr_z if not math.isinf(p)]
        return {
            "scene": self.scene, "method": self.method, "frames": len(self.mse_d),
            "mse_d": _nanmean(self.mse_d), "mse_z": _nanmean(self.mse_z),
            "psnr_d": _nanmean(psnr_d) if psnr_d else math.inf,
            "psnr_z": _nanmean(psnr_z) if psnr_z else math.inf,
            "foam_max": foam_summary(self.foam)["max"], "foam_mean": foam_summary(self.foam)["mean"],
            "flicker_var": self.flicker_var, "ms_per_map": self.ms_per_map,
        }


def is_network_method(method: str) -> bool:
    """dncnn, network and the variants network_NAME run the network denoiser."""
    return method in NETWORK_METHODS or method.startswith("network_")


VARIANT_NAME = re.compile(r"^[A-Za-z0-9_]+$")


def parse_variants(items) -> dict[str, str]:
    """``NAME=CKPT`` strings -> {"network_NAME": CKPT}; UserError on a bad name or a missing file."""
    from foam_warp.denoise.checkpoint import resolve_checkpoint_path

    out: dict[str, str] = {}
    for item in items or ():
        name, sep, ckpt = item.partition("=")
        if not sep or not name or not ckpt:
            raise UserError(f"--variant {item!r}: expected NAME=CKPT")
        if not VARIANT_NAME.match(name):
            raise UserError(f"--variant {item!r}: NAME must hold only letters, digits and _ (got {name!r})")
        method = f"network_{name}"
        if method in out:
            raise UserError(f"--variant {item!r}: {name!r} is named twice")
        path = resolve_checkpoint_path(ckpt)
        if not path.is_file():
            raise UserError(f"--variant {item!r}: no checkpoint file {str(path)!r}")
        out[method] = str(path)
    return out


def method_overrides(method: str, checkpoints: dict[str, str]) -> list[str]:
    """Scene overrides selecting a method's denoiser."""
    if is_network_method(method):
        return ["denoiser.kind=network", f"denoiser.checkpoint={checkpoints[method]}"]
    return [f"denoiser.kind={method}"]


def time_call(fn, sync, repeats: int = 20, warmup: int = 3) -> float:
    """Median wall time of fn() in milliseconds, synchronising before and after each call."""
    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(repeats):
        t0 = time.perf_counter()
        fn()
        sync()
        times.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(times))


def _foam_count(record: dict, sim) -> int:
    stats = record.get("foam") if isinstance(record, dict) else None
    if stats is None and getattr(sim, "foam", None) is not None:
        stats = sim.foam.frame_stats()
    return int(stats["foam_count"]) if stats else 0


def _load_backend():
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    return load_scene, Simulation


def run_method(scene_path: str, method: str, checkpoints: dict[str, str], device: str, overrides: list[str],
               frames: int | None, repeats: int = 20, log=print, on_frame=None) -> MethodResult:
    """Simulate one scene with one method and measure it (see the module docstring).
    ``on_frame(sim, record)``, when given, is called after each frame's measurements."""
    import warp as wp

    load_scene, Simulation = _load_backend()
    ov = list(overrides) + method_overrides(method, checkpoints)
    if frames is not None:
        ov.append(f"time.frames={int(frames)}")
    scene = load_scene(scene_path, ov)
    sim = Simulation(scene, scene_path=scene_path, device=device, write_outputs=False)
    result = MethodResult(scene.name, method, 1.0 / float(scene.time.fps))
    fl = FlickerAccumulator(result.dt)
    n_frames = int(scene.time.frames)
    t0 = time.perf_counter()
    target = None
    for i, record in enumerate(sim.frames()):
        maps = sim.screen.maps
        if target is None:  # the target's own arrays: the run goes on from what the method made
            target = (wp.empty_like(maps.accel_f), wp.empty_like(maps.depth_f))
        M = maps.mask.numpy().copy()
        D_star, Z_star = maps.accel_f.numpy().copy(), maps.depth_f.numpy().copy()
        result.foam.append(_foam_count(record, sim))
        fl.add(D_star, M)
        sim.screen.filter("adaptive", out=target)  # the target, from the same raw maps
        result.add_frame(D_star, Z_star, target[0].numpy(), target[1].numpy(), M)
        if i == n_frames // 2:
            result.sample = {"frame": i + 1, "raw_D": maps.accel.numpy().copy(), "D_star": D_star, "M": M}
        if on_frame is not None:
            on_frame(sim, record)
    result.flicker_series, result.flicker_var = fl.series, fl.variance
    maps = sim.screen.maps
    if is_network_method(method):
        fn = (lambda: sim.denoiser(maps))
    else:
        fn = (lambda: sim.screen.filter(method))
    result.ms_per_map = time_call(fn, lambda: wp.synchronize_device(sim.device), repeats)
    log(f"{scene.name} / {method}: {len(result.mse_d)} frames in {time.perf_counter() - t0:.1f} s, "
        f"{result.ms_per_map:.3f} ms per map")
    return result


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m training.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", nargs="+", required=True, help="held-out scene files, e.g. training/heldout/*.yaml")
    p.add_argument("--checkpoint", default="default", help="the network's checkpoint (default: shipped weights)")
    p.add_argument("--dncnn", default=None, help="DnCNN checkpoint (adds the dncnn method)")
    p.add_argument("--out", required=True, help="report folder")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=None, help="default: all available")
    p.add_argument("--variant", dest="variants", action="append", default=[], metavar="NAME=CKPT",
                   help="extra network method network_NAME with checkpoint CKPT (repeatable)")
    p.add_argument("--frames", type=int, default=None, help="output frames per run (default: the scene's)")
    p.add_argument("--device", default=None, help="Warp device (default cuda:0 if present, else cpu)")
    p.add_argument("--repeats", type=int, default=20, help="timed calls per method")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE",
                   help="scene override for every run (e.g. seed=1000 for a held-out run)")
    return p.parse_args(argv)


def evaluate(args: argparse.Namespace, log=print) -> Path:
    from foam_warp.denoise.checkpoint import build_model_from_checkpoint, load_checkpoint, resolve_checkpoint_path

    methods = list(args.methods) if args.methods else [m for m in METHODS if m != "dncnn" or args.dncnn]
    checkpoints = {"network": str(resolve_checkpoint_path(args.checkpoint))}
    if args.dncnn:
        checkpoints["dncnn"] = str(resolve_checkpoint_path(args.dncnn))
    if "dncnn" in methods and "dncnn" not in checkpoints:
        raise UserError("--methods dncnn needs --dncnn CKPT")
    variants = parse_variants(args.variants)
    checkpoints.update(variants)
    methods += list(variants)
    info = {}
    for m in [m for m in methods if is_network_method(m)]:  # fail on a bad checkpoint before any simulation runs
        try:
            model = build_model_from_checkpoint(checkpoints[m])
            step = load_checkpoint(checkpoints[m])["step"]
        except UserError as e:
            raise UserError(f"{m}: {e}") from None
        except Exception as e:  # a file that is no checkpoint: say which method's, without a traceback
            raise UserError(f"{m}: cannot load the checkpoint {checkpoints[m]!r}: {type(e).__name__}: {e}") from None
        info[f"{m} checkpoint"] = (f"{checkpoints[m]} ({model.config.arch}/{model.config.preset}, "
                                   f"step {step}, {sum(p.numel() for p in model.parameters())} parameters)")
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING  # no banner or per-module load lines between the progress lines
    device = args.device if args.device is not None else ("cuda:0" if wp.is_cuda_available() else "cpu")
    info["device"] = f"{device} ({wp.get_device(device).name})"
    info["scenes"] = ", ".join(args.scenes)
    info["overrides"] = " ".join(args.overrides) or "none"
    results = [run_method(sc, m, checkpoints, device, args.overrides, args.frames, args.repeats, log)
               for sc in args.scenes for m in methods]
    return write_report(results, args.out, info)


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        path = evaluate(args, log=lambda s: print(s, file=sys.stderr, flush=True))
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(path)
    return 0


if __name__ == "__main__":
    sys.exit(main())
