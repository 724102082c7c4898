"""Benchmark results JSON -> markdown summary and PNG sweep plots.

``python -m benchmarks.report results.json`` writes ``results.md`` and ``results_particles.png``,
``results_grid.png`` beside it (the harness does the same at the end of a run). Columns:
median/min/max of the timed repetitions in ms; ``floor`` the bytes the stage must move over the
measured copy bandwidth (``benchmarks.floor``) and ``x floor`` the measured/floor ratio; ``peer
speedup`` peer time / our time (above 1: ours is faster).
"""
from __future__ import annotations

import argparse
import json
from pathlib import Path

from foam_warp.io.atomic import atomic_write_json, atomic_write_text


def emit_json(result: dict, out: str | Path | None) -> None:
    """Prints a benchmark's result as JSON and, when ``out`` is given, writes it there atomically
    (the stand-alone benchmarks' ``--out``)."""
    print(json.dumps(result, indent=2))
    if out:
        Path(out).parent.mkdir(parents=True, exist_ok=True)
        atomic_write_json(out, result)


def fmt(v, digits: int = 3) -> str:
    """A time or ratio with about ``digits`` significant digits; '' for None."""
    if v is None or isinstance(v, str):
        return "" if v is None else v
    v = float(v)
    if v == 0:
        return "0"
    if abs(v) >= 10 ** digits:
        return f"{v:.0f}"
    return f"{v:.{digits}g}"


def _params(c: dict) -> str:
    return ", ".join(f"{k}={v}" for k, v in (c.get("params") or {}).items())


def _check_text(check: dict | None) -> str:
    if not check:
        return ""
    verdict = ""
    if "same_answer" in check:
        verdict = "same answer: " if check["same_answer"] else "**DIFFERENT ANSWER**: "
    return verdict + _check_numbers(check)


def _check_numbers(check: dict) -> str:
    if "relative_difference" in check:
        met = ""
        if "ours_meets_tolerance" in check:
            met = (f"; tolerance met (within 2x): ours {'yes' if check['ours_meets_tolerance'] else 'no'}, "
                   f"peer {'yes' if check['peer_meets_tolerance'] else 'no'}")
        return (f"rel. diff {fmt(check['relative_difference'], 2)}; rel. residual ours "
                f"{fmt(check['ours_relative_residual'], 2)}, peer {fmt(check['peer_relative_residual'], 2)} "
                f"(tol {fmt(check['tolerance'], 2)}){met}")
    if "coverage_mismatch" in check:
        within = ""
        if "within_1e-5_fraction" in check:
            within = (f" (allowed {fmt(check['max_allowed'], 2)}); within 1e-5: "
                      f"{100 * check['within_1e-5_fraction']:.2f}%")
        return (f"coverage mismatch {check['coverage_mismatch']}/{check['nodes']} nodes; max abs depth diff "
                f"{fmt(check['max_abs_difference'], 2)}{within}; exactly equal {100 * check['exactly_equal_fraction']:.1f}%")
    return json.dumps({k: v for k, v in check.items() if k != "same_answer"})


def _peer_speedups(c: dict) -> str:
    parts = []
    for p in c.get("peers") or []:
        name = p.get("peer", "peer").split(" (")[0]
        if "speedup" in p:
            parts.append(f"{name}: {fmt(p['speedup'])}x")
        elif "skipped" in p:
            parts.append(f"{name}: skipped")
        elif "error" in p:
            parts.append(f"{name}: error")
    return "; ".join(parts)


