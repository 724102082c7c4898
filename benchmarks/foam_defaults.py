"""Do the foam defaults need tuning? The figures of issue 11 point 2, measured on small scenes.

``python -m benchmarks.foam_defaults [--device cpu] [--out benchmarks/results/foam_defaults.json]``
runs, with every ``foam`` key at its default (FoamConfig):

- ``rest``: scenes/tank_rest.yaml with foam on: still water must emit no foam;
- ``slosh``: the same tank with a 2 cm step in its surface (speeds under 0.35 m/s): foam under
  0.2% of the water particle count;
- ``dam_break``: scenes/dam_break.yaml: peak foam between 1% and 150% of the water count and
  below ``foam.max_particles``;
- grid resolution 32 / 48 / 64 (foam emitted in total within 30% of each other), 24 / 48 fps at
  the same water step (within 25%), screens 200x150 / 400x300 (within 25%), all on the dam break;
- ``above_32`` / ``above_64``: the dam break at grid 32 and 64 seen from straight above (no wall
  between the camera and the water, no grazing view of its top): the grid spread of the
  free-surface emission apart from the scene camera's view (reported, no target);
- ``drop_pool`` / ``drop_sphere`` (benchmarks/scenes/): a 20 cm block dropped 44 cm into a pool
  and 24 cm onto a sphere: no foam before the water strikes (``first_foam_s`` against
  ``contact_s``, the free-fall time to contact);
- ``emitter_wall``: scenes/rotating_emitter.yaml at 48 cells (adaptive filter), whose jet runs
  down a side wall: at most 5% of the foam of any case in a wall's plane (within 1e-3 dx of it, where
  a clamp to the wall would leave foam; kernels/foam_advect.py reflects it instead).
- ``<scene>_<n>``: the three held-out scenes of training/heldout/ (tuned by no one) at grid 40,
  60 and 80 with the adaptive filter: the grid spread of their emission (reported, no target).

Each run covers ``SECONDS`` of simulated time. The JSON holds every case's figures and the
checks; the markdown table beside it (same name, ``.md``) is what README and the closing note
quote, and ``<name>_grids.png`` plots the emitted totals against the grid resolution. A check
that fails is reported, not raised: the table is the evidence either way.
"""
from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
SECONDS = 0.6
DAM = ROOT / "scenes" / "dam_break.yaml"
TANK = ROOT / "scenes" / "tank_rest.yaml"
DROPS = ROOT / "benchmarks" / "scenes"
CONTACT_S = {"drop_pool": (2 * 0.44 / 9.81) ** 0.5, "drop_sphere": (2 * 0.24 / 9.81) ** 0.5}
"""Free-fall time from release to contact: the block's bottom falls 0.44 m to the pool, 0.24 m to the sphere."""
SLOSH = [
    "fluid.blocks=[{shape: box, lower: [0, 0, 0], upper: [0.5, 0.3, 0.5]},"
    " {shape: box, lower: [0, 0.3, 0], upper: [0.25, 0.32, 0.5]}]",
]


def run_case(path: Path, overrides: list[str], device: str, seconds: float = SECONDS) -> dict:
    """Runs ``path`` with ``overrides`` for ``seconds`` of simulated time, writing nothing.

    Returns water (particle count), peak_foam, emitted (foam emitted in total), max_speed (m/s,
    the fastest water particle over the run), on_wall (the share of the last frame's foam within
    1e-3 dx of a domain wall's plane), frames, max_particles and wall_s."""
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    probe = load_scene(path, overrides + ["foam.enabled=true"])
    frames = max(1, int(round(seconds * probe.time.fps)))
    scene = load_scene(path, overrides + ["foam.enabled=true", f"time.frames={frames}"])
    sim = Simulation(scene, path, device=device, write_outputs=False)
    t0 = time.perf_counter()
    peak, max_speed, record, first = 0, 0.0, None, None
    for record in sim.frames():
        peak = max(peak, record["foam"]["foam_count"])
        if first is None and record["foam"]["foam_emitted_total"] > 0:
            first = record["frame"] / scene.time.fps
        n = record["particles"]
        v = sim.solver.water.particle_v.numpy()[:n]
        max_speed = max(max_speed, float(np.linalg.norm(v, axis=1).max()) if n else 0.0)
    return {
        "water": int(record["particles"]), "peak_foam": int(peak), "on_wall": on_wall(sim),
        "emitted": int(record["foam"]["foam_emitted_total"]), "dropped": int(record["foam"]["foam_dropped_total"]),
        "max_speed": max_speed, "first_foam_s": first, "frames": frames, "seconds": frames / scene.time.fps,
        "max_particles": int(scene.foam.max_particles), "wall_s": time.perf_counter() - t0,
    }


