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
