"""Training data, training (single process and DDP), data generation and evaluation metrics."""
import json
import math
import os
import subprocess
import sys
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
import torch
import warp as wp
import yaml
from scipy.ndimage import gaussian_filter

from foam_warp.denoise.checkpoint import CheckpointError, load_checkpoint
from training import evaluate, generate
from training.dataset import (DatasetError, MapStore, PatchDataset, estimate_normalization, read_shard_meta,
                              shard_name, split_frames, write_manifest, write_shard)
from training.train import parse_args, train

torch.set_num_threads(1)
REPO = Path(__file__).resolve().parents[1]


def _smooth_covered(x, M, sigma=1.0):
    num = gaussian_filter(np.where(M > 0, x, 0.0), sigma)
    den = gaussian_filter(M, sigma)
    return np.where(M > 0, num / np.maximum(den, 1e-6), 0.0)


def make_synthetic(out: Path, shards=2, frames=4, H=48, W=64, seed=0):
    """Noisy random blobs (raw) and their covered-node Gaussian smoothing (target), as shards."""
    out.mkdir(parents=True, exist_ok=True)
    rng = np.random.default_rng(seed)
    for s in range(shards):
        arr = {k: np.zeros((frames, H, W), np.float32) for k in ("raw_D", "raw_Z", "M", "tgt_D", "tgt_Z")}
        for i in range(frames):
            M = (gaussian_filter(rng.standard_normal((H, W)), 4) > -0.02).astype(np.float32)
            d = np.abs(gaussian_filter(rng.standard_normal((H, W)), 3)) * 5
            z = 2 + gaussian_filter(rng.standard_normal((H, W)), 6) * 3
            rd = np.maximum(d + rng.standard_normal((H, W)) * 0.3 * d.mean(), 0)
            rz = z + rng.standard_normal((H, W)) * 0.01
            arr["raw_D"][i] = np.where(M > 0, rd, 0)
            arr["raw_Z"][i] = np.where(M > 0, rz, np.inf)
            arr["M"][i] = M
            arr["tgt_D"][i] = _smooth_covered(rd, M)
            arr["tgt_Z"][i] = np.where(M > 0, _smooth_covered(rz, M), np.inf)
        write_shard(out / shard_name(s), arr, {"scene": "synthetic", "seed": s, "dt": 1 / 30})
    write_manifest(out)
    return out


@pytest.fixture(scope="module")
def data_dir(tmp_path_factory):
    return make_synthetic(tmp_path_factory.mktemp("data"))


def test_shards_manifest_and_cache(data_dir):
    manifest = json.loads((data_dir / "manifest.json").read_text())
    assert [s["file"] for s in manifest["shards"]] == ["shard-00000.npz", "shard-00001.npz"]
    assert manifest["frames"] == 8 and manifest["shapes"] == [[48, 64]] and manifest["seeds"] == [0, 1]
    store = MapStore(data_dir)
    assert len(store.frames) == 8 and store.shards[1].meta["seed"] == 1
    with np.load(data_dir / "shard-00001.npz") as z:
        np.testing.assert_array_equal(store.maps(5)[3], z["tgt_D"][1])
        zs = z["raw_Z"][1][z["M"][1] > 0].astype(np.float64)
    np.testing.assert_allclose(store.z_stats(5), [zs.mean(), zs.std()], rtol=1e-6)


def test_several_data_folders_merge(data_dir, tmp_path):
    other = make_synthetic(tmp_path / "other", shards=1, frames=3, seed=5)
    store = MapStore([data_dir, other], cache_dir=tmp_path / "cache")
    assert len(store.shards) == 3 and len(store.frames) == 11
    with np.load(other / "shard-00000.npz") as z:  # the same file name in two folders stays apart
        np.testing.assert_array_equal(store.maps(9)[0], z["raw_D"][1])
    assert (tmp_path / "cache" / "1-other" / "shard-00000" / "maps.npy").exists()
    with pytest.raises(DatasetError, match="no such data folder"):
        MapStore([data_dir, tmp_path / "missing"])