def _header(r: dict) -> list[str]:
    dev, host, ver = r.get("device", {}), r.get("host", {}), r.get("versions", {})
    name = dev.get("name", "?")
    if dev.get("torch_name") and dev["torch_name"] != name:
        name += f" ({dev['torch_name']})"
    lines = [f"# Benchmarks: suite `{r.get('suite')}` on {dev.get('alias', '?')} — {name}", ""]
    lines.append(f"- Host: {host.get('cpu')} ({host.get('cpus_usable')} of {host.get('cpu_count')} CPUs usable; "
                 f"load average at start {', '.join(fmt(x, 2) for x in host.get('load_average') or [])}), "
                 f"{host.get('platform')}")
    if dev.get("is_cuda"):
        lines.append(f"- GPU: {dev.get('arch') and 'sm_' + str(dev['arch'])}, {dev.get('sm_count')} SMs, "
                     f"{fmt(dev.get('total_memory_GiB'))} GiB")
    lines.append("- Versions: " + ", ".join(f"{k} {v}" for k, v in ver.items() if v))
    git = r.get("git") or {}
    if git.get("commit"):
        lines.append(f"- Commit: `{git['commit'][:12]}`{' (uncommitted changes)' if git.get('dirty') else ''}")
    lines.append(f"- Started {r.get('started')}, {fmt(r.get('wall_s'))} s in all")
    bw = r.get("bandwidth") or {}
    if "GB_s" in bw:
        lines.append(f"- Copy bandwidth: {fmt(bw['GB_s'])} GB/s (best {fmt(bw['GB_s_best'])}; {bw['method']}, "
                     f"bytes read + written)")
        if dev.get("is_cuda"):
            from .suites import CUDA_YARDSTICKS

            y = CUDA_YARDSTICKS["copy"]
            lines[-1] += f"; yardstick {fmt(y['GB_s'])} GB/s ({y['what']})"
    elif bw:
        lines.append(f"- Copy bandwidth: not measured ({bw.get('error')})")
    lines.append("")
    return lines


def _cases_table(cases: list[dict]) -> list[str]:
    lines = ["## Cases", "",
             "| case | size | median ms | min ms | max ms | floor ms | x floor | peer speedup |",
             "|---|---|---:|---:|---:|---:|---:|---|"]
    for c in cases:
        if c.get("status") != "ok":
            lines.append(f"| {c['stage']} | {_params(c)} | failed | | | | | |")
            continue
        f = c.get("floor") or {}
        lines.append(f"| {c['stage']} | {_params(c)} | {fmt(c.get('median_ms'))} | {fmt(c.get('min_ms'))} | "
                     f"{fmt(c.get('max_ms'))} | {fmt(f.get('floor_ms'))} | {fmt(f.get('ratio'))} | "
                     f"{_peer_speedups(c)} |")
    return lines + [""]


def _peers_table(cases: list[dict]) -> list[str]:
    rows = []
    for c in cases:
        for p in c.get("peers") or []:
            if "skipped" in p or "error" in p:
                rows.append(f"| {c['name']} | {p.get('peer')} | | {fmt(c.get('median_ms'))} | | "
                            f"{'skipped: ' + p['skipped'] if 'skipped' in p else 'error: ' + p['error']} |")
                continue
            extra = _check_text(p.get("check"))
            if "iterations" in p:
                ours_it = (c.get("record") or {}).get("iterations")
                extra = f"iterations ours {ours_it}, peer {p['iterations']}; " + extra
            if "setup_ms" in p:
                extra += f"; peer setup {fmt(p['setup_ms'])} ms (not in its time)"
            if p.get("note"):
                extra += ("; " if extra else "") + p["note"]
            rows.append(f"| {c['name']} | {p.get('peer')} | {fmt(p.get('median_ms'))} | {fmt(c.get('median_ms'))} | "
                        f"{fmt(p.get('speedup'))} | {extra} |")
    if not rows:
        return []
    return ["## Peers (same run, same input)", "",
            "speedup = peer time / our time (above 1: ours is faster).", "",
            "| case | peer | peer ms | ours ms | speedup | check |", "|---|---|---:|---:|---:|---|"] + rows + [""]


