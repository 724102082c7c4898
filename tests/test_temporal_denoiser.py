"""The temporal denoiser (issue 14): previous-frame input, its state, cuts, resume, training."""
import math
from pathlib import Path

import numpy as np
import torch

from foam_warp.denoise.checkpoint import save_checkpoint
from foam_warp.denoise.infer import MapDenoiser, denoise_arrays
from foam_warp.denoise.model import build_model, count_parameters, network_config, normalize_maps
from test_denoise import _maps

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]


def _temporal_model(seed=1, scale=0.05):
    """The fast temporal preset with a random head, so its output depends on every input.

    Every weight comes from ``seed``, not from the global generator: the global state at this
    point depends on which tests ran before (and on how many steps the timed ones took)."""
    with torch.random.fork_rng():
        torch.manual_seed(seed)
        model = build_model(network_config("unet", "fast", temporal=True, d_scale=2.0, res_scale_d=0.1,
                                           res_scale_z=0.02))
    g = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        model.head.weight.copy_(torch.randn(model.head.weight.shape, generator=g) * scale)
    return model.eval()


def test_fast_preset_is_small_and_untrained_temporal_network_is_identity():
    cfg = network_config("unet", "fast", temporal=True)
    model = build_model(cfg).eval()
    assert cfg.in_channels == 6 and model.stem.in_channels == 6
    assert count_parameters(model) < 1_000_000
    D, Z, M = _maps(30, 44)
    D0, Z0, _ = _maps(30, 44, seed=3)
    with torch.no_grad():
        Ds, Zs = denoise_arrays(model, D, Z, M, prev=(D0, Z0, torch.ones(())))
    c = M > 0
    assert torch.equal(Ds[c], D[c]) and torch.equal(Zs[c], Z[c])


def test_previous_frame_channels():
    cfg = network_config("unet", "fast", temporal=True, d_scale=2.0)
    D, Z, M = _maps(8, 9)
    D0, Z0, M0 = _maps(8, 9, seed=5)
    none = normalize_maps(cfg, D[None], Z[None], M[None])
    invalid = normalize_maps(cfg, D[None], Z[None], M[None], prev=(D0[None], Z0[None], torch.zeros(1, 1, 1)))
    assert none.x.shape == (1, 6, 8, 9) and torch.all(none.x[:, 3:] == 0) and torch.all(invalid.x[:, 3:] == 0)
    valid = normalize_maps(cfg, D[None], Z[None], M[None], prev=(D0[None], Z0[None], torch.ones(1, 1, 1)))
    had = M0 > 0
    assert torch.equal(valid.x[0, 5], had.float())
    assert torch.allclose(valid.x[0, 3][had], D0[had] / 2.0)
    assert torch.allclose(valid.x[0, 4][had], (Z0[had] - valid.z_mean[0]) / valid.z_std[0])
    assert torch.all(valid.x[0, 3:5][:, ~had] == 0)


class _Maps:
    """A MapState-like holder of Warp arrays (what MapDenoiser reads and writes)."""

    def __init__(self, D, Z, M, device):
        import warp as wp

        self.accel, self.depth, self.mask = (wp.array(t.numpy(), dtype=float, device=device) for t in (D, Z, M))
        self.accel_f = wp.zeros(D.shape, dtype=float, device=device)
        self.depth_f = wp.zeros(D.shape, dtype=float, device=device)


class _Camera:
    def __init__(self, shift=0.0):
        self.P = np.eye(4) + shift