def test_split_is_deterministic_and_disjoint(data_dir, tmp_path):
    store = MapStore(data_dir)
    tr, va = split_frames(store, "frame", 0.25)
    assert split_frames(store, "frame", 0.25) == (tr, va)
    assert not set(tr) & set(va) and sorted(tr + va) == list(range(8))
    assert [store.frames[k] for k in va] == [(0, 3), (1, 3)]  # the last block of each shard
    tr, va = split_frames(store, "shard", 0.5)
    assert {store.frames[k][0] for k in va} == {1} and {store.frames[k][0] for k in tr} == {0}
    one = make_synthetic(tmp_path / "one", shards=1)
    with pytest.raises(DatasetError, match="at least 2 shards"):
        split_frames(MapStore(one), "shard")


def test_patches_are_covered_and_reproducible(data_dir):
    store = MapStore(data_dir)
    ds = PatchDataset(store, list(range(8)), patch=32, length=20, min_coverage=0.1, seed=3)
    for i in range(20):
        item = ds[i]
        maps = item["maps"].numpy()
        assert maps.shape == (5, 32, 32) and (maps[2] > 0.5).mean() >= 0.1
        assert np.all(np.isinf(maps[1][maps[2] == 0])) and np.all(np.isfinite(maps[1][maps[2] > 0]))
    assert torch.equal(ds[4]["maps"], PatchDataset(store, list(range(8)), 32, 20, 0.1, seed=3)[4]["maps"])
    big = PatchDataset(store, [0], patch=128, length=1)[0]["maps"].numpy()  # larger than the map: padded
    assert np.all(big[2, 48:, :] == 0) and np.all(big[2, :, 64:] == 0)


def test_normalisation_estimate(data_dir):
    store = MapStore(data_dir)
    n = estimate_normalization(store, list(range(8)))
    d = np.concatenate([np.asarray(store.maps(k))[0][np.asarray(store.maps(k))[2] > 0.5] for k in range(8)])
    np.testing.assert_allclose(n["d_scale"], np.percentile(d, 99), rtol=1e-6)
    assert 0 < n["res_scale_d"] < 1 and 0 < n["res_scale_z"] < 1


def _train_args(data, out, *extra):
    return parse_args(["--data", str(data), "--out", str(out), "--preset", "small", "--patch", "16",
                       "--batch", "8", "--val-patches", "32", "--lr", "1e-3", "--no-progress", *extra])


def test_loss_falls_on_synthetic_set(data_dir, tmp_path):
    run = tmp_path / "run"
    metrics = train(_train_args(data_dir, run, "--steps", "150", "--val-every", "50"))
    history = json.loads((run / "history.json").read_text())
    assert [h["step"] for h in history] == [0, 50, 100, 150]
    assert metrics["val_loss"] < 0.75 * metrics["initial_val_loss"]
    assert history[-1]["train_loss"] < history[1]["train_loss"]
    for name in ("last.pt", "best.pt", "loss.png", "metrics.json"):
        assert (run / name).exists()
    assert metrics["samples_per_second"] > 0
    ckpt = load_checkpoint(run / "last.pt")
    assert ckpt["step"] == 150 and ckpt["optimizer"] is not None and ckpt["scheduler"] is not None
    assert ckpt["config"]["preset"] == "small" and ckpt["config"]["d_scale"] > 0


def test_time_limit_stops_with_a_checkpoint(data_dir, tmp_path):
    run = tmp_path / "run"
    metrics = train(_train_args(data_dir, run, "--steps", "100000", "--val-every", "1000", "--time-limit", "1e-9"))
    assert metrics["stopped_at_time_limit"] and metrics["steps"] == 10  # the first check, at step 10
    assert load_checkpoint(run / "last.pt")["step"] == 10
    assert [h["step"] for h in json.loads((run / "history.json").read_text())] == [0, 10]


