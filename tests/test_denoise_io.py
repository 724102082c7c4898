"""The denoiser's Warp input/output kernels (kernels/denoise_io.py, denoise/map_io.py) against the
torch reference of model.py (normalize_maps, apply_residual)."""
import math
import subprocess
import sys

import numpy as np
import pytest
import torch
import warp as wp

from child_env import REPO, child_env
from foam_warp.denoise.map_io import MapIO
from foam_warp.denoise.model import apply_residual, network_config, normalize_maps
from test_denoise import _maps

SCALES = dict(d_scale=0.7, res_scale_d=0.3, res_scale_z=0.2)
CONFIGS = {
    "small": network_config("unet", "small", temporal=False, **SCALES),
    "small_temporal": network_config("unet", "small", temporal=True, **SCALES),
    "compact_temporal": network_config("unet", "compact", temporal=True, **SCALES),  # 5 levels: pads to 32
    "compact_half": network_config("unet", "compact_half", temporal=False, **SCALES),  # pads to 64
}
H, W = 37, 53
RTOL = 1e-5


def _wp(t, device):
    return wp.array(t.numpy(), dtype=float, device=device)


def _prev_maps(h, w, valid):
    """A previous frame (D*, Z*, valid) with +inf depth on about 30% of the nodes."""
    D0, Z0, _ = _maps(h, w, seed=7)
    return D0, Z0, torch.full((), float(valid))


def _run(config, device, D, Z, M, prev=None, r=None, state=None):
    """MapIO on Warp copies of the maps: (io, D*, Z*, state arrays); ``r`` defaults to a seeded
    random residual of shape (2, H, W)."""
    h, w = D.shape
    io = MapIO(config, (h, w), device)
    if r is None:
        r = torch.randn(2, h, w, generator=torch.Generator().manual_seed(3))
    if state is None and prev is not None:
        state = tuple(_wp(t.reshape(-1) if t.dim() == 0 else t, device) for t in prev)
    out = wp.zeros((h, w), dtype=float, device=device), wp.zeros((h, w), dtype=float, device=device)
    maps = [_wp(t, device) for t in (D, Z, M)]
    io.prepare(*maps, state)
    io.finish(r.to(wp.device_to_torch(device)), *out, state)
    return io, out[0].numpy(), out[1].numpy(), state


def _reference(config, D, Z, M, prev=None, r=None):
    """normalize_maps and apply_residual on a batch of one: (x (C, H, W), D*, Z*, mean, std)."""
    h, w = D.shape
    if r is None:
        r = torch.randn(2, h, w, generator=torch.Generator().manual_seed(3))
    p = None if prev is None else (prev[0][None], prev[1][None], prev[2].reshape(1, 1, 1))
    norm = normalize_maps(config, D[None], Z[None], M[None], prev=p)
    Ds, Zs = apply_residual(config, norm, D[None], Z[None], r.reshape(1, 2, h, w).contiguous())
    return norm.x[0].numpy(), Ds[0].numpy(), Zs[0].numpy(), float(norm.z_mean), float(norm.z_std)


def _assert_matches(io, Ds, Zs, ref):
    x_ref, Ds_ref, Zs_ref, mean, std = ref
    h, w = Ds.shape
    x = io.x.cpu()
    assert x.shape == (1, x_ref.shape[0], *io.padded_shape) and x.is_contiguous(memory_format=torch.channels_last)
    hp, wp_ = io.padded_shape
    m = io.config.unshuffle * 2 ** io.config.levels
    assert hp % m == 0 and wp_ % m == 0 and h <= hp < h + m and w <= wp_ < w + m
    x = x[0].numpy()
    assert np.all(np.isfinite(x))
    np.testing.assert_allclose(io.stats.numpy(), [mean, std], rtol=1e-6)  # both sums as accurate as torch's
    # the normalised depth also inherits the mean's float32 rounding (a few ulps), scaled by 1 / std
    atol = RTOL + 4 * np.spacing(np.float32(abs(mean))) / std
    np.testing.assert_allclose(x[:, :h, :w], x_ref, rtol=RTOL, atol=atol)
    np.testing.assert_array_equal(x[:, :h, :w][x_ref == 0], 0.0)  # uncovered nodes exactly 0
    assert np.all(x[:, h:, :] == 0) and np.all(x[:, :, w:] == 0)  # the padding exactly 0
    covered = np.isfinite(Zs_ref)
    np.testing.assert_array_equal(np.isfinite(Zs), covered)
    np.testing.assert_array_equal(Ds[~covered], 0.0)
    np.testing.assert_allclose(Ds, Ds_ref, rtol=RTOL, atol=RTOL)
    np.testing.assert_allclose(Zs[covered], Zs_ref[covered], rtol=RTOL)


@pytest.mark.parametrize("name", list(CONFIGS))
@pytest.mark.parametrize("prev", [None, "invalid", "valid"])
def test_matches_torch_reference(device, name, prev):
    config = CONFIGS[name]
    D, Z, M = _maps(H, W)
    p = None if prev is None else _prev_maps(H, W, valid=prev == "valid")
    io, Ds, Zs, state = _run(config, device, D, Z, M, prev=p)
    _assert_matches(io, Ds, Zs, _reference(config, D, Z, M, prev=p if config.temporal else None))
    x = io.x.cpu()[0]
    if config.temporal and prev == "valid":
        had = torch.isfinite(p[1])
        assert 0 < had.sum() < had.numel() and torch.equal(x[5, :H, :W], had.float())
        # the state took this frame's maps
        np.testing.assert_array_equal(state[0].numpy(), Ds)
        np.testing.assert_array_equal(state[1].numpy(), Zs)
        assert state[2].numpy()[0] == 1.0
    elif config.temporal:
        assert torch.all(x[3:] == 0)


