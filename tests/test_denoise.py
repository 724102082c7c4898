"""The denoiser network, its checkpoints and the in-loop MapDenoiser."""
import math
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch
import warp as wp

from foam_warp.denoise.checkpoint import (DEFAULT_WEIGHTS, CheckpointError, build_model_from_checkpoint,
                                          load_checkpoint, resolve_checkpoint_path, save_checkpoint)
from foam_warp.denoise.infer import MapDenoiser, denoise_arrays
from foam_warp.denoise.model import (NetworkConfig, apply_residual, build_model, network_config, normalize_maps,
                                     residual_loss, residual_target, z_statistics)
from foam_warp.scene.errors import UserError

torch.set_num_threads(1)  # the CPU is shared; one thread is faster than two contended ones
REPO = Path(__file__).resolve().parents[1]


def _maps(h, w, seed=0, coverage=0.7):
    """Random maps: D >= 0, Z around 2 with +inf where uncovered, M in {0, 1}."""
    g = torch.Generator().manual_seed(seed)
    M = (torch.rand(h, w, generator=g) < coverage).float()
    D = torch.where(M > 0, torch.rand(h, w, generator=g) * 3.0, 0.0)
    Z = torch.where(M > 0, 2.0 + 0.5 * torch.rand(h, w, generator=g), math.inf)
    return D, Z, M


def _perturbed(model, scale=0.05, seed=1):
    """Give the zero-initialised head random weights so outputs differ from the input."""
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        model.head.weight.copy_(torch.randn(model.head.weight.shape, generator=g) * scale)
        model.head.bias.copy_(torch.randn(model.head.bias.shape, generator=g) * scale)
    return model


def _tiny_unet(**kw):
    """A 2-level network of the paper's shape (fast on one CPU thread)."""
    return build_model(NetworkConfig(arch="unet", preset="small", kernel=5, channels=(8, 16), convs=(2, 1),
                                     decoder_channels=8, decoder_convs=(1, 1), **kw))


@pytest.mark.parametrize("arch", ["unet", "dncnn"])
def test_untrained_network_is_identity(arch):
    cfg = network_config(arch, "small", d_scale=0.7, res_scale_d=0.1, res_scale_z=0.01)
    model = build_model(cfg).eval()
    D, Z, M = _maps(40, 56)
    with torch.no_grad():
        Ds, Zs = denoise_arrays(model, D, Z, M)
    c = M > 0
    assert torch.equal(Ds[c], D[c]) and torch.equal(Zs[c], Z[c])
    assert torch.all(Ds[~c] == 0) and torch.all(torch.isinf(Zs[~c]))


