"""The paper's scenes against the paper's numbers: Table 4, Figs 25 and 27 (docs/paper.md).

``python -m benchmarks.paper [--device cuda] [--scenes two_boxes ...] [--methods network dncnn
binomial adaptive] [--frames N] [--set KEY=VALUE]... [--out benchmarks/results/paper_reproduction.json]``

runs each of the paper's five scenes (scenes/<name>.yaml, as shipped: paper scale, outputs off)
once per map denoiser, with ``training.evaluate.run_method`` (the water does not depend on the
denoiser, so every method sees the same raw maps), and measures what the paper reports:

- the foam particles per frame (Fig 27), their maximum and mean over the frames (Table 4);
- Fig 25's flicker: the variance of (D*_i - D*_{i+1}) / dt over the nodes covered in both frames,
  at the last frame pair (the paper's frame 160, or the scene's last) and pooled over the run;
- the map errors of D* and Z* against the adaptive filter (the network's training target).

With the network it also renders the Eq 13 preview at the paper's figure frames (``FIG_FRAMES``)
and times the frame: outputs off (the frame records' wall time, median after ``WARMUP`` frames),
the stages' shares (the StageClock's CUDA events), and with the USD cache on (a second run of
``COST_FRAMES`` frames writing into a temporary folder, median time between frames).

Writes the JSON (``{scene: {"water", "frames", "methods": {method: {"foam_max", "foam_avg",
"flicker_var", ...}}, "paper", "checks", "cost"}}``), ``paper/fig27_<scene>.png`` and
``paper/fig27.png`` beside it (foam per frame, one curve per method) and ``paper/<scene>_<frame>.png``
previews. The checks are the factor-of-2 targets of ``PAPER`` (reported, not raised).
"""
from __future__ import annotations

import argparse
import math
import statistics
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SCENES = ("two_boxes", "rotating_emitter", "tornado", "u_corridor", "fluid_solid")
METHODS = ("network", "dncnn", "binomial", "adaptive")
DNCNN = ROOT / "training" / "report" / "dncnn.pt"
WARMUP = 5
COST_FRAMES = 30

PAPER = {
    "two_boxes": {"source": "Table 4, row 21", "water": 1.7e6, "foam_max": 639_024, "foam_avg": 414_053},
    "rotating_emitter": {"source": "Table 3, row 24 (its Table 4 row repeats row 21's)", "water": 2.5e6,
                         "foam_max_range": (1.1e6, 1.8e6)},
    "tornado": {"source": "Table 4, row 22A", "water": 1.7e6, "foam_max": 753_895, "foam_avg": 221_483},
    "u_corridor": {"source": "no row; the other scenes' 0.3-1.3 foam a water particle", "foam_per_water": (0.3, 1.3)},
    "fluid_solid": {"source": "Table 4, row 22B", "water": 1.2e6, "foam_max": 1_683_396, "foam_avg": 674_976},
}
"""The paper's figures per scene, and what our network run is checked against."""
FIG_FRAMES = {"two_boxes": (20, 130), "rotating_emitter": (50, 140), "tornado": (123, 174),
              "u_corridor": (60, 140), "fluid_solid": (40, 120)}
"""Preview frames: Figs 13 (two boxes), 14 (rotating emitter) and 15 (tornado) name theirs; Figs 16
(U corridor) and 22 (fluid-solid) do not."""


def checks(scene: str, water: int, net: dict) -> list[dict]:
    """The factor-of-2 targets of ``PAPER[scene]`` on the network run ``net``."""
    ref, out = PAPER[scene], []

    def add(what, value, lo, hi):
        out.append({"check": f"{scene}: {what}", "value": value, "target": [lo, hi], "pass": bool(lo <= value <= hi)})

    for key in ("foam_max", "foam_avg"):
        if key in ref:
            add(key, net[key], ref[key] / 2, ref[key] * 2)
    if "foam_max_range" in ref:
        lo, hi = ref["foam_max_range"]
        add("foam_max", net["foam_max"], lo / 2, hi * 2)
    if "foam_per_water" in ref:
        lo, hi = ref["foam_per_water"]
        add("foam_max per water particle", net["foam_max"] / max(water, 1), lo, hi)
    return out