ABOVE = ["camera.position=[0.5, 3.0, 0.5]", "camera.look_at=[0.5, 0.0, 0.5]", "camera.up=[0, 0, -1]"]
"""The dam break's camera moved straight above the tank."""


def on_wall(sim) -> float:
    """Share of the live foam within 1e-3 dx (plus float32 rounding) of a domain wall's plane."""
    foam = sim.foam.foam
    n = int(foam.foam_count.numpy()[0])
    if n == 0:
        return 0.0
    g = sim.solver.grid
    x = foam.foam_x.numpy()[:n].astype(np.float64)
    d = np.minimum(x - np.asarray(g.lower), np.asarray(g.upper) - x).min(axis=1)
    return float(np.mean(d < 1.001e-3 * g.dx + 1e-6))


CASES = {
    "rest": (TANK, []),
    "slosh": (TANK, SLOSH),
    "dam_break": (DAM, []),
    "grid_48": (DAM, ["domain.resolution=48"]),
    "grid_64": (DAM, ["domain.resolution=64"]),
    "fps_24": (DAM, ["time.fps=24", "time.dt=0.0208333333"]),
    "fps_48": (DAM, ["time.fps=48", "time.dt=0.0208333333"]),
    "screen_400": (DAM, ["screen.resolution=[400, 300]"]),
    "emitter_wall": (ROOT / "scenes" / "rotating_emitter.yaml", ["domain.resolution=48", "denoiser.kind=adaptive"]),
    "above_32": (DAM, ABOVE),
    "above_64": (DAM, ABOVE + ["domain.resolution=64"]),
    "drop_pool": (DROPS / "drop_pool.yaml", []),
    "drop_sphere": (DROPS / "drop_sphere.yaml", []),
}
"""name -> (scene, overrides); ``dam_break`` is grid 32, 30 fps, screen 200x150."""
HELDOUT = tuple(sorted(p.stem for p in (ROOT / "training" / "heldout").glob("*.yaml")))
"""The held-out scenes (training/heldout/*.yaml): column_collision, plow_box, sphere_splash."""
HELDOUT_GRIDS = (40, 60, 80)
CASES.update({f"{scene}_{n}": (ROOT / "training" / "heldout" / f"{scene}.yaml",
                               [f"domain.resolution={n}", "denoiser.kind=adaptive"])
              for scene in HELDOUT for n in HELDOUT_GRIDS})


def spread(values) -> float:
    """(max - min) / min of positive totals: how far apart they are, relative to the smallest."""
    values = [float(v) for v in values]
    lo = min(values)
    return float("inf") if lo <= 0 else (max(values) - lo) / lo


def checks(r: dict) -> list[dict]:
    """The issue's targets over the case results ``r``: name, figure, target, pass."""
    dam = r["dam_break"]
    out = [
        ("tank at rest: foam emitted", r["rest"]["emitted"], "0", r["rest"]["emitted"] == 0),
        ("slosh: max water speed (m/s)", r["slosh"]["max_speed"], "< 0.35", r["slosh"]["max_speed"] < 0.35),
        ("slosh: peak foam / water", r["slosh"]["peak_foam"] / r["slosh"]["water"], "< 0.2%",
         r["slosh"]["peak_foam"] < 0.002 * r["slosh"]["water"]),
        ("dam break: peak foam / water", dam["peak_foam"] / dam["water"], "1% .. 150%",
         0.01 <= dam["peak_foam"] / dam["water"] <= 1.5),
        ("dam break: peak foam / max_particles", dam["peak_foam"] / dam["max_particles"], "< 1",
         dam["peak_foam"] < dam["max_particles"]),
    ]
    for name, keys, tol in (("grid 32/48/64", ("dam_break", "grid_48", "grid_64"), 0.30),
                            ("fps 24/48", ("fps_24", "fps_48"), 0.25),
                            ("screen 200x150/400x300", ("dam_break", "screen_400"), 0.25)):
        s = spread([r[k]["emitted"] for k in keys])
        out.append((f"{name}: spread of foam emitted", s, f"<= {tol:.0%}", s <= tol))
    s = spread([r["above_32"]["emitted"], r["above_64"]["emitted"]])
    out.append(("seen from above, grid 32/64: spread of foam emitted", s, "(reported)", True))
    for scene in HELDOUT:
        s = spread([r[f"{scene}_{n}"]["emitted"] for n in HELDOUT_GRIDS])
        out.append((f"held-out {scene}, grid 40/60/80: spread of foam emitted", s, "(reported)", True))
    for name, contact in CONTACT_S.items():
        first = r[name]["first_foam_s"]
        out.append((f"{name}: first foam (s) after contact at {contact:.3f} s", -1.0 if first is None else first,
                    f">= {contact - 1 / 30:.3f}", first is not None and first >= contact - 1 / 30))
    worst = max(r, key=lambda k: r[k]["on_wall"])
    out.append((f"foam in a wall's plane, largest share ({worst})", r[worst]["on_wall"], "<= 5%",
                r[worst]["on_wall"] <= 0.05))
    return [{"check": c, "value": v, "target": t, "pass": bool(p), "percent": "%" in t or "spread" in c}
            for c, v, t, p in out]