def test_map_denoiser_carries_the_previous_frame_and_resets_at_cuts(device):
    model = _temporal_model()
    den = MapDenoiser(model, device, precision="fp32", shape=(24, 40))
    frames = [_maps(24, 40, seed=s) for s in range(3)]
    outs = []
    for D, Z, M in frames:
        maps = _Maps(D, Z, M, device)
        den(maps, _Camera())
        outs.append((maps.accel_f.numpy().copy(), maps.depth_f.numpy().copy()))
    assert den.temporal.valid.numpy()[0] == 1.0
    np.testing.assert_array_equal(den.temporal.prev_D.numpy(), outs[-1][0])
    # The reference: frame 2 denoised on the output of frame 1, frame 0 with no previous frame
    # (computed on the CPU: cuDNN's float32 convolutions use TF32, about 1e-3 relative).
    tol = dict(rtol=1e-4, atol=1e-5) if device == "cpu" else dict(rtol=3e-3, atol=2e-3)
    with torch.no_grad():
        first = denoise_arrays(model, *frames[0])
        second = denoise_arrays(model, *frames[1], prev=(*first, torch.ones(())))
    np.testing.assert_allclose(outs[0][0], first[0].numpy(), **tol)
    np.testing.assert_allclose(outs[1][0], second[0].numpy(), **tol)
    assert not np.allclose(outs[1][0], denoise_arrays(model, *frames[1])[0].detach().numpy(), **tol)
    # A cut (another camera) denoises like a first frame.
    maps = _Maps(*frames[0], device)
    den(maps, _Camera(shift=0.1))
    np.testing.assert_allclose(maps.accel_f.numpy(), outs[0][0], **tol)
    den.reset()
    assert den.temporal.valid.numpy()[0] == 0.0


def _temporal_checkpoint(tmp_path):
    model = _temporal_model(scale=0.2)
    cfg = model.config.replace(d_scale=1.0, res_scale_d=0.5, res_scale_z=0.05)
    model.config = cfg
    return save_checkpoint(tmp_path / "temporal.pt", model, cfg)


def test_resume_restores_the_temporal_state(tmp_path):
    """A run resumed from a checkpoint continues the temporal denoiser exactly (CPU: bitwise);
    without the saved state the next frames would differ."""
    from foam_warp.checkpoint import restore, write_checkpoint
    from foam_warp.sim_state import SimState
    from foam_warp.scene.loader import load_scene
    from foam_warp.simulation import Simulation

    ckpt = _temporal_checkpoint(tmp_path)
    overrides = ["domain.resolution=12", "screen.resolution=[48, 36]", "foam.max_particles=20000",
                 "denoiser.kind=network", f"denoiser.checkpoint={ckpt}", f"output.dir={tmp_path / 'out'}"]
    scene = load_scene(REPO / "scenes" / "dam_break.yaml", overrides)

    def sim():
        return Simulation(scene, scene_path=REPO / "scenes" / "dam_break.yaml", device="cpu", write_outputs=False)

    ref = sim()
    assert "denoiser.prev_D" in SimState(ref).arrays
    accel = []
    for f in range(6):
        ref.advance_frame()
        accel.append(ref.screen.maps.accel_f.numpy().copy())
        if f == 2:
            path = write_checkpoint(tmp_path / "out", 3, SimState(ref).numpy())
    resumed = sim()
    restore(resumed, path)
    cut = sim()
    restore(cut, path)
    cut.denoiser.reset()
    differs = []
    for f in range(3, 6):
        resumed.advance_frame()
        cut.advance_frame()
        np.testing.assert_array_equal(resumed.screen.maps.accel_f.numpy(), accel[f])
        differs.append(float(np.abs(cut.screen.maps.accel_f.numpy() - accel[f]).max()))
    assert min(differs) > 1e-3, differs


def test_window_loss_trains_through_the_window_and_flat_rule():
    from training.temporal_loss import flat_since, window_loss

    model = _temporal_model()
    model.train()
    frames = []
    for s in range(3):
        D, Z, M = _maps(32, 32, seed=s)
        tD, tZ = D * 0.9, torch.where(M > 0, Z + 0.01, math.inf)
        frames.append(torch.stack([D, Z, M, tD, tZ]))
    maps = torch.stack(frames)[None]          # (1, 3, 5, 32, 32)
    zs = torch.tensor([[[2.25, 0.15]] * 3])
    loss0, _, n = window_loss(model, model.config, maps, zs, amp=False, temporal_weight=0.0)
    loss1, _, _ = window_loss(model, model.config, maps, zs, amp=False, temporal_weight=1.0)
    assert loss1 > loss0 > 0 and n > 0
    loss1.backward()
    assert model.stem.weight.grad[:, 3:].abs().sum() > 0     # the previous-frame channels learn
    hist = [{"step": s, "val_loss": v} for s, v in [(0, 1.0), (100, 0.5), (200, 0.3), (300, 0.3)]]
    assert not flat_since(hist, 0.02)
    hist += [{"step": s, "val_loss": 0.3 * (1 + 0.001 * (s % 3))} for s in range(400, 1001, 50)]
    assert flat_since(hist, 0.02) and not flat_since(hist, 0.0001)


