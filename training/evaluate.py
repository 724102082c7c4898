"""Evaluate map denoisers in the simulation loop on held-out scene runs (issue 5, point 7).

    python -m training.evaluate --scenes a.yaml ... [--checkpoint CKPT] [--dncnn CKPT] --out REPORT_DIR
        [--methods none binomial adaptive dncnn network] [--frames F] [--device D] [--set KEY=VALUE]...

Per scene and method the scene is simulated with ``denoiser.kind`` set to the method (dncnn and
network: ``kind = network`` with ``denoiser.checkpoint`` set to the checkpoint) and per frame:

- map error of D* and Z* against the adaptive target (Eq 6 applied to the same raw maps, the
  training target) over covered nodes: MSE and PSNR = 10 log10(peak^2 / MSE), with peak the
  target's range (max - min) over the covered nodes of that frame;
- foam particles (``foam_count`` of the foam statistics) per frame: max and mean (Table 4);
- flicker (Fig 25): the per-node difference of consecutive D* maps divided by the frame time dt,
  over nodes covered in both frames; its variance per frame pair and pooled over the run;
- time per map of the method on the current device (median of repeated calls on the last
  frame's maps, device synchronised; network methods include normalisation and writes).

The water does not depend on the denoiser, so every method sees the same raw maps. Writes
REPORT_DIR/report.md with tables and PNG plots and REPORT_DIR/results.json.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from foam_warp.scene.errors import UserError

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


def method_overrides(method: str, checkpoints: dict[str, str]) -> list[str]:
    """Scene overrides selecting a method's denoiser."""
    if method in NETWORK_METHODS:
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
               frames: int | None, repeats: int = 20, log=print) -> MethodResult:
    """Simulate one scene with one method and measure it (see the module docstring)."""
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
    for i, record in enumerate(sim.frames()):
        maps = sim.screen.maps
        M = maps.mask.numpy().copy()
        D_star, Z_star = maps.accel_f.numpy().copy(), maps.depth_f.numpy().copy()
        result.foam.append(_foam_count(record, sim))
        fl.add(D_star, M)
        sim.screen.filter("adaptive")  # the target, from the same raw maps (the next frame recomputes all maps)
        result.add_frame(D_star, Z_star, maps.accel_f.numpy(), maps.depth_f.numpy(), M)
        if i == n_frames // 2:
            result.sample = {"frame": i + 1, "raw_D": maps.accel.numpy().copy(), "D_star": D_star, "M": M}
    result.flicker_series, result.flicker_var = fl.series, fl.variance
    maps = sim.screen.maps
    if method in NETWORK_METHODS:
        fn = (lambda: sim.denoiser(maps))
    else:
        fn = (lambda: sim.screen.filter(method))
    result.ms_per_map = time_call(fn, lambda: wp.synchronize_device(sim.device), repeats)
    log(f"{scene.name} / {method}: {len(result.mse_d)} frames in {time.perf_counter() - t0:.1f} s, "
        f"{result.ms_per_map:.3f} ms per map")
    return result


def _fmt(v, digits: int = 4) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    if isinstance(v, float) and math.isinf(v):
        return "inf"
    if isinstance(v, int):
        return str(v)
    return f"{v:.{digits}g}"


def _table(rows: list[dict], adaptive_foam: dict[str, float]) -> list[str]:
    head = ("| method | MSE D | PSNR D (dB) | MSE Z | PSNR Z (dB) | foam max | foam mean | foam vs adaptive "
            "| flicker var | ms/map |")
    lines = [head, "|" + "---|" * 10]
    for r in rows:
        ref = adaptive_foam.get(r["scene"])
        share = f"{100.0 * r['foam_mean'] / ref:.1f}%" if ref else "-"
        lines.append(f"| {r['method']} | {_fmt(r['mse_d'])} | {_fmt(r['psnr_d'])} | {_fmt(r['mse_z'])} | "
                     f"{_fmt(r['psnr_z'])} | {r['foam_max']} | {_fmt(r['foam_mean'])} | {share} | "
                     f"{_fmt(r['flicker_var'])} | {_fmt(r['ms_per_map'])} |")
    return lines


def findings(summaries: list[dict]) -> list[str]:
    """Plain statements comparing the network with the binomial filter and the adaptive target."""
    out = []
    scenes = sorted({s["scene"] for s in summaries})
    by = {(s["scene"], s["method"]): s for s in summaries}
    for sc in scenes:
        net, bino, ada = by.get((sc, "network")), by.get((sc, "binomial")), by.get((sc, "adaptive"))
        if net and bino:
            for ch in ("d", "z"):
                a, b = net[f"mse_{ch}"], bino[f"mse_{ch}"]
                verdict = "lower" if a < b else ("equal" if a == b else "higher")
                out.append(f"{sc}: network MSE {ch.upper()} {_fmt(a)} vs binomial {_fmt(b)}: {verdict}.")
        if net and ada and ada["foam_mean"] > 0:
            share = net["foam_mean"] / ada["foam_mean"]
            verdict = "at least" if share >= 0.9 else "below"
            out.append(f"{sc}: network keeps {100 * share:.1f}% of the adaptive target's mean foam count "
                       f"({verdict} 90%).")
        if net and bino:
            a, b = net["flicker_var"], bino["flicker_var"]
            verdict = "less" if a < b else ("equal" if a == b else "more")
            out.append(f"{sc}: network flicker variance {_fmt(net['flicker_var'])} vs binomial "
                       f"{_fmt(bino['flicker_var'])}: {verdict}.")
    return out