def test_map_without_covered_nodes(device):
    """n clamps to 1 and std to z_eps: zero input, uncovered output, nothing NaN."""
    config = CONFIGS["small_temporal"]
    D, Z, M = torch.zeros(H, W), torch.full((H, W), math.inf), torch.zeros(H, W)
    p = _prev_maps(H, W, valid=True)
    io, Ds, Zs, _ = _run(config, device, D, Z, M, prev=p)
    np.testing.assert_array_equal(io.stats.numpy(), np.float32([0.0, config.z_eps]))
    x = io.x.cpu()[0]
    assert torch.all(x[:3] == 0) and torch.all(x[:, H:] == 0) and torch.all(x[:, :, W:] == 0)
    assert not torch.isnan(x).any() and torch.all(x[5, :H, :W] == torch.isfinite(p[1]).float())
    assert np.all(Ds == 0) and np.all(Zs == np.inf)
    _assert_matches(io, Ds, Zs, _reference(config, D, Z, M, prev=p))


def test_strided_residual(device):
    """The network's output as it comes: a cropped view of a channels-last (1, 2, Hp, Wp) tensor,
    or the whole padded tensor (read only over the map)."""
    config = CONFIGS["compact_temporal"]
    D, Z, M = _maps(H, W, seed=2)
    p = _prev_maps(H, W, valid=True)
    hp, wp_ = MapIO(config, (H, W), device).padded_shape
    full = torch.randn(1, 2, hp, wp_, generator=torch.Generator().manual_seed(5)).to(memory_format=torch.channels_last)
    view = full[..., :H, :W]
    assert not view.is_contiguous()
    ref = _reference(config, D, Z, M, prev=p, r=view[0].contiguous())
    for r in (view, full, view[0]):
        io, Ds, Zs, _ = _run(config, device, D, Z, M, prev=p, r=r)
        _assert_matches(io, Ds, Zs, ref)
    with pytest.raises(ValueError):
        _run(config, device, D, Z, M, prev=p, r=torch.zeros(1, 2, H - 1, W))


def test_state_is_read_before_it_is_written(device):
    """Two frames through the same state arrays: the second frame's input has the first frame's
    output as its previous frame, the first frame's input the state it was given."""
    config = CONFIGS["small_temporal"]
    D, Z, M = _maps(H, W, seed=1)
    D2, Z2, M2 = _maps(H, W, seed=4)
    p = _prev_maps(H, W, valid=True)
    io, Ds, Zs, state = _run(config, device, D, Z, M, prev=p)
    _assert_matches(io, Ds, Zs, _reference(config, D, Z, M, prev=p))
    first = (torch.from_numpy(Ds), torch.from_numpy(Zs), torch.ones(()))
    io, Ds2, Zs2, _ = _run(config, device, D2, Z2, M2, state=state)
    _assert_matches(io, Ds2, Zs2, _reference(config, D2, Z2, M2, prev=first))


def test_repeated_calls_give_the_same_bits(device):
    """No float atomics: a map large enough for many reduction blocks on CUDA, run twice."""
    config = CONFIGS["small_temporal"]
    D, Z, M = _maps(300, 400, seed=6)
    p = _prev_maps(300, 400, valid=True)
    prev = (_wp(p[0], device), _wp(p[1], device), wp.ones(1, dtype=float, device=device))
    io = MapIO(config, (300, 400), device)
    maps = [_wp(t, device) for t in (D, Z, M)]
    r = torch.randn(2, 300, 400).to(wp.device_to_torch(device))
    results = []
    for _ in range(2):
        state = tuple(wp.clone(a) for a in prev)
        out = wp.zeros((300, 400), dtype=float, device=device), wp.zeros((300, 400), dtype=float, device=device)
        io.prepare(*maps, state)
        x = io.x.cpu().clone()
        io.finish(r, *out, state)
        results.append((x.numpy(), io.stats.numpy(), out[0].numpy(), out[1].numpy()))
    for a, b in zip(*results):
        np.testing.assert_array_equal(a.view(np.uint32), b.view(np.uint32))
    _assert_matches(io, results[1][2], results[1][3], _reference(config, D, Z, M, prev=p, r=r.cpu()))


COOPERATIVE_SCRIPT = """
import warp as wp
wp.config.log_level = wp.LOG_WARNING
wp.config.enable_cpu_blocks = True
import sys
sys.path.insert(0, "tests")
from foam_warp.kernels import reduce
from test_denoise_io import CONFIGS, _assert_matches, _maps, _reference, _run
assert reduce.reduction_launch(300 * 400, "cpu") == (reduce.CPU_BLOCKS, 64)
config = CONFIGS["small"]
D, Z, M = _maps(300, 400, seed=6)
io, Ds, Zs, _ = _run(config, "cpu", D, Z, M)
_assert_matches(io, Ds, Zs, _reference(config, D, Z, M))
print("ok")
"""


def test_cooperative_cpu_blocks():
    """The CUDA launch shape (many blocks of many lanes summed with tile_sum) on the CPU's
    cooperative blocks gives the reference's statistics."""
    run = subprocess.run([sys.executable, "-c", COOPERATIVE_SCRIPT], capture_output=True, text=True, cwd=REPO,
                         env=child_env(), timeout=600)
    assert run.returncode == 0 and run.stdout.strip().endswith("ok"), run.stderr