def _targets_table(cases: list[dict]) -> list[str]:
    rows = []
    for c in cases:
        t = c.get("target")
        if not t:
            continue
        if t.get("measured_ms") is None:
            verdict = "not measured" + (" (the case failed)" if c.get("status") != "ok" else "")
        elif t["met"]:
            verdict = "met"
        else:
            verdict = f"missed by {fmt(t['missed_by_ms'])} ms ({fmt(t['measured_over_target'])}x the target)"
        if t.get("slowest_stage"):
            stages = (c.get("record") or {}).get("stages_ms") or {}
            verdict += f"; slowest stage {t['slowest_stage']} ({fmt(stages.get(t['slowest_stage']))} ms per call)"
        rows.append(f"| {c['name']} | {t['of']} | {fmt(t['target_ms'])} | {fmt(t.get('measured_ms'))} | {verdict} |")
    if not rows:
        return []
    return ["## Targets (issue 6, paper scale)", "", "| case | measure | target ms | measured ms | verdict |",
            "|---|---|---:|---:|---|"] + rows + [""]


def _yardsticks_table(r: dict, cases: list[dict]) -> list[str]:
    rows = []
    for c in cases:
        y = c.get("yardstick")
        if not y:
            continue
        ours = y.get("ours_ms", c.get("median_ms"))
        rows.append(f"| {c['name']} | {y['what']} | {fmt(y.get('median_ms'))} | {fmt(ours)} | "
                    f"{fmt(y.get('ours_over_yardstick'))} |")
    if not rows:
        return []
    return ["## Yardsticks", "", "ours/yardstick above 1: slower than the yardstick.", "",
            "| case | yardstick | yardstick ms | ours ms | ours/yardstick |", "|---|---|---:|---:|---:|"] + rows + [""]


def _iteration_range(iterations) -> str:
    """'min-max' of the pressure iterations of the timed frames (a list per frame or a number)."""
    flat = []
    for item in iterations or []:
        flat.extend(item if isinstance(item, list) else [item])
    flat = [int(i) for i in flat if i is not None]
    if not flat:
        return ""
    return str(flat[0]) if min(flat) == max(flat) else f"{min(flat)}-{max(flat)}"


def _frames_table(cases: list[dict]) -> list[str]:
    frames = [c for c in cases if c.get("status") == "ok" and c["stage"].startswith("frame")]
    if not frames:
        return []
    stages = sorted({k for c in frames for k in (c["record"].get("stages_ms") or {})})
    lines = ["## Whole frames", "",
             "Stage columns: mean ms per call of the simulation's stage clock over the timed frames.", "",
             "| case | particles | foam | steps/frame | ms/frame | ms/step | pressure it. | "
             + " | ".join(stages) + " |",
             "|---|---:|---:|---:|---:|---:|---|" + "---:|" * len(stages)]
    for c in frames:
        rec = c["record"]
        st = rec.get("stages_ms") or {}
        lines.append(f"| {c['name']} | {rec.get('particles')} | {fmt(rec.get('foam_count'))} | "
                     f"{rec.get('steps_per_frame')} | {fmt(c.get('median_ms'))} | {fmt(rec.get('ms_per_step'))} | "
                     f"{_iteration_range(rec.get('pressure_iterations'))} | "
                     + " | ".join(fmt(st.get(s)) for s in stages) + " |")
    return lines + [""]


def _failures(cases: list[dict]) -> list[str]:
    failed = [c for c in cases if c.get("status") != "ok"]
    peer_errors = [(c, p) for c in cases for p in c.get("peers") or [] if "error" in p]
    if not failed and not peer_errors:
        return []
    lines = [f"## Failures ({len(failed)} cases, {len(peer_errors)} peers)", ""]
    for c in failed:
        lines.append(f"- `{c['name']}`: {c.get('error')}")
    for c, p in peer_errors:
        lines.append(f"- peer {p.get('peer')} of `{c['name']}`: {p['error']}")
    return lines + [""]