def test_windows_are_consecutive_frames_of_one_run(tmp_path):
    from test_training import make_synthetic
    from training.dataset import MapStore, PatchDataset, split_frames

    store = MapStore(make_synthetic(tmp_path / "data", shards=2, frames=7))
    train_ids, val_ids = split_frames(store, "frame", 0.1, window=3)
    assert len(val_ids) == 6                      # 3 frames per run, so a window fits
    ds = PatchDataset(store, train_ids, patch=32, length=8, window=3)
    assert all(store.frames[k][1] >= 2 for k in ds.frame_ids)   # windows never span two runs
    item = ds[0]
    assert item["maps"].shape == (3, 5, 32, 32) and item["z_stats"].shape == (3, 2)
    single = PatchDataset(store, train_ids, patch=32, length=8)
    assert single[0]["maps"].shape == (5, 32, 32)


def test_temporal_training_cli_stops_when_flat(tmp_path):
    from test_training import make_synthetic
    from training.train import main

    data = make_synthetic(tmp_path / "data", shards=2, frames=6, H=32, W=32)
    out = tmp_path / "run"
    rc = main(["--data", str(data), "--out", str(out), "--preset", "fast", "--temporal", "--steps", "400",
               "--batch", "2", "--patch", "32", "--val-every", "5", "--val-patches", "4", "--lr", "1e-9",
               "--until-flat", "0.02", "--min-steps", "40", "--no-progress", "--workers", "0"])
    import json

    metrics = json.loads((out / "metrics.json").read_text())
    assert rc == 0 and metrics["temporal"] and metrics["converged_at_step"] is not None
    assert 40 <= metrics["converged_at_step"] == metrics["steps"] < 400   # flat at once, but not before step 40


def test_init_makes_a_plain_network_temporal_computing_the_same(tmp_path):
    """``--temporal --init`` of a non-temporal checkpoint: the previous frame's inputs start at zero
    weight, so the fine-tuning starts from exactly the plain network."""
    from test_training import make_synthetic
    from foam_warp.denoise.checkpoint import build_model_from_checkpoint
    from training.train import main

    data = make_synthetic(tmp_path / "data", shards=2, frames=6, H=32, W=32)
    common = ["--data", str(data), "--preset", "small", "--batch", "2", "--patch", "32", "--val-patches", "4",
              "--no-progress", "--workers", "0"]
    assert main([*common, "--out", str(tmp_path / "a"), "--steps", "10", "--val-every", "5"]) == 0
    assert main([*common, "--out", str(tmp_path / "b"), "--steps", "1", "--val-every", "1", "--lr", "1e-12",
                 "--temporal", "--init", str(tmp_path / "a" / "best.pt")]) == 0
    plain = build_model_from_checkpoint(tmp_path / "a" / "best.pt")
    temporal = build_model_from_checkpoint(tmp_path / "b" / "last.pt")
    assert temporal.config.temporal and not plain.config.temporal
    x = torch.randn(2, 3, 32, 32, generator=torch.Generator().manual_seed(1))
    prev = torch.randn(2, 3, 32, 32, generator=torch.Generator().manual_seed(2))
    with torch.no_grad():
        assert plain(x).abs().max() > 1e-3  # trained: not the zero head of an untrained network
        torch.testing.assert_close(temporal(torch.cat([x, prev], 1)), plain(x), atol=1e-5, rtol=0)