def _plot(results: list[MethodResult], out_dir: Path) -> dict[str, list[str]]:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    figures: dict[str, list[str]] = {}
    for sc in sorted({r.scene for r in results}):
        rs = [r for r in results if r.scene == sc]
        names = []
        for key, ylabel, data in (("foam", "foam particles", lambda r: r.foam),
                                  ("flicker", "variance of dD*/dt ((m/s^2)^2)", lambda r: r.flicker_series)):
            fig, ax = plt.subplots(figsize=(7, 4))
            for r in rs:
                y = data(r)
                start = 1 if key == "foam" else 2
                ax.plot(np.arange(start, start + len(y)), y, label=r.method)
            ax.set_xlabel("frame")
            ax.set_ylabel(ylabel)
            if key == "flicker":
                ax.set_yscale("log")
            ax.set_title(f"{sc}: {key}")
            ax.grid(True, alpha=0.3)
            ax.legend()
            fig.tight_layout()
            name = f"{key}_{sc}.png"
            fig.savefig(out_dir / name, dpi=100)
            plt.close(fig)
            names.append(name)
        samples = [r for r in rs if r.sample is not None]
        if samples:
            fig, axes = plt.subplots(1, len(samples) + 1, figsize=(3.2 * (len(samples) + 1), 3))
            s0 = samples[0].sample
            cov = s0["M"] > 0.5
            hi = float(np.percentile(s0["raw_D"][cov], 99)) if cov.any() else 1.0
            panels = [("raw D", s0["raw_D"], s0["M"])] + [(r.method, r.sample["D_star"], r.sample["M"]) for r in samples]
            for ax, (title, img, m) in zip(np.atleast_1d(axes), panels):
                ax.imshow(np.where(m > 0.5, img, np.nan), origin="lower", cmap="inferno", vmin=0, vmax=max(hi, 1e-9))
                ax.set_title(f"{title} (frame {s0['frame']})", fontsize=8)
                ax.axis("off")
            fig.tight_layout()
            name = f"maps_{sc}.png"
            fig.savefig(out_dir / name, dpi=100)
            plt.close(fig)
            names.append(name)
        figures[sc] = names
    return figures


def _json_safe(v):
    if isinstance(v, float) and not math.isfinite(v):
        return None if math.isnan(v) else ("inf" if v > 0 else "-inf")
    if isinstance(v, dict):
        return {k: _json_safe(x) for k, x in v.items()}
    if isinstance(v, (list, tuple)):
        return [_json_safe(x) for x in v]
    return v


def write_report(results: list[MethodResult], out_dir, info: dict) -> Path:
    """REPORT_DIR/report.md (tables, findings, plots) and results.json from the measurements."""
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    summaries = [r.summary() for r in results]
    adaptive_foam = {s["scene"]: s["foam_mean"] for s in summaries if s["method"] == "adaptive"}
    figures = _plot(results, out_dir)
    lines = ["# Denoiser evaluation", ""]
    for k, v in info.items():
        lines.append(f"- {k}: {v}")
    lines += ["", "## Findings", ""]
    lines += [f"- {f}" for f in findings(summaries)] or ["- (no network and binomial runs to compare)"]
    for sc in sorted({s["scene"] for s in summaries}):
        lines += ["", f"## {sc}", ""]
        lines += _table([s for s in summaries if s["scene"] == sc], adaptive_foam)
        lines.append("")
        lines += [f"![{name}]({name})" for name in figures.get(sc, [])]
    lines += ["", "## Definitions", "",
              "- MSE and PSNR: D* and Z* against the adaptive filter (Eq 6) of the same raw maps, over covered "
              "nodes, per frame, averaged over frames; PSNR peak = the target's range over covered nodes.",
              "- foam: live foam particles per frame (max and mean over the run); 'vs adaptive' = mean / "
              "the adaptive run's mean.",
              "- flicker: (D*_t - D*_{t-1}) / dt over nodes covered in both frames; variance pooled over "
              "all frame pairs (the plot shows it per pair).",
              "- ms/map: median time of one denoise/filter call on the last frame's maps, device synchronised.", ""]
    path = out_dir / "report.md"
    path.write_text("\n".join(lines))
    (out_dir / "results.json").write_text(json.dumps(_json_safe({
        "info": info, "summaries": summaries,
        "per_frame": [{"scene": r.scene, "method": r.method, "mse_d": r.mse_d, "mse_z": r.mse_z,
                       "psnr_d": r.psnr_d, "psnr_z": r.psnr_z, "foam": r.foam,
                       "flicker": r.flicker_series} for r in results]}), indent=1))
    return path


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m training.evaluate", description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", nargs="+", required=True, help="held-out scene files")
    p.add_argument("--checkpoint", default="default", help="the network's checkpoint (default: shipped weights)")
    p.add_argument("--dncnn", default=None, help="DnCNN checkpoint (adds the dncnn method)")
    p.add_argument("--out", required=True, help="report folder")
    p.add_argument("--methods", nargs="+", choices=METHODS, default=None, help="default: all available")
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
    info = {}
    for m in NETWORK_METHODS:  # fail on a bad checkpoint before any simulation runs
        if m in methods:
            model = build_model_from_checkpoint(checkpoints[m])
            step = load_checkpoint(checkpoints[m])["step"]
            info[f"{m} checkpoint"] = (f"{checkpoints[m]} ({model.config.arch}/{model.config.preset}, "
                                       f"step {step}, {sum(p.numel() for p in model.parameters())} parameters)")
    import warp as wp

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