class Previews:
    """``on_frame`` hook of the network run: the Eq 13 preview at ``frames``, and the stage clock."""

    def __init__(self, scene: str, frames, folder: Path):
        self.scene, self.frames, self.folder = scene, set(frames), folder
        self.renderer, self.written = None, []

    def __call__(self, sim, record) -> None:
        self.sim = sim
        if record["frame"] not in self.frames:
            return
        from PIL import Image

        from foam_warp.io.preview import PreviewRenderer

        if self.renderer is None:
            self.renderer = PreviewRenderer(sim.camera, sim.device)
        water, foam = sim.solver.water, sim.foam.foam
        rgb = self.renderer.render(water.particle_x, water.particle_count, foam.foam_x, foam.foam_count)
        path = self.folder / f"{self.scene}_{record['frame']:04d}.png"
        Image.fromarray(rgb).save(path)
        self.written.append(str(path.relative_to(ROOT)) if path.is_relative_to(ROOT) else str(path))


def frame_cost(sim, records) -> dict:
    """Outputs-off frame time (median wall ms after WARMUP; ``_first``: over the frames the USD run
covers, to compare like with like) and each stage's share of the frame."""
    walls = [r["wall_ms"] for r in records[WARMUP:]] or [r["wall_ms"] for r in records]
    totals = dict(sim.clock.total_ms)
    stages = sum(totals.values()) or 1.0
    foam = sum(v for k, v in totals.items() if k not in ("flip_step", "write_submit"))
    first = [r["wall_ms"] for r in records[WARMUP:COST_FRAMES]] or walls
    return {"ms_per_frame": statistics.median(walls), "ms_per_frame_first": statistics.median(first),
            "steps_per_frame": sim.steps_per_frame,
            "foam_share": foam / stages, "denoise_share": totals.get("denoise", 0.0) / stages,
            "stage_ms_per_frame": {k: v / max(len(records), 1) for k, v in totals.items()}}


def usd_cost(path: Path, device: str, overrides: list[str]) -> dict:
    """The network run with the USD cache on, for COST_FRAMES frames: median ms between frames."""
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    with tempfile.TemporaryDirectory() as tmp:
        scene = load_scene(path, overrides + [f"time.frames={COST_FRAMES}", f"output.dir={tmp}/run", "output.usd=true",
                                              "output.checkpoint_every=0"])
        stamps = []
        sim = Simulation(scene, path, device=device)
        sim.run(progress=lambda record: stamps.append(time.perf_counter()))
        gaps = np.diff(stamps)[WARMUP:]
        size = sum(f.stat().st_size for f in Path(tmp, "run", "frames").glob("*.usdc"))
    return {"ms_per_frame": float(np.median(gaps) * 1e3), "frames": COST_FRAMES,
            "mb_per_frame": size / COST_FRAMES / 1e6}


def run_scene(name: str, methods, device: str, overrides: list[str], frames, folder: Path, log) -> dict:
    from training.evaluate import run_method

    path = ROOT / "scenes" / f"{name}.yaml"
    checkpoints = {"network": "default", "dncnn": str(DNCNN)}
    out = {"methods": {}, "paper": PAPER[name]}
    for method in methods:
        hook = Previews(name, FIG_FRAMES[name], folder) if method == "network" else None
        r = run_method(str(path), method, checkpoints, device, overrides, frames, repeats=5, log=log, on_frame=hook)
        s = r.summary()
        out["methods"][method] = {
            "foam_max": s["foam_max"], "foam_avg": s["foam_mean"], "flicker_var": r.flicker_series[-1] if len(r.flicker_series) else math.nan,
            "flicker_var_pooled": r.flicker_var, "mse_d": s["mse_d"], "mse_z": s["mse_z"],
            "ms_per_map": r.ms_per_map, "foam_per_frame": [int(c) for c in r.foam]}
        if hook is not None:
            sim = hook.sim
            out["water"] = int(sim.frame_records[-1]["particles"])
            out["frames"] = len(r.foam)
            out["previews"] = hook.written
            out["cost"] = frame_cost(sim, sim.frame_records)
            del hook.sim, sim
    if "network" in out["methods"]:
        out["checks"] = checks(name, out["water"], out["methods"]["network"])
        out["cost"]["usd_on"] = usd_cost(path, device, overrides)
    else:
        out.setdefault("water", None)
        out.setdefault("frames", len(next(iter(out["methods"].values()))["foam_per_frame"]))
    return out


