"""Timing helpers shared by every benchmark case: warm-up, synchronisation, medians."""
from __future__ import annotations

import statistics
import time
from typing import Callable

import warp as wp


def measure(fn: Callable[[], object], device=None, warmup: int = 2, repeat: int = 10,
            sync: Callable[[], None] | None = None) -> dict:
    """Times ``fn`` after ``warmup`` calls; each timed call is bracketed by a device synchronisation.

    Returns milliseconds as ``{"median_ms", "min_ms", "max_ms", "repeat"}``.
    """
    if sync is None:
        def sync():
            wp.synchronize_device(device)
    for _ in range(warmup):
        fn()
    sync()
    times = []
    for _ in range(repeat):
        sync()
        t0 = time.perf_counter()
        fn()
        sync()
        times.append((time.perf_counter() - t0) * 1e3)
    return {"median_ms": statistics.median(times), "min_ms": min(times), "max_ms": max(times), "repeat": repeat}


def kernel_breakdown(fn: Callable[[], object], device) -> dict:
    """GPU time and count of every kernel, memset and memcopy of one eager call of ``fn`` (CUDA only).

    Runs ``fn`` once to warm up, then once under ``wp.timing_begin`` (CUDA events around every
    activity, so the total is above the graph-launched time: it shows where the time goes and how
    many launches there are, not what the call costs). Returns ``{"total_ms", "launches",
    "activities": [{"name", "ms", "count"}, ...]}``, largest first."""
    import collections

    fn()
    wp.synchronize_device(device)
    wp.timing_begin(cuda_filter=wp.TIMING_ALL)
    fn()
    results = wp.timing_end()
    agg = collections.defaultdict(lambda: [0, 0.0])
    for r in results:
        agg[r.name][0] += 1
        agg[r.name][1] += r.elapsed
    rows = sorted(({"name": k, "ms": v[1], "count": v[0]} for k, v in agg.items()), key=lambda d: -d["ms"])
    return {"total_ms": sum(r["ms"] for r in rows), "launches": sum(r["count"] for r in rows), "activities": rows}


def print_breakdown(title: str, breakdown: dict, log=print) -> None:
    """One line per activity: ms, share, count."""
    total = breakdown["total_ms"] or 1.0
    log(f"{title}: {breakdown['total_ms']:.3f} ms over {breakdown['launches']} launches (eager, per-activity timing)")
    for r in breakdown["activities"]:
        log(f"  {r['ms']:9.3f} ms {100 * r['ms'] / total:5.1f}%  x{r['count']:<5d} {r['name']}")