def test_resume_continues_from_last(data_dir, tmp_path):
    run = tmp_path / "run"
    train(_train_args(data_dir, run, "--steps", "4", "--val-every", "2", "--lr-every", "2", "--lr-gamma", "0.5"))
    first = load_checkpoint(run / "last.pt")
    metrics = train(_train_args(data_dir, run, "--steps", "6", "--val-every", "2", "--lr-every", "2",
                                "--lr-gamma", "0.5", "--resume"))
    ckpt = load_checkpoint(run / "last.pt")
    assert metrics["steps"] == 6 and metrics["steps_this_run"] == 2 and ckpt["step"] == 6
    assert [h["step"] for h in ckpt["extra"]["history"]] == [0, 2, 4, 6]
    assert ckpt["extra"]["history"][-1]["lr"] == pytest.approx(1e-3 * 0.5 ** 3)
    assert not torch.equal(first["model"]["head.weight"], ckpt["model"]["head.weight"])


def test_init_starts_a_new_run_from_a_checkpoints_weights(data_dir, tmp_path):
    train(_train_args(data_dir, tmp_path / "a", "--steps", "20", "--val-every", "10"))
    src = load_checkpoint(tmp_path / "a" / "best.pt")
    metrics = train(_train_args(data_dir, tmp_path / "b", "--steps", "2", "--val-every", "2", "--lr", "1e-12",
                                "--init", str(tmp_path / "a" / "best.pt")))
    ckpt = load_checkpoint(tmp_path / "b" / "last.pt")
    assert ckpt["step"] == 2 and ckpt["config"] == src["config"]  # the normalisation comes with the weights
    for k, v in src["model"].items():
        torch.testing.assert_close(ckpt["model"][k], v, atol=1e-6, rtol=0)
    assert metrics["initial_val_loss"] == pytest.approx(src["extra"]["best_val_loss"], rel=1e-4)
    with pytest.raises(CheckpointError, match="cannot start a compact network from its small weights"):
        train(_train_args(data_dir, tmp_path / "c", "--steps", "2", "--preset", "compact",
                          "--init", str(tmp_path / "a" / "best.pt")))
    with pytest.raises(CheckpointError, match="architecture mismatch"):
        train(_train_args(data_dir, tmp_path / "c", "--steps", "2", "--arch", "dncnn",
                          "--init", str(tmp_path / "a" / "best.pt")))


def test_init_narrows_a_compact_checkpoint_to_slim(data_dir, tmp_path):
    from foam_warp.denoise.model import build_model, network_config
    from foam_warp.denoise.checkpoint import save_checkpoint

    source = network_config("unet", "compact", d_scale=0.7, res_scale_d=0.3)
    save_checkpoint(tmp_path / "compact.pt", build_model(source), source)
    train(_train_args(data_dir, tmp_path / "s", "--steps", "1", "--val-every", "1", "--patch", "32",
                      "--batch", "2", "--val-patches", "2", "--preset", "slim",
                      "--init", str(tmp_path / "compact.pt")))
    config = load_checkpoint(tmp_path / "s" / "last.pt")["config"]
    assert config["preset"] == "slim" and config["channels"][0] == 32 and config["decoder_channels"][-1] == 32
    assert config["d_scale"] == 0.7 and config["res_scale_d"] == 0.3


def _cli(*args, env=None):
    return subprocess.run([sys.executable, *args], cwd=REPO, capture_output=True, text=True, timeout=300,
                          env={**os.environ, "OMP_NUM_THREADS": "1", **(env or {})})


def test_train_cli_errors_are_clear(data_dir, tmp_path):
    r = _cli("-m", "training.train", "--data", str(tmp_path / "none"), "--out", str(tmp_path / "r"))
    assert r.returncode == 2 and "Traceback" not in r.stderr and "no such data folder" in r.stderr
    run = tmp_path / "run"
    run.mkdir()
    (run / "last.pt").write_bytes(b"PK\x03\x04 half a checkpoint")
    r = _cli("-m", "training.train", "--data", str(data_dir), "--out", str(run), "--resume", "--preset", "small")
    assert r.returncode == 2 and "Traceback" not in r.stderr
    assert str(run / "last.pt") in r.stderr and "corrupt" in r.stderr


