"""The benchmark harness: ``python -m benchmarks.run --device cpu|cuda --suite quick|full|paper --out results.json``.

Runs every case of the suite (``benchmarks.suites``) on one device, each after warm-up with
device synchronisation around every timed call, and records median/min/max milliseconds, the
sizes, the physical floor (``benchmarks.floor``), the peers measured in the same run
(``benchmarks.peers``) and the yardsticks and targets where they apply; the device name and the
versions of everything involved go beside them. A case that fails records its error and the suite
goes on. The JSON is rewritten after every case (a run cut short keeps what it measured;
``--resume`` runs only the cases missing from it); at the end ``results.md`` and the PNG sweep
plots are written beside it (``benchmarks.report``).
"""
from __future__ import annotations

import argparse
import gc
import json
import math
import os
import platform
import re
import subprocess
import sys
import time
import traceback
from datetime import datetime, timezone
from pathlib import Path

import numpy as np
import warp as wp

from foam_warp.io.atomic import atomic_write_json

SCHEMA = 1


def json_safe(value):
    """``value`` with NumPy scalars and arrays, tuples, paths and non-finite floats made JSON-safe."""
    if isinstance(value, dict):
        return {str(k): json_safe(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [json_safe(v) for v in value]
    if isinstance(value, np.ndarray):
        return json_safe(value.tolist())
    if isinstance(value, np.generic):
        return json_safe(value.item())
    if isinstance(value, float) and not math.isfinite(value):
        return str(value)
    if isinstance(value, (str, int, float, bool)) or value is None:
        return value
    return str(value)


def write_json(path: Path, data: dict) -> None:
    """Writes ``data`` to ``path`` atomically (``foam_warp.io.atomic``), non-finite numbers as strings."""
    atomic_write_json(path, json_safe(data), indent=1)


def _version(module: str) -> str | None:
    try:
        mod = __import__(module)
    except Exception:
        return None
    return getattr(mod, "__version__", "installed")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor() or "unknown"


def _git() -> dict:
    root = Path(__file__).resolve().parents[1]
    try:
        commit = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                timeout=10).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                               capture_output=True, text=True, timeout=10).stdout.strip()
        return {"commit": commit or None, "dirty": bool(dirty)}
    except (OSError, subprocess.SubprocessError):
        return {"commit": None, "dirty": None}


def environment(device) -> dict:
    """Device, host and versions of a run."""
    device = wp.get_device(device)
    dev = {"alias": device.alias, "name": device.name, "is_cuda": device.is_cuda}
    versions = {"python": platform.python_version(), "warp": wp.__version__, "numpy": np.__version__,
                "scipy": _version("scipy"), "pyamg": _version("pyamg"), "torch": _version("torch")}
    try:
        from pxr import Usd

        versions["usd"] = ".".join(str(v) for v in Usd.GetVersion())
    except ImportError:
        versions["usd"] = None
    toolkit = wp.get_cuda_toolkit_version()
    versions["warp_cuda_toolkit"] = ".".join(map(str, toolkit)) if toolkit else None
    if device.is_cuda:
        driver = wp.get_cuda_driver_version()
        versions["cuda_driver"] = ".".join(map(str, driver)) if isinstance(driver, tuple) else driver
        versions["cupy"] = _version("cupy")
        dev.update(arch=device.arch, sm_count=getattr(device, "sm_count", None),
                   total_memory_GiB=device.total_memory / 2**30)
        try:
            import torch

            versions["torch_cuda"] = torch.version.cuda
            dev["torch_name"] = torch.cuda.get_device_name(device.ordinal)
        except Exception as e:
            dev["torch_name"] = f"unavailable ({type(e).__name__})"
    try:
        affinity = len(os.sched_getaffinity(0))
    except AttributeError:
        affinity = os.cpu_count()
    host = {"platform": platform.platform(), "cpu": _cpu_model(), "cpu_count": os.cpu_count(),
            "cpus_usable": affinity, "load_average": list(os.getloadavg()) if hasattr(os, "getloadavg") else None}
    return {"device": dev, "host": host, "versions": versions, "git": _git()}


def _glob(pattern: str) -> re.Pattern:
    """``*`` and ``?`` wildcards; everything else, brackets of case names included, literal."""
    return re.compile("".join(".*" if ch == "*" else "." if ch == "?" else re.escape(ch) for ch in pattern))


def select(cases, patterns: str | None):
    """Cases whose name or stage matches one of the comma-separated ``patterns`` (``*``, ``?``).

    Commas inside brackets belong to a case name (``splat[particles=10000,map=400x300]``)."""
    if not patterns:
        return list(cases)
    pats, depth, cur = [], 0, ""
    for ch in patterns:
        depth += (ch == "[") - (ch == "]")
        if ch == "," and depth == 0:
            pats.append(cur)
            cur = ""
        else:
            cur += ch
    pats = [_glob(p.strip()) for p in pats + [cur] if p.strip()]
    return [c for c in cases if any(p.fullmatch(c.name) or p.fullmatch(c.stage) for p in pats)]


def _timing_of(record: dict) -> dict:
    return {k: record[k] for k in ("median_ms", "min_ms", "max_ms") if k in record} | {
        "repeat": record.get("repeat", record.get("repeats"))}


