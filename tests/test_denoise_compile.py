"""MapDenoiser with a compiled network (``compile_mode``): the same maps as eager, and a fallback
when compiling fails."""
import numpy as np
import pytest
import torch

from foam_warp.denoise.infer import MapDenoiser, denoise_arrays
from test_denoise import _Maps, _maps, _perturbed, _tiny_unet, assert_matches_eager
from test_denoise_half import _tiny_half

torch.set_num_threads(1)


@pytest.mark.parametrize("net", ["unet", "half"])
def test_compiled_network_gives_the_eager_maps(device, net):
    model = _perturbed(_tiny_unet(d_scale=1.5, res_scale_d=0.3, res_scale_z=0.02) if net == "unet" else
                       _tiny_half(d_scale=1.5, res_scale_d=0.3, res_scale_z=0.02)).eval()
    D, Z, M = _maps(30, 41, seed=5)
    maps = _Maps(D, Z, M, device)
    den = MapDenoiser(model, device, compile_mode="default")
    for _ in range(2):  # on CUDA: compile and capture, then replay
        den(maps)
    assert den.compiled
    assert_matches_eager(den, model, maps, D, Z, M)


class _FailsToCompile(torch.nn.Module):
    """What torch.compile returns where compiling cannot work (no compiler, no Triton): the error
    comes at the first call."""

    def __init__(self, model):
        super().__init__()
        self._orig_mod = model
        self.config = model.config

    def forward(self, x):
        raise RuntimeError("no working compiler")


def test_failed_compilation_warns_and_runs_the_network_uncompiled(monkeypatch):
    monkeypatch.setattr(torch, "compile", lambda model, **kw: _FailsToCompile(model))
    model = _perturbed(_tiny_unet()).eval()
    D, Z, M = _maps(20, 24)
    maps = _Maps(D, Z, M, "cpu")
    den = MapDenoiser(model, "cpu", compile_mode="default")
    with pytest.warns(RuntimeWarning, match="torch.compile failed .*no working compiler"):
        den(maps)
    assert not den.compiled
    with torch.no_grad():
        ref_D = denoise_arrays(model, D, Z, M)[0]
    c = M.numpy() > 0
    np.testing.assert_allclose(maps.accel_f.numpy()[c], ref_D.numpy()[c], rtol=1e-5, atol=1e-6)