def test_ddp_two_cpu_processes(data_dir, tmp_path):
    """torchrun, 2 processes, gloo: both ranks finish (exit 0) and rank 0 writes the files."""
    run = tmp_path / "ddp"
    r = _cli("-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", "-m", "training.train",
             "--data", str(data_dir), "--out", str(run), "--preset", "small", "--patch", "16", "--batch", "2",
             "--steps", "3", "--val-every", "3", "--val-patches", "4", "--device", "cpu", "--no-progress")
    assert r.returncode == 0, r.stderr[-3000:]
    metrics = json.loads((run / "metrics.json").read_text())
    assert metrics["world_size"] == 2 and metrics["steps"] == 3
    assert load_checkpoint(run / "last.pt")["step"] == 3
    assert not list(run.glob(".*.tmp"))


class _FakeMaps:
    def __init__(self, h, w, device):
        def full(v):
            return wp.full((h, w), value=v, dtype=float, device=device)

        self.depth, self.accel, self.mask = full(math.inf), full(0.0), full(0.0)
        self.depth_f, self.accel_f = full(math.inf), full(0.0)


class _FakeScreen:
    def __init__(self, h, w, device):
        self.maps = _FakeMaps(h, w, device)

    def filter(self, kind, out=None):
        m = self.maps
        M, D, Z = m.mask.numpy(), m.accel.numpy(), m.depth.numpy()
        if kind == "none":
            Ds, Zs = D, Z
        else:
            sigma = 1.5 if kind == "adaptive" else 0.7
            Ds = _smooth_covered(D, M, sigma)
            Zs = np.where(M > 0, _smooth_covered(np.where(M > 0, Z, 0), M, sigma), np.inf)
        accel_f, depth_f = out if out is not None else (m.accel_f, m.depth_f)
        accel_f.assign(Ds.astype(np.float32))
        depth_f.assign(Zs.astype(np.float32))


class FakeSimulation:
    """The Simulation API that generate/evaluate use, on moving noisy blobs."""

    instances = []

    def __init__(self, scene, scene_path=None, device="cpu", write_outputs=True):
        assert write_outputs is False
        FakeSimulation.instances.append(self)
        self.scene, self.device = scene, wp.get_device(device)
        self.screen = _FakeScreen(24, 32, device)
        self.denoiser = None
        if scene.denoiser.kind == "network":
            from foam_warp.denoise.infer import MapDenoiser

            self.denoiser = MapDenoiser(scene.denoiser.checkpoint, device)
        self.foam = None
        self.rng = np.random.default_rng([scene.seed, int(1000 * scene.camera.position[0]) % 997])

    def frames(self):
        h, w = 24, 32
        y, x = np.mgrid[0:h, 0:w]
        for f in range(self.scene.time.frames):
            M = (np.hypot(x - 12 - f, y - 12) < 9).astype(np.float32)
            D = np.where(M > 0, np.abs(self.rng.normal(1.0, 0.5, (h, w))), 0).astype(np.float32)
            Z = np.where(M > 0, 2 + 0.01 * x + self.rng.normal(0, 0.01, (h, w)), np.inf).astype(np.float32)
            m = self.screen.maps
            m.mask.assign(M)
            m.accel.assign(D)
            m.depth.assign(Z)
            if self.denoiser is not None:
                self.denoiser(m)
            else:
                self.screen.filter(self.scene.denoiser.kind)
            yield {"frame": f + 1, "foam": {"foam_count": int((m.accel_f.numpy() > 1.0).sum())}}


def fake_load_scene(path, overrides=()):
    data = {"name": Path(path).stem, "seed": 0, "time": {"fps": 30.0, "frames": 3},
            "camera": {"position": [0.5, 1.0, 2.5], "look_at": [0.5, 0.3, 0.5]},
            "denoiser": {"kind": "network", "checkpoint": "default"}, "foam": {"enabled": True}}
    for item in overrides:
        key, _, value = item.partition("=")
        node = data
        *parents, last = key.split(".")
        for k in parents:
            node = node.setdefault(k, {})
        node[last] = yaml.safe_load(value)

    def ns(d):
        return SimpleNamespace(**{k: ns(v) if isinstance(v, dict) else v for k, v in d.items()})

    return ns(data)