def plot(results: dict, folder: Path) -> list[Path]:
    """Fig 27: the foam per frame of every method, one PNG per scene and all in one."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    def draw(ax, name, r):
        for method, m in r["methods"].items():
            ax.plot(np.arange(1, len(m["foam_per_frame"]) + 1), m["foam_per_frame"], label=method, lw=1.2)
        ref = PAPER[name]
        for key, style in (("foam_max", "--"), ("foam_avg", ":")):
            if key in ref:
                ax.axhline(ref[key], color="grey", ls=style, lw=0.8, label=f"paper {key.split('_')[1]}")
        if "foam_max_range" in ref:
            ax.axhspan(*ref["foam_max_range"], color="grey", alpha=0.15, label="paper (Table 3)")
        if "foam_per_water" in ref and r["water"]:
            ax.axhspan(*(f * r["water"] for f in ref["foam_per_water"]), color="grey", alpha=0.15,
                       label="0.3-1.3 per water particle")
        ax.set_title(f"{name} ({r['water'] or 0:,} water)", fontsize=9)
        ax.set_xlabel("frame")
        ax.set_ylabel("foam particles")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)

    paths = []
    for name, r in results.items():
        fig, ax = plt.subplots(figsize=(6, 3.6))
        draw(ax, name, r)
        fig.tight_layout()
        paths.append(folder / f"fig27_{name}.png")
        fig.savefig(paths[-1], dpi=110)
        plt.close(fig)
    n = len(results)
    cols = min(n, 3)
    rows = math.ceil(n / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(5.2 * cols, 3.4 * rows), squeeze=False)
    for ax, (name, r) in zip(axes.flat, results.items()):
        draw(ax, name, r)
    for ax in list(axes.flat)[n:]:
        ax.axis("off")
    fig.suptitle("Foam particles per frame by map denoiser (Fig 27; benchmarks/paper.py)", fontsize=10)
    fig.tight_layout()
    paths.append(folder / "fig27.png")
    fig.savefig(paths[-1], dpi=110)
    plt.close(fig)
    return paths


def _n(v) -> str:
    return "" if v is None else f"{v:,.0f}"


def markdown(results: dict, device: str) -> str:
    """Table 4 beside ours, Fig 25's flicker, the checks and the frame cost, as markdown."""
    methods = [m for m in METHODS if any(m in r["methods"] for r in results.values())]
    lines = [f"# The paper's scenes on {device} (benchmarks/paper.py)", "",
             "| scene | water | frames | paper max | paper avg | " + " | ".join(f"{m} max | {m} avg" for m in methods) + " |",
             "|---|---:|---:|---:|---:|" + "---:|---:|" * len(methods)]
    for name, r in results.items():
        ref = PAPER[name]
        pmax = _n(ref.get("foam_max")) or ("{:,.1f}-{:,.1f}M".format(*(v / 1e6 for v in ref["foam_max_range"]))
                                          if "foam_max_range" in ref else "{}-{} x water".format(*ref["foam_per_water"]))
        cells = " | ".join(f"{_n(r['methods'][m]['foam_max'])} | {_n(r['methods'][m]['foam_avg'])}"
                           if m in r["methods"] else " | " for m in methods)
        lines.append(f"| {name} | {_n(r['water'])} | {r['frames']} | {pmax} | {_n(ref.get('foam_avg'))} | {cells} |")
    lines += ["", "Fig 25's flicker: variance of (D*_i - D*_{i+1}) / dt at the last frame pair (pooled over the run)", "",
              "| scene | " + " | ".join(methods) + " |", "|---|" + "---:|" * len(methods)]
    for name, r in results.items():
        cells = " | ".join(f"{r['methods'][m]['flicker_var']:.4g} ({r['methods'][m]['flicker_var_pooled']:.4g})"
                           if m in r["methods"] else "" for m in methods)
        lines.append(f"| {name} | {cells} |")
    checks = [c for r in results.values() for c in r.get("checks", [])]
    if checks:
        lines += ["", "| check (network) | value | within | pass |", "|---|---:|---|---|"]
        lines += [f"| {c['check']} | {c['value']:,.3g} | {c['target'][0]:,.3g} .. {c['target'][1]:,.3g} | "
                  f"{'yes' if c['pass'] else 'NO'} |" for c in checks]
    costs = {n: r["cost"] for n, r in results.items() if "cost" in r}
    if costs:
        lines += ["", f"Frame cost with the network (outputs off: median over the frames after the first {WARMUP}; "
                  f"frames {WARMUP + 1}-{COST_FRAMES} beside the USD-on run of {COST_FRAMES} frames)", "",
                  "| scene | ms a frame, outputs off | same frames | USD on | USD MB a frame | foam's share | network's share |",
                  "|---|---:|---:|---:|---:|---:|---:|"]
        for n, c in costs.items():
            u = c.get("usd_on", {})
            lines.append(f"| {n} | {c['ms_per_frame']:.1f} | {c['ms_per_frame_first']:.1f} | {u.get('ms_per_frame', math.nan):.1f} "
                         f"| {u.get('mb_per_frame', math.nan):.1f} | {c['foam_share']:.1%} | {c['denoise_share']:.1%} |")
    return "\n".join(lines) + "\n"


