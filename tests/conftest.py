"""Shared fixtures: every Warp test runs on ``cpu`` and on ``cuda:0`` when present."""
import pytest
import warp as wp

wp.config.log_level = wp.LOG_WARNING
wp.init()

DEVICES = ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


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
