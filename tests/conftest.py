"""Shared fixtures: every Warp test runs on ``cpu`` and on ``cuda:0`` when present."""
import pytest
import warp as wp

wp.config.quiet = True
wp.init()

DEVICES = ["cpu"] + (["cuda:0"] if wp.is_cuda_available() else [])


@pytest.fixture(params=DEVICES)
def device(request):
    return request.param