@pytest.fixture
def fake_backend(monkeypatch):
    FakeSimulation.instances = []
    monkeypatch.setattr(generate, "_load_backend", lambda: (fake_load_scene, FakeSimulation))
    monkeypatch.setattr(evaluate, "_load_backend", lambda: (fake_load_scene, FakeSimulation))
    return FakeSimulation


def test_generate_shards_skip_and_manifest(tmp_path, fake_backend):
    out = tmp_path / "gen"
    base = ["--scenes", "a.yaml", "b.yaml", "--out", str(out), "--seeds", "3", "--frames", "4", "--device", "cpu"]
    jobs = generate.job_list(["a.yaml", "b.yaml"], 3)
    assert [(j.index, j.scene_path, j.seed_index) for j in jobs][:4] == [
        (0, "a.yaml", 0), (1, "a.yaml", 1), (2, "a.yaml", 2), (3, "b.yaml", 0)]
    written0 = generate.generate(generate.parse_args(base + ["--shard", "0/2"]), log=lambda s: None)
    written1 = generate.generate(generate.parse_args(base + ["--shard", "1/2"]), log=lambda s: None)
    assert [p.name for p in written0] == [shard_name(j) for j in (0, 2, 4)]
    assert [p.name for p in written1] == [shard_name(j) for j in (1, 3, 5)]
    assert len(fake_backend.instances) == 6
    assert all(s.scene.denoiser.kind == "adaptive" and s.scene.foam.enabled is False for s in fake_backend.instances)
    again = generate.generate(generate.parse_args(base), log=lambda s: None)
    assert again == [] and len(fake_backend.instances) == 6  # finished shards are skipped
    manifest = json.loads((out / "manifest.json").read_text())
    assert [s["job"] for s in manifest["shards"]] == list(range(6)) and manifest["frames"] == 24
    meta = read_shard_meta(out / shard_name(4))
    assert meta["scene"] == "b" and meta["seed"] == 1 and meta["seed_index"] == 1 and meta["frames"] == 4
    assert read_shard_meta(out / shard_name(3))["camera"]["position"] == [0.5, 1.0, 2.5]  # seed index 0
    assert meta["camera"]["position"] != [0.5, 1.0, 2.5]
    with np.load(out / shard_name(4)) as z:
        M, rawD, tgtD, tgtZ = z["M"], z["raw_D"], z["tgt_D"], z["tgt_Z"]
    assert M.shape == (4, 24, 32) and np.all(np.isinf(tgtZ[M == 0])) and not np.array_equal(rawD, tgtD)
    c = M[0] > 0
    np.testing.assert_allclose(tgtD[0][c], _smooth_covered(rawD[0], M[0], 1.5)[c], rtol=1e-5, atol=1e-6)
    store = MapStore(out)  # the generated data feed the trainer's dataset
    assert len(store.frames) == 24


def test_camera_jitter():
    job = generate.Job(5, "scenes/two_boxes.yaml", 2)
    p, t = generate.jitter_camera([0.75, 1.6, 2.6], [0.75, 0.2, 0.5], job, 1.0)
    assert (p, t) == generate.jitter_camera([0.75, 1.6, 2.6], [0.75, 0.2, 0.5], job, 1.0)
    d0 = np.linalg.norm(np.subtract([0.75, 1.6, 2.6], [0.75, 0.2, 0.5]))
    d1 = np.linalg.norm(np.subtract(p, t))
    assert 0.8 * d0 <= d1 <= 1.2 * d0 and p != [0.75, 1.6, 2.6]
    assert generate.jitter_camera([1, 2, 3], [0, 0, 0], generate.Job(0, "x.yaml", 0), 1.0) == ([1, 2, 3], [0, 0, 0])
    with pytest.raises(Exception, match="I/N"):
        generate.parse_shard("3")
    with pytest.raises(Exception, match="0 <= I < N"):
        generate.parse_shard("2/2")