def plot(r: dict, axis: str, path: Path) -> Path | None:
    """Median time (min-max bars) against ``axis`` ("particles" or "grid") per stage, log-log, with
    the floor dashed; returns the PNG path, or None when no case of the run sits on that axis."""
    series = {}
    for c in r.get("cases", []):
        if c.get("status") == "ok" and c.get("axis") == axis and c.get("median_ms"):
            series.setdefault(c["stage"], []).append(c)
    series = {k: sorted(v, key=lambda c: c["x"]) for k, v in series.items() if len(v) >= 1}
    if not series:
        return None
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 5.5))
    for i, (stage, cs) in enumerate(sorted(series.items())):
        color = f"C{i % 10}"
        x = [c["x"] ** 3 if axis == "grid" else c["x"] for c in cs]
        med = [c["median_ms"] for c in cs]
        lo = [m - c.get("min_ms", m) for m, c in zip(med, cs)]
        hi = [c.get("max_ms", m) - m for m, c in zip(med, cs)]
        ax.errorbar(x, med, yerr=[lo, hi], marker="o", capsize=3, color=color, label=stage)
        fl = [(xx, c["floor"]["floor_ms"]) for xx, c in zip(x, cs) if (c.get("floor") or {}).get("floor_ms")]
        if fl:
            ax.plot(*zip(*fl), linestyle="--", color=color, alpha=0.6, linewidth=1)
        peer_lines = {}
        for xx, c in zip(x, cs):
            for p in c.get("peers") or []:
                if p.get("median_ms"):
                    peer_lines.setdefault(p["peer"].split(" (")[0], []).append((xx, p["median_ms"]))
        for j, (peer, pts) in enumerate(sorted(peer_lines.items())):
            ax.plot(*zip(*pts), linestyle=":", marker="xv^s"[j % 4], color=color, alpha=0.8,
                    label=f"{stage} peer: {peer}")
    ax.set_xscale("log")
    ax.set_yscale("log")
    dev = r.get("device", {})
    ax.set_title(f"{dev.get('name', '')} ({dev.get('alias', '')}), suite {r.get('suite')}; "
                 "dashed: bandwidth floor, dotted: peers")
    if axis == "grid":
        ax.set_xlabel("grid cells (res^3)")
        ticks = sorted({c["x"] for cs in series.values() for c in cs})
        ax.set_xticks([t**3 for t in ticks], [f"{t}^3" for t in ticks])
        ax.minorticks_off()
    else:
        ax.set_xlabel("particles (water; foam for foam_advect)")
    ax.set_ylabel("time per call (ms), median with min-max")
    ax.grid(True, which="both", alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def write_report(r: dict, md_path, plots: bool = True) -> Path:
    """Writes the markdown summary of results ``r`` (and the sweep plots) to ``md_path``."""
    md_path = Path(md_path)
    cases = r.get("cases", [])
    lines = _header(r)
    ok = sum(1 for c in cases if c.get("status") == "ok")
    lines += [f"{ok} of {len(cases)} cases ran.", ""]
    lines += _failures(cases) + _targets_table(cases) + _cases_table(cases) + _peers_table(cases)
    lines += _yardsticks_table(r, cases) + _frames_table(cases)
    if plots:
        figs = []
        for axis in ("particles", "grid"):
            p = plot(r, axis, md_path.with_name(f"{md_path.stem}_{axis}.png"))
            if p is not None:
                figs.append(f"![time against {axis}]({p.name})")
        if figs:
            lines += ["## Sweeps", ""] + [f + "\n" for f in figs]
    atomic_write_text(md_path, "\n".join(lines))
    return md_path


def main(argv=None) -> None:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.report", description=__doc__.splitlines()[0])
    parser.add_argument("results", help="results JSON written by benchmarks.run")
    parser.add_argument("--md", default=None, help="markdown path (default: beside the JSON, .md)")
    parser.add_argument("--no-plots", action="store_true")
    args = parser.parse_args(argv)
    path = Path(args.results)
    md = write_report(json.loads(path.read_text()), args.md or path.with_suffix(".md"), plots=not args.no_plots)
    print(md)


if __name__ == "__main__":
    main()