def test_paper_preset_shapes_and_identity():
    cfg = network_config("unet", "paper")
    model = build_model(cfg).eval()
    assert [len(s) // 2 for s in model.encoder] == [1, 2, 3, 3, 4]  # + the stem: ConvNet 1-2 ... 5-4
    assert [len(s) // 2 for s in model.decoder] == [4, 4, 4, 2, 2]  # ConvNet r1-4 ... r5-2
    assert [m.out_channels for s in model.encoder for m in s if isinstance(m, torch.nn.Conv2d)][-1] == 512
    assert model.decoder[0][0].in_channels == 64 + 512  # Table 2: concat to (8, 8, 64 + 512)
    D, Z, M = _maps(33, 35)  # padded to 64 x 64 inside, cropped back
    with torch.no_grad():
        r = model(normalize_maps(cfg, D[None], Z[None], M[None]).x)
    assert r.shape == (1, 2, 33, 35) and torch.all(r == 0)


@pytest.mark.parametrize("shape", [(37, 53), (300, 400), (5, 3)])
def test_odd_map_sizes(shape):
    model = _perturbed(_tiny_unet()).eval()
    D, Z, M = _maps(*shape)
    with torch.no_grad():
        Ds, Zs = denoise_arrays(model, D, Z, M)
    assert Ds.shape == shape and Zs.shape == shape
    c = M > 0
    assert torch.all(torch.isfinite(Zs[c])) and torch.all(torch.isinf(Zs[~c])) and torch.all(Ds >= 0)
    assert not torch.equal(Ds[c], D[c])


def test_small_preset_runs_at_400x300():
    model = _perturbed(build_model(network_config("unet", "small"))).eval()
    D, Z, M = _maps(300, 400)
    with torch.no_grad():
        Ds, Zs = denoise_arrays(model, D, Z, M)
    assert Ds.shape == (300, 400) and torch.all(torch.isfinite(Zs[M > 0]))


def test_fully_convolutional_translation():
    """Away from the padding, shifting the input by the pooling period shifts the output."""
    model = _perturbed(_tiny_unet()).eval()
    D, Z, M = _maps(96, 96, coverage=1.0)
    stats = z_statistics(Z[None], M[None] > 0, 1e-6)
    with torch.no_grad():
        a = denoise_arrays(model, D, Z, M, stats)[0]
        b = denoise_arrays(model, D[:, 4:], Z[:, 4:], M[:, 4:], stats)[0]
    m = 28  # beyond the receptive field's reach of the zero padding
    assert torch.allclose(a[m:-m, m + 4:-m], b[m:-m, m:-m], atol=1e-5)


def test_normalisation_matches_numpy():
    cfg = network_config("unet", "small", d_scale=2.5, res_scale_d=0.2, res_scale_z=0.05)
    D, Z, M = _maps(20, 30, seed=3)
    tD, tZ = D * 0.9, torch.where(M > 0, Z + 0.01, math.inf)
    norm = normalize_maps(cfg, D[None], Z[None], M[None])
    c = M.numpy() > 0
    z = Z.numpy()[c].astype(np.float64)
    np.testing.assert_allclose(norm.z_mean.item(), z.mean(), rtol=1e-6)
    np.testing.assert_allclose(norm.z_std.item(), z.std(), rtol=1e-4)
    x = norm.x[0].numpy()
    np.testing.assert_allclose(x[0][c], D.numpy()[c] / 2.5, rtol=1e-6)
    np.testing.assert_allclose(x[1][c], (z - z.mean()) / z.std(), rtol=1e-3, atol=1e-5)
    assert np.all(x[:2][:, ~c] == 0) and np.array_equal(x[2], c.astype(np.float32))
    r = residual_target(cfg, norm, D[None], Z[None], tD[None], tZ[None])
    np.testing.assert_allclose(r[0, 0].numpy()[c], (-0.1 * D.numpy()[c]) / (2.5 * 0.2), rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(r[0, 1].numpy()[c], 0.01 / (z.std() * 0.05), rtol=1e-3)
    Ds, Zs = apply_residual(cfg, norm, D[None], Z[None], r)  # the true residual gives back the target
    np.testing.assert_allclose(Ds[0].numpy()[c], tD.numpy()[c], rtol=1e-5, atol=1e-6)
    np.testing.assert_allclose(Zs[0].numpy()[c], tZ.numpy()[c], rtol=1e-6)
    assert residual_loss(r, r, norm.covered).item() == 0.0


def test_checkpoint_round_trip(tmp_path):
    cfg = network_config("unet", "small", d_scale=1.3, res_scale_d=0.2, res_scale_z=0.03)
    model = _perturbed(build_model(cfg)).eval()
    opt = torch.optim.Adam(model.parameters(), lr=1e-3)
    path = save_checkpoint(tmp_path / "a.pt", model, cfg, opt, step=7, extra={"note": "x"})
    assert not list(tmp_path.glob(".*tmp"))  # the temporary file was renamed
    ckpt = load_checkpoint(path)
    assert ckpt["step"] == 7 and ckpt["extra"] == {"note": "x"} and ckpt["optimizer"] is not None
    loaded = build_model_from_checkpoint(path)
    assert loaded.config == cfg
    D, Z, M = _maps(37, 53)
    with torch.no_grad():
        a, b = denoise_arrays(model, D, Z, M), denoise_arrays(loaded, D, Z, M)
    assert torch.equal(a[0], b[0]) and torch.equal(a[1], b[1])
    full = save_checkpoint(tmp_path / "f.pt", model, cfg)
    half = save_checkpoint(tmp_path / "h.pt", model, cfg, half=True)
    assert half.stat().st_size < 0.6 * full.stat().st_size
    with torch.no_grad():
        c = denoise_arrays(build_model_from_checkpoint(half), D, Z, M)
    torch.testing.assert_close(c[0], a[0], rtol=1e-2, atol=1e-2)


def test_dncnn_checkpoint_round_trip(tmp_path):
    cfg = network_config("dncnn", "small")
    model = build_model(cfg)
    model.train()
    model(torch.randn(2, 3, 16, 16))  # move the batch-norm statistics off their defaults
    model = _perturbed(model).eval()
    path = save_checkpoint(tmp_path / "d.pt", model, cfg)
    loaded = build_model_from_checkpoint(path)
    x = torch.randn(1, 3, 21, 19)
    with torch.no_grad():
        assert torch.equal(model(x), loaded(x))


def test_truncated_checkpoint_is_a_clear_error(tmp_path):
    cfg = network_config("unet", "small")
    path = save_checkpoint(tmp_path / "t.pt", build_model(cfg), cfg)
    data = path.read_bytes()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError) as e:
        build_model_from_checkpoint(path)
    assert e.value.path == str(path) and "corrupt" in e.value.reason
    assert isinstance(e.value, UserError)
    path.write_bytes(b"not a checkpoint at all")
    with pytest.raises(CheckpointError, match="corrupt"):
        load_checkpoint(path)


def test_missing_and_foreign_checkpoints(tmp_path):
    with pytest.raises(CheckpointError, match="no such file") as e:
        load_checkpoint(tmp_path / "nope.pt")
    assert e.value.path == str(tmp_path / "nope.pt")
    torch.save({"weights": torch.zeros(3)}, tmp_path / "f.pt")
    with pytest.raises(CheckpointError, match="not a foam_warp denoiser checkpoint"):
        load_checkpoint(tmp_path / "f.pt")
    torch.save({"model": {}, "config": {}, "format": "x", "obj": np.random.default_rng()}, tmp_path / "p.pt")
    with pytest.raises(CheckpointError, match="blocked: .*weights_only=True"):
        load_checkpoint(tmp_path / "p.pt")
    assert resolve_checkpoint_path("default") == DEFAULT_WEIGHTS
    assert DEFAULT_WEIGHTS.parent.name == "weights" and DEFAULT_WEIGHTS.parent.parent.name == "denoise"


def test_architecture_mismatch(tmp_path):
    cfg = network_config("unet", "small")
    path = save_checkpoint(tmp_path / "s.pt", build_model(cfg), cfg)
    with pytest.raises(CheckpointError, match="architecture mismatch: checkpoint holds unet/small"):
        build_model_from_checkpoint(path, preset="paper")
    with pytest.raises(CheckpointError, match="architecture mismatch"):
        build_model_from_checkpoint(path, arch="dncnn")
    # weights of another architecture under this config's name
    other = network_config("unet", "small", channels=(16, 32, 64))
    bad = save_checkpoint(tmp_path / "m.pt", build_model(other), cfg)
    with pytest.raises(CheckpointError, match="architecture mismatch: .*other shape") as e:
        build_model_from_checkpoint(bad)
    assert e.value.path == str(bad)
    ckpt = load_checkpoint(path)
    ckpt["model"].pop("head.bias")
    torch.save(ckpt, tmp_path / "k.pt")
    with pytest.raises(CheckpointError, match="missing weights"):
        build_model_from_checkpoint(tmp_path / "k.pt")
    ckpt["config"]["arch"] = "resnet"
    torch.save(ckpt, tmp_path / "c.pt")
    with pytest.raises(CheckpointError, match="invalid network config"):
        build_model_from_checkpoint(tmp_path / "c.pt")


def test_corrupt_checkpoint_cli_has_no_traceback(tmp_path):
    path = tmp_path / "broken.pt"
    path.write_bytes(b"PK\x03\x04 truncated")
    scene = tmp_path / "s.yaml"
    scene.write_text("version: 1\n")
    r = subprocess.run([sys.executable, "-m", "training.evaluate", "--scenes", str(scene), "--checkpoint", str(path),
                        "--out", str(tmp_path / "rep")], cwd=REPO, capture_output=True, text=True, timeout=300)
    assert r.returncode == 2, r.stderr
    assert "Traceback" not in r.stderr and str(path) in r.stderr and "corrupt" in r.stderr


class _Maps:
    """The MapState fields the denoiser touches."""

    def __init__(self, D, Z, M, device):
        self.accel = wp.array(D.numpy(), dtype=float, device=device)
        self.depth = wp.array(Z.numpy(), dtype=float, device=device)
        self.mask = wp.array(M.numpy(), dtype=float, device=device)
        self.accel_f = wp.zeros(D.shape, dtype=float, device=device)
        self.depth_f = wp.zeros(D.shape, dtype=float, device=device)


def assert_matches_eager(den, model, maps, D, Z, M):
    """The maps ``den`` wrote into ``maps`` are ``model``'s eager output on D, Z, M where covered
    (to float32 rounding, or the half-precision tolerance)."""
    with torch.no_grad():
        ref_D, ref_Z = denoise_arrays(model, D, Z, M)
    c = M.numpy() > 0
    tol = 1e-5 if den.precision == "fp32" else 3e-2
    np.testing.assert_allclose(maps.accel_f.numpy()[c], ref_D.numpy()[c], rtol=tol, atol=tol)
    np.testing.assert_allclose(maps.depth_f.numpy()[c], ref_Z.numpy()[c], rtol=tol, atol=tol)


def test_map_denoiser_identity_and_zero_copy(device):
    D, Z, M = _maps(37, 53)
    maps = _Maps(D, Z, M, device)
    den = MapDenoiser(build_model(network_config("unet", "small")), device)
    den(maps)
    c = M.numpy() > 0
    out_D, out_Z = maps.accel_f.numpy(), maps.depth_f.numpy()
    assert np.array_equal(out_D[c], D.numpy()[c]) and np.array_equal(out_Z[c], Z.numpy()[c])
    assert np.all(out_D[~c] == 0) and np.all(np.isinf(out_Z[~c]))
    before = maps.accel_f.ptr
    den(maps)
    assert maps.accel_f.ptr == before


def test_map_denoiser_matches_denoise_arrays(device, tmp_path):
    model = _perturbed(_tiny_unet(d_scale=1.5, res_scale_d=0.3, res_scale_z=0.02)).eval()
    path = save_checkpoint(tmp_path / "n.pt", model, model.config)
    D, Z, M = _maps(30, 41, seed=5)
    maps = _Maps(D, Z, M, device)
    den = MapDenoiser(str(path), device)
    for _ in range(2):  # on CUDA: capture, then replay
        den(maps)
    assert_matches_eager(den, model, maps, D, Z, M)
    maps.accel.assign(0.5 * D.numpy())  # new data in the same arrays is picked up (graph replay too)
    den(maps)
    assert_matches_eager(den, model, maps, 0.5 * D, Z, M)


def test_map_denoiser_rejects_bad_checkpoint(tmp_path, device):
    with pytest.raises(CheckpointError, match="no such file"):
        MapDenoiser(str(tmp_path / "missing.pt"), device)
