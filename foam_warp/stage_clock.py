"""Milliseconds per named stage of the frame loop, without synchronising the device by default.

``StageClock(device)`` on CUDA records a pair of timing events (``wp.record_event``) on the
device's stream around each stage and resolves them once per frame (``flush``, after the
frame's statistics readback has synchronised anyway): a stage's time is then the device time
from its first to its last work (host-only work between them counts as the GPU waits for it).
On the CPU, where launches run synchronously, it reads the host clock. ``profile=True`` (the
``--profile`` flag) synchronises the device before and after every stage instead and reads the
host clock: exact per-stage wall times, at one synchronisation per stage. ``format_table`` lays
a summary out for the terminal (``--profile`` prints it at the end of the run).
"""
from __future__ import annotations

import time

import warp as wp


class StageClock:
    """Totals and call counts per stage name (``summary`` is what ``run.json`` reports)."""

    def __init__(self, device, profile: bool = False):
        self.device = wp.get_device(device)
        self.profile = bool(profile)
        self.use_events = self.device.is_cuda and not self.profile
        self.total_ms: dict[str, float] = {}
        self.calls: dict[str, int] = {}
        self._pending: list[tuple[str, wp.Event, wp.Event]] = []
        self._free: list[wp.Event] = []

    def __call__(self, name: str):
        clock = self

        class _Scope:
            def __enter__(self):
                if clock.use_events:
                    self.start = clock._record()
                else:
                    if clock.profile:
                        wp.synchronize_device(clock.device)
                    self.t0 = time.perf_counter()

            def __exit__(self, *exc):
                if clock.use_events:
                    clock._pending.append((name, self.start, clock._record()))
                    return
                if clock.profile:
                    wp.synchronize_device(clock.device)
                clock._add(name, (time.perf_counter() - self.t0) * 1e3)

        return _Scope()

    def _record(self) -> wp.Event:
        event = self._free.pop() if self._free else wp.Event(self.device, enable_timing=True)
        return wp.record_event(event)

    def _add(self, name: str, ms: float) -> None:
        self.total_ms[name] = self.total_ms.get(name, 0.0) + ms
        self.calls[name] = self.calls.get(name, 0) + 1

    def flush(self) -> None:
        """Adds the pending events' times to the totals (waits for the last one: call it once per
        frame, after the frame's readback)."""
        for name, start, end in self._pending:
            self._add(name, wp.get_event_elapsed_time(start, end))
            self._free += (start, end)
        self._pending.clear()

    def summary(self) -> dict:
        self.flush()
        return {
            k: {"total_ms": v, "calls": self.calls[k], "mean_ms": v / self.calls[k]}
            for k, v in self.total_ms.items()
        }


def format_table(timings: dict, beside: tuple[str, ...] = ("writer_thread",)) -> str:
    """``timings`` (stage -> total_ms, calls, mean_ms: ``StageClock.summary`` and the like) as a
    text table, the most costly stage first, with each stage's share of their total; the stages
    ``beside`` ran on another thread, beside the others, and have no share."""
    total = sum(t["total_ms"] for k, t in timings.items() if k not in beside) or 1.0
    width = max([len("stage")] + [len(k) for k in timings])
    lines = [f"{'stage':<{width}}  {'calls':>7}  {'total ms':>11}  {'mean ms':>9}  {'share':>6}"]
    for name, t in sorted(timings.items(), key=lambda kv: (kv[0] in beside, -kv[1]["total_ms"])):
        share = "beside" if name in beside else f"{100.0 * t['total_ms'] / total:5.1f}%"
        lines.append(f"{name:<{width}}  {t['calls']:>7,}  {t['total_ms']:>11,.1f}  {t['mean_ms']:>9.3f}  {share:>6}")
    return "\n".join(lines)