def montage(results: dict, folder: Path) -> Path | None:
    """The later figure frame of every scene's previews, tiled three a row (``paper/previews.png``)."""
    from PIL import Image

    tiles = []
    for name in results:
        path = folder / f"{name}_{FIG_FRAMES[name][1]:04d}.png"
        if path.is_file():
            tiles.append(np.asarray(Image.open(path).convert("RGB")))
    if not tiles:
        return None
    cropped = []
    for t in tiles:   # each tile cut to what the camera shows of the water, with a margin
        ys, xs = np.nonzero(t.max(axis=2) > 8)
        if ys.size:
            m = 12
            t = t[max(ys.min() - m, 0):ys.max() + m, max(xs.min() - m, 0):xs.max() + m]
        cropped.append(t)
    h, w = max(t.shape[0] for t in cropped), max(t.shape[1] for t in cropped)
    tiles = []
    for t in cropped:
        pad = np.zeros((h, w, 3), np.uint8)
        y0, x0 = (h - t.shape[0]) // 2, (w - t.shape[1]) // 2
        pad[y0:y0 + t.shape[0], x0:x0 + t.shape[1]] = t
        tiles.append(pad)
    cols = min(3, len(tiles))
    tiles += [np.zeros_like(tiles[0])] * (-len(tiles) % cols)
    rows = [np.concatenate(tiles[i:i + cols], axis=1) for i in range(0, len(tiles), cols)]
    out = folder / "previews.png"
    Image.fromarray(np.concatenate(rows, axis=0)).save(out)
    return out


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m benchmarks.paper", description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cuda:0")
    p.add_argument("--scenes", nargs="+", choices=SCENES, default=list(SCENES))
    p.add_argument("--methods", nargs="+", choices=METHODS, default=list(METHODS))
    p.add_argument("--frames", type=int, default=None, help="frames per run (default: the scene's)")
    p.add_argument("--set", dest="overrides", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "paper_reproduction.json"))
    p.add_argument("--merge", nargs="+", metavar="JSON",
                   help="run nothing: merge the scenes of earlier results into --out and redraw its tables and plots")
    args = p.parse_args(argv)
    from foam_warp.io.atomic import atomic_write_json, atomic_write_text

    out = Path(args.out)
    folder = out.with_name("paper")
    folder.mkdir(parents=True, exist_ok=True)
    if args.merge:
        import json

        docs = [json.loads(Path(m).read_text()) for m in args.merge]
        results = {}
        for d in docs:   # a scene's methods may come from several runs (the network's is the one timed)
            for k, v in d["scenes"].items():
                if k in results:
                    results[k]["methods"].update(v["methods"])
                    results[k].update({key: val for key, val in v.items() if key != "methods" and val is not None})
                else:
                    results[k] = v
        for k, v in results.items():
            v["methods"] = {m: v["methods"][m] for m in METHODS if m in v["methods"]}
        results = {k: results[k] for k in SCENES if k in results}
        device = " + ".join(sorted({d["device"] for d in docs}))
        atomic_write_json(out, {"device": device, "overrides": docs[0]["overrides"], "scenes": results})
        plot(results, folder)
        montage(results, folder)
        atomic_write_text(out.with_suffix(".md"), markdown(results, device))
        print(out)
        return 0
    import warp as wp

    wp.config.log_level = wp.LOG_WARNING
    log = (lambda s: print(s, file=sys.stderr, flush=True))
    results = {}
    for name in args.scenes:
        results[name] = run_scene(name, args.methods, args.device, args.overrides, args.frames, folder, log)
        atomic_write_json(out, {"device": f"{args.device} ({wp.get_device(args.device).name})",
                                "overrides": args.overrides, "scenes": results})
        for c in results[name].get("checks", []):
            log(f"{c['check']}: {c['value']:,.3g} in [{c['target'][0]:,.3g}, {c['target'][1]:,.3g}]: "
                f"{'yes' if c['pass'] else 'NO'}")
    plot(results, folder)
    montage(results, folder)
    atomic_write_text(out.with_suffix(".md"), markdown(results, f"{args.device} ({wp.get_device(args.device).name})"))
    print(out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
