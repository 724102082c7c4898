"""CUDA graphs of the frame loop's device work: captured once per key, then replayed.

``GraphCache.run(key, fn)`` is the one place the simulation captures graphs (the water step with
whatever the caller adds to it, or any stage written to be capturable: fixed launch sizes, no
host reads, everything that changes between calls in device arrays). On a CUDA device with
conditional graph nodes (CUDA 12.4+, needed by the step's substep loop and the pressure solve's
convergence loop) the first call of a key runs ``fn`` eagerly, which loads every module it
launches (a capture must not load modules), the second captures it and launches the graph, and
every later call only launches it. Elsewhere (the CPU, or ``enabled=False``) it calls ``fn``.
A capture that fails (a driver without nested conditional nodes, say) costs one warning on stderr
and turns the graphs off: ``fn`` runs eagerly from then on, with the same results (a capture
records the work without running it, so nothing ran twice).
"""
from __future__ import annotations

import sys
from typing import Callable, Hashable

import warp as wp


class GraphCache:
    """Graphs by key on one device (see the module docstring). ``supported``: this device can
    capture them; ``enabled``: they are used (set it False to launch everything eagerly)."""

    def __init__(self, device, enabled: bool = True):
        self.device = wp.get_device(device)
        self.supported = self.device.is_cuda and wp.is_conditional_graph_supported()
        self.enabled = bool(enabled) and self.supported
        self._graphs: dict[Hashable, wp.Graph] = {}
        self._warm: set[Hashable] = set()

    def run(self, key: Hashable, fn: Callable[[], None]) -> None:
        """Runs ``fn()`` (see the module docstring: eager, captured, or replayed)."""
        if not self.enabled or self.device.is_capturing:
            fn()
            return
        graph = self._graphs.get(key)
        if graph is None:
            if key not in self._warm:
                fn()
                self._warm.add(key)
                return
            try:
                # thread-local: the writer thread waits on its copies' events during the capture
                with wp.ScopedCapture(device=self.device, force_module_load=False,
                                      capture_mode=wp.CaptureMode.THREAD_LOCAL) as capture:
                    fn()
            except Exception as e:  # the work was recorded, not run: run it eagerly, now and later
                print(f"warning: CUDA graph capture of {key[0] if isinstance(key, tuple) else key} failed "
                      f"({type(e).__name__}: {e}); running without graphs", file=sys.stderr)
                self.enabled = False
                fn()
                return
            graph = self._graphs[key] = capture.graph
        wp.capture_launch(graph)

    def __len__(self) -> int:
        """Graphs captured so far."""
        return len(self._graphs)