def test_metrics_match_numpy():
    rng = np.random.default_rng(0)
    pred, target = rng.random((10, 12)), rng.random((10, 12))
    mask = (rng.random((10, 12)) > 0.3).astype(np.float32)
    c = mask > 0
    mse = np.mean((pred[c] - target[c]) ** 2)
    assert evaluate.masked_mse(pred, target, mask) == pytest.approx(mse)
    peak = target[c].max() - target[c].min()
    assert evaluate.psnr(pred, target, mask) == pytest.approx(10 * np.log10(peak ** 2 / mse))
    assert evaluate.psnr(target, target, mask) == math.inf
    assert math.isnan(evaluate.masked_mse(pred, target, np.zeros_like(mask)))
    Ds = rng.random((5, 8, 9))
    Ms = (rng.random((5, 8, 9)) > 0.2).astype(np.float32)
    dt = 1 / 30
    series, pooled = evaluate.flicker(Ds, Ms, dt)
    rates = []
    for t in range(1, 5):
        both = (Ms[t] > 0) & (Ms[t - 1] > 0)
        rates.append((Ds[t][both] - Ds[t - 1][both]) / dt)
    np.testing.assert_allclose(series, [r.var() for r in rates], rtol=1e-10)
    assert pooled == pytest.approx(np.concatenate(rates).var(), rel=1e-9)
    still, var0 = evaluate.flicker(np.ones((3, 4, 4)), np.ones((3, 4, 4)), dt)
    assert var0 == 0.0 and np.all(still == 0)
    assert evaluate.foam_summary([3, 9, 6]) == {"max": 9, "mean": 6.0}


def test_report_from_measurements(tmp_path):
    results = []
    for method, scale in (("none", 1.0), ("binomial", 0.5), ("adaptive", 0.0), ("network", 0.2)):
        r = evaluate.MethodResult("tank", method, 1 / 30)
        M = np.ones((6, 7))
        for f in range(3):
            tD = np.full((6, 7), 1.0 + f)
            r.add_frame(tD + scale, np.full((6, 7), 2.0) + scale * 0.01, tD, np.full((6, 7), 2.0), M)
            r.foam.append(int(100 * (1 - scale / 2)))
        r.flicker_series, r.flicker_var, r.ms_per_map = [1.0, 2.0], 1.5, 0.1
        r.sample = {"frame": 2, "raw_D": np.ones((6, 7)), "D_star": np.ones((6, 7)), "M": M}
        results.append(r)
    path = evaluate.write_report(results, tmp_path / "rep", {"device": "cpu"})
    text = path.read_text()
    assert "| network |" in text and "network MSE D 0.04 vs binomial 0.25: lower" in text
    assert "network keeps 90.0% of the adaptive target's mean foam count (at least 90%)" in text
    for name in ("foam_tank.png", "flicker_tank.png", "maps_tank.png", "results.json"):
        assert (tmp_path / "rep" / name).exists()
    summary = {s["method"]: s for s in json.loads((tmp_path / "rep" / "results.json").read_text())["summaries"]}
    assert summary["adaptive"]["mse_d"] == 0.0 and summary["adaptive"]["psnr_d"] == "inf"


def test_evaluate_end_to_end_with_fake_simulation(tmp_path, fake_backend):
    from foam_warp.denoise.checkpoint import save_checkpoint
    from foam_warp.denoise.model import build_model, network_config

    cfg = network_config("unet", "small")
    ckpt = save_checkpoint(tmp_path / "net.pt", build_model(cfg), cfg, step=12)
    dcfg = network_config("dncnn", "small")
    dn = save_checkpoint(tmp_path / "dn.pt", build_model(dcfg), dcfg)
    args = evaluate.parse_args(["--scenes", "tank.yaml", "--checkpoint", str(ckpt), "--dncnn", str(dn),
                                "--out", str(tmp_path / "rep"), "--device", "cpu", "--frames", "4",
                                "--repeats", "2"])
    path = evaluate.evaluate(args, log=lambda s: None)
    kinds = [(s.scene.denoiser.kind, s.scene.denoiser.checkpoint) for s in fake_backend.instances]
    assert [k for k, _ in kinds] == ["none", "binomial", "adaptive", "network", "network"]
    assert kinds[3][1] == str(dn) and kinds[4][1] == str(ckpt)
    summary = {s["method"]: s for s in json.loads((tmp_path / "rep" / "results.json").read_text())["summaries"]}
    assert summary["adaptive"]["mse_d"] == 0.0 and summary["none"]["mse_d"] > summary["binomial"]["mse_d"] > 0
    # an untrained network is the identity: the same maps, foam and flicker as no filter at all
    assert summary["network"]["mse_d"] == pytest.approx(summary["none"]["mse_d"])
    assert summary["network"]["foam_mean"] == summary["none"]["foam_mean"]
    assert summary["none"]["flicker_var"] > summary["adaptive"]["flicker_var"]
    assert all(s["frames"] == 4 and s["ms_per_map"] > 0 for s in summary.values())
    assert "step 12" in path.read_text()