def markdown(results: dict, table: list[dict], device: str) -> str:
    lines = [f"# Foam defaults ({device}, {SECONDS} s of simulated time per case)", "",
             "| case | water particles | peak foam | foam emitted | foam in a wall's plane | max water speed (m/s) "
             "| frames | wall (s) |",
             "|---|---|---|---|---|---|---|---|"]
    for name, r in results.items():
        lines.append(f"| {name} | {r['water']} | {r['peak_foam']} | {r['emitted']} | {r['on_wall']:.1%} "
                     f"| {r['max_speed']:.2f} | {r['frames']} | {r['wall_s']:.1f} |")
    lines += ["", "| check | value | target | pass |", "|---|---|---|---|"]
    for c in table:
        v = c["value"]
        shown = f"{v:.2%}" if c["percent"] else f"{v:.3g}"
        lines.append(f"| {c['check']} | {shown} | {c['target']} | {'yes' if c['pass'] else 'NO'} |")
    return "\n".join(lines) + "\n"


GRID_SERIES = {
    "dam break, scene camera": {32: "dam_break", 48: "grid_48", 64: "grid_64"},
    "dam break, from above": {32: "above_32", 64: "above_64"},
    **{f"held-out {scene}": {n: f"{scene}_{n}" for n in HELDOUT_GRIDS} for scene in HELDOUT},
}
"""Plotted series: label -> {grid resolution: case}."""


def plot_grids(results: dict, path: Path) -> Path:
    """Foam emitted against the grid resolution, each series over its finest grid's total, with
    the 30% bound of the dam break's target dotted; returns ``path`` (PNG)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.5))
    for label, cases in GRID_SERIES.items():
        grids = sorted(n for n, c in cases.items() if c in results)
        if len(grids) < 2:
            continue
        total = [results[cases[n]]["emitted"] for n in grids]
        ax.plot(grids, [t / max(total[-1], 1) for t in total], marker="o",
                label=f"{label} ({total[-1]:,} at {grids[-1]})")
    ax.axhline(1.0 / 1.3, linestyle=":", color="grey", label="30% below the finest")
    ax.set_xlabel("grid resolution (cells along the longest axis)")
    ax.set_ylabel("foam emitted in 0.6 s / finest grid's")
    ax.set_title("Foam defaults: emission against grid resolution (benchmarks/foam_defaults.py)", fontsize=9)
    ax.grid(True, alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--device", default="cpu")
    p.add_argument("--out", default=str(ROOT / "benchmarks" / "results" / "foam_defaults.json"))
    p.add_argument("--cases", default=",".join(CASES), help="comma-separated case names (default: all)")
    args = p.parse_args(argv)
    from foam_warp.io.atomic import atomic_write_json, atomic_write_text

    results = {}
    for name in args.cases.split(","):
        path, overrides = CASES[name]
        results[name] = run_case(path, overrides, args.device)
        print(name, results[name], flush=True)
    table = checks(results) if set(results) == set(CASES) else []
    out = Path(args.out)
    atomic_write_json(out, {"device": args.device, "seconds": SECONDS, "cases": results, "checks": table})
    atomic_write_text(out.with_suffix(".md"), markdown(results, table, args.device))
    plot_grids(results, out.with_name(out.stem + "_grids.png"))
    print(markdown(results, table, args.device))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
