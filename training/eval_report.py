"""The evaluation's report (``training.evaluate``): REPORT_DIR/report.md with tables, findings, the
issue-14 criteria and PNG plots, and REPORT_DIR/results.json.

The criteria (issue 14), per scene for every network method (``network`` and each
``network_NAME`` of ``--variant``), against the other methods of the same scene:

- flicker: the pooled flicker variance is below the adaptive filter's;
- foam: the mean foam count is 95% to 110% of the adaptive filter's;
- MSE D and MSE Z: below the binomial filter's and below DnCNN's (when dncnn was evaluated).

A criterion whose reference method was not evaluated on the scene (or whose value is not a
number) does not hold. :func:`criteria` computes them from ``MethodResult.summary()`` dicts.
"""
from __future__ import annotations

import json
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from training.evaluate import MethodResult

FOAM_RANGE = (0.95, 1.10)  # mean foam as a share of the adaptive filter's


def _criterion(name: str, value: float, bound, relation: str, ref: str) -> dict:
    """One check: value relation bound (relation "<" or "in"; bound a number or a (lo, hi) pair)."""
    ok = False
    if bound is not None and value is not None and not (isinstance(value, float) and math.isnan(value)):
        if relation == "<":
            ok = not math.isnan(bound) and value < bound
        else:
            ok = bound[0] <= value <= bound[1]
    return {"name": name, "value": value, "bound": bound, "relation": relation, "reference": ref, "pass": bool(ok)}


def criteria(summaries: list[dict]) -> list[dict]:
    """The issue-14 criteria per (scene, network method) from MethodResult summaries.

    Returns one dict per pair: scene, method, checks (name, value, bound, relation, reference,
    pass) and all_pass. Methods checked: network and network_* (not dncnn, a baseline)."""
    by = {(s["scene"], s["method"]): s for s in summaries}
    out = []
    for s in summaries:
        m, sc = s["method"], s["scene"]
        if not (m == "network" or m.startswith("network_")):
            continue
        ada, bino, dn = by.get((sc, "adaptive")), by.get((sc, "binomial")), by.get((sc, "dncnn"))
        checks = [_criterion("flicker_var", s["flicker_var"], ada["flicker_var"] if ada else None, "<", "adaptive")]
        share = None
        if ada and ada["foam_mean"] > 0:
            share = s["foam_mean"] / ada["foam_mean"]
        checks.append(_criterion("foam_share", share if ada else None, FOAM_RANGE if ada else None, "in", "adaptive"))
        for ch in ("mse_d", "mse_z"):
            checks.append(_criterion(ch, s[ch], bino[ch] if bino else None, "<", "binomial"))
            if dn:
                checks.append(_criterion(ch, s[ch], dn[ch], "<", "dncnn"))
        out.append({"scene": sc, "method": m, "checks": checks, "all_pass": all(c["pass"] for c in checks)})
    return out


def criteria_verdicts(crit: list[dict]) -> dict[str, bool]:
    """Per network method: do all criteria hold on every scene it ran on?"""
    verdict: dict[str, bool] = {}
    for c in crit:
        verdict[c["method"]] = verdict.get(c["method"], True) and c["all_pass"]
    return verdict


def _check_cell(c: dict) -> str:
    mark = "pass" if c["pass"] else "FAIL"
    if c["name"] == "foam_share":
        if c["bound"] is None:
            return "no adaptive run: FAIL"
        if c["value"] is None:
            return "adaptive has no foam: FAIL"
        return f"{100 * c['value']:.1f}% in {100 * c['bound'][0]:.0f}-{100 * c['bound'][1]:.0f}%: {mark}"
    if c["bound"] is None:
        return f"{_fmt(c['value'])}, no {c['reference']} run: FAIL"
    return f"{_fmt(c['value'])} < {_fmt(c['bound'])}: {mark}"


_CRIT_HEAD = {("flicker_var", "adaptive"): "flicker var < adaptive", ("foam_share", "adaptive"): "foam mean vs adaptive",
              ("mse_d", "binomial"): "MSE D < binomial", ("mse_d", "dncnn"): "MSE D < dncnn",
              ("mse_z", "binomial"): "MSE Z < binomial", ("mse_z", "dncnn"): "MSE Z < dncnn"}


def criteria_table(crit: list[dict]) -> list[str]:
    """Markdown table of one scene's criteria, one row per network method."""
    if not crit:
        return []
    keys = [(c["name"], c["reference"]) for c in max(crit, key=lambda r: len(r["checks"]))["checks"]]
    lines = ["| method | " + " | ".join(_CRIT_HEAD[k] for k in keys) + " | all |", "|" + "---|" * (len(keys) + 2)]
    for row in crit:
        cells = {(c["name"], c["reference"]): _check_cell(c) for c in row["checks"]}
        lines.append(f"| {row['method']} | " + " | ".join(cells.get(k, "-") for k in keys)
                     + f" | {'pass' if row['all_pass'] else 'FAIL'} |")
    return lines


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
    crit = criteria(summaries)
    verdicts = criteria_verdicts(crit)
    if crit:
        lines += ["", "## Criteria (issue 14)", "",
                  "Flicker variance below the adaptive filter's; mean foam 95-110% of the adaptive filter's; "
                  "MSE of D and of Z below the binomial filter's and below DnCNN's (when evaluated).", ""]
        lines += [f"- {m}: all criteria hold on every scene: {'yes' if ok else 'no'}" for m, ok in verdicts.items()]
    for sc in sorted({s["scene"] for s in summaries}):
        lines += ["", f"## {sc}", ""]
        lines += _table([s for s in summaries if s["scene"] == sc], adaptive_foam)
        scene_crit = [c for c in crit if c["scene"] == sc]
        if scene_crit:
            lines += ["", f"Criteria on {sc}:", ""] + criteria_table(scene_crit)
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
        "info": info, "summaries": summaries, "criteria": crit, "criteria_all_scenes": verdicts,
        "per_frame": [{"scene": r.scene, "method": r.method, "mse_d": r.mse_d, "mse_z": r.mse_z,
                       "psnr_d": r.psnr_d, "psnr_z": r.psnr_z, "foam": r.foam,
                       "flicker": r.flicker_series} for r in results]}), indent=1))
    return path