def test_evaluate_variants_with_fake_simulation(tmp_path, fake_backend):
    from foam_warp.denoise.checkpoint import save_checkpoint
    from foam_warp.denoise.model import build_model, network_config

    cfg = network_config("unet", "small")
    a = save_checkpoint(tmp_path / "a.pt", build_model(cfg), cfg, step=3)
    b = save_checkpoint(tmp_path / "b.pt", build_model(cfg), cfg, step=4)
    args = evaluate.parse_args(["--scenes", "tank.yaml", "--checkpoint", str(a), "--variant", f"temporal={b}",
                                "--out", str(tmp_path / "rep"), "--device", "cpu", "--frames", "3",
                                "--repeats", "1", "--methods", "binomial", "adaptive", "network"])
    path = evaluate.evaluate(args, log=lambda s: None)
    kinds = [(s.scene.denoiser.kind, s.scene.denoiser.checkpoint) for s in fake_backend.instances]
    assert kinds == [("binomial", "default"), ("adaptive", "default"), ("network", str(a)), ("network", str(b))]
    assert len({id(s.denoiser) for s in fake_backend.instances[2:]}) == 2  # a fresh denoiser per run
    data = json.loads((tmp_path / "rep" / "results.json").read_text())
    assert [s["method"] for s in data["summaries"]] == ["binomial", "adaptive", "network", "network_temporal"]
    assert [c["method"] for c in data["criteria"]] == ["network", "network_temporal"]
    text = path.read_text()
    assert "- network_temporal: all criteria hold on every scene: no" in text  # untrained: the raw maps
    assert "network_temporal checkpoint" in text and "step 4" in text


def test_export_writes_half_weights_and_card(data_dir, tmp_path):
    from foam_warp.denoise.checkpoint import build_model_from_checkpoint
    from training import export

    run = tmp_path / "run"
    train(_train_args(data_dir, run, "--steps", "2", "--val-every", "2"))
    other = make_synthetic(tmp_path / "other", shards=1, frames=2, seed=4)
    out = tmp_path / "weights" / "default.pt"
    assert export.main([str(run), "--data", str(data_dir), str(other), "--out", str(out)]) == 0
    card = (out.parent / "MODEL_CARD.md").read_text()
    assert "preset `small`" in card and "10 frames in 3 shards" in card
    ckpt = load_checkpoint(out)
    assert all(v.dtype == torch.float16 for v in ckpt["model"].values() if v.is_floating_point())
    assert build_model_from_checkpoint(out).config.preset == "small"
    assert export.main([str(tmp_path / "nothing"), "--out", str(out)]) == 2  # clear error, no traceback
    # Without --out the export stays in the run folder; the shipped weights and card are untouched.
    from foam_warp.denoise.checkpoint import DEFAULT_WEIGHTS

    shipped = [(p, p.stat().st_mtime_ns, p.read_bytes()) for p in (DEFAULT_WEIGHTS, DEFAULT_WEIGHTS.parent / "MODEL_CARD.md")]
    assert export.main([str(run)]) == 0
    assert load_checkpoint(run / "export" / "default.pt")["config"]["preset"] == "small"
    assert (run / "export" / "MODEL_CARD.md").is_file()
    assert all(p.stat().st_mtime_ns == t and p.read_bytes() == b for p, t, b in shipped)
