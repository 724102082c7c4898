"""Shared fixtures: every Warp test runs on ``cpu`` and on ``cuda:0`` when present.

Where Warp cannot compile for the CPU (an install without its ``warp-clang`` library, as on some
GPU hosts), the ``cpu`` cases skip, and so does any other test at its first CPU kernel load
(a test that uses the CPU without the ``device`` fixture), so that a CUDA run reaches its end.
"""
import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING
wp.init()

CPU_COMPILER = wp.is_cpu_available()
"""Whether Warp loaded its CPU compiler (``warp-clang``): without it no kernel builds for the CPU."""
NO_CPU_COMPILER = "Warp cannot compile for the CPU here (no warp-clang library)"

DEVICES = [pytest.param("cpu", marks=pytest.mark.skipif(not CPU_COMPILER, reason=NO_CPU_COMPILER))] + (
    ["cuda:0"] if wp.is_cuda_available() else [])


def _skip_cpu_kernel_loads() -> None:
    """Makes a CPU kernel load skip the running test instead of failing (or crashing) it."""
    try:
        from warp._src.context import Module
    except ImportError:   # Warp before 1.10
        from warp.context import Module

    load = Module.load

    def load_or_skip(self, device, *args, **kwargs):
        if wp.get_device(device).is_cpu:
            pytest.skip(NO_CPU_COMPILER)
        return load(self, device, *args, **kwargs)

    Module.load = load_or_skip


if not CPU_COMPILER:
    _skip_cpu_kernel_loads()


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param


@pytest.fixture(autouse=True)
def _seeded_torch():
    """Each test starts from the same global torch and NumPy generators, whatever ran before
    (a timed training test consumes a varying number of draws)."""
    import numpy as np
    import torch

    torch.manual_seed(0)
    np.random.seed(0)