def _compare(case, result: dict) -> None:
    """Adds the yardstick ratio and the target verdict of ``case`` to its ``result``."""
    record = result["record"]
    if case.yardstick:
        y = dict(case.yardstick)
        ours = result.get("median_ms")
        if y.get("per") == "iteration" and record.get("iterations"):
            ours = ours / record["iterations"]
            y["ours_ms"] = ours
        if ours and y.get("median_ms"):
            y["ours_over_yardstick"] = ours / y["median_ms"]
        result["yardstick"] = y
    if case.target_ms is not None:
        measured = record.get(case.target_of)
        t = {"target_ms": case.target_ms, "of": case.target_of, "measured_ms": measured}
        if measured is not None:
            t["met"] = measured <= case.target_ms
            t["missed_by_ms"] = max(0.0, measured - case.target_ms)
            t["measured_over_target"] = measured / case.target_ms
        if case.stage == "frame" or case.stage.startswith("frame_"):
            stages = record.get("stages_ms") or {}
            if stages:
                t["slowest_stage"] = max(stages, key=stages.get)
        result["target"] = t


def run_case(case, bandwidth: dict | None, with_peers: bool = True) -> dict:
    """Runs one case and returns its result entry; errors are caught and recorded."""
    from .floor import floor

    result = {"name": case.name, "stage": case.stage, "params": case.params, "axis": case.axis, "x": case.x}
    t0 = time.perf_counter()
    try:
        record = case.run()
        result.update(status="ok", record=record, **_timing_of(record))
    except Exception as e:
        result.update(status="error", error=f"{type(e).__name__}: {e}", traceback=traceback.format_exc(limit=8))
        if case.target_ms is not None:
            result["target"] = {"target_ms": case.target_ms, "of": case.target_of, "measured_ms": None}
        result["wall_s"] = time.perf_counter() - t0
        return result
    result["floor"] = floor(case.stage, record, bandwidth.get("GB_s") if bandwidth else None)
    if with_peers and case.peers is not None:
        try:
            result["peers"] = case.peers(record)
        except Exception as e:
            result["peers"] = [{"peer": "peers", "error": f"{type(e).__name__}: {e}",
                                "traceback": traceback.format_exc(limit=8)}]
    _compare(case, result)
    result["wall_s"] = time.perf_counter() - t0
    return result


def _release(device) -> None:
    gc.collect()
    if device.is_cuda:
        wp.synchronize_device(device)
        if "torch" in sys.modules:
            import torch

            torch.cuda.empty_cache()


def main(argv=None) -> dict:
    parser = argparse.ArgumentParser(prog="python -m benchmarks.run", description=__doc__.splitlines()[0])
    parser.add_argument("--device", default="cpu", help="cpu, cuda or cuda:N")
    parser.add_argument("--suite", default="quick", choices=("test", "quick", "full", "paper"))
    parser.add_argument("--out", default="results.json", help="results JSON; results.md and plots go beside it")
    parser.add_argument("--cases", default=None, help="comma-separated patterns (* and ? wildcards) over case "
                                                      "names or stages, e.g. 'pressure*,splat[particles=10000,*'")
    parser.add_argument("--list", action="store_true", help="list the suite's cases and exit")
    parser.add_argument("--no-peers", action="store_true", help="skip the peers")
    parser.add_argument("--no-plots", action="store_true", help="write the markdown summary without plots")
    parser.add_argument("--resume", action="store_true",
                        help="keep the successful cases already in --out (same suite and device) and run the rest")
    args = parser.parse_args(argv)

    wp.config.log_level = wp.LOG_WARNING
    wp.init()
    if args.device.startswith("cuda") and not wp.is_cuda_available():
        parser.error("--device cuda: Warp finds no CUDA device here")
    device = wp.get_device(args.device)

    from .floor import measure_bandwidth
    from .report import write_report
    from .suites import build_cases

    cases = select(build_cases(args.suite, device), args.cases)
    if args.list:
        for c in cases:
            print(c.name)
        return {}

    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    kept = {}
    if args.resume and out.exists():
        old = json.loads(out.read_text())
        if old.get("suite") == args.suite and old.get("device", {}).get("name") == device.name:
            kept = {c["name"]: c for c in old.get("cases", []) if c.get("status") == "ok"}

    started = time.perf_counter()
    results = {"schema": SCHEMA, "suite": args.suite, "argv": sys.argv[1:] if argv is None else list(argv),
               "started": datetime.now(timezone.utc).isoformat(timespec="seconds"), **environment(device),
               "cases": []}
    try:
        results["bandwidth"] = measure_bandwidth(device)
    except Exception as e:
        results["bandwidth"] = {"error": f"{type(e).__name__}: {e}"}
    bandwidth = results["bandwidth"] if "GB_s" in results["bandwidth"] else None

    from tqdm import tqdm

    bar = tqdm(cases, unit="case", file=sys.stderr, dynamic_ncols=True)
    for case in bar:
        bar.set_description(case.name)
        if case.name in kept:
            results["cases"].append(kept[case.name])
            continue
        result = run_case(case, bandwidth, with_peers=not args.no_peers)
        results["cases"].append(result)
        if result["status"] == "ok":
            bar.write(f"{case.name}: {result.get('median_ms', float('nan')):.3f} ms "
                      f"(min {result.get('min_ms', float('nan')):.3f}, max {result.get('max_ms', float('nan')):.3f})")
        else:
            bar.write(f"{case.name}: FAILED {result['error']}")
        results["wall_s"] = time.perf_counter() - started
        write_json(out, results)
        _release(device)
    results["wall_s"] = time.perf_counter() - started
    results["finished"] = datetime.now(timezone.utc).isoformat(timespec="seconds")
    write_json(out, results)
    md = write_report(json.loads(out.read_text()), out.with_suffix(".md"), plots=not args.no_plots)
    failed = [c["name"] for c in results["cases"] if c.get("status") != "ok"]
    print(f"{len(results['cases'])} cases in {results['wall_s']:.1f} s, {len(failed)} failed; wrote {out} and {md}")
    return results


if __name__ == "__main__":
    main()
