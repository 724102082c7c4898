"""Map-pair shards on disk and the patch dataset the denoiser trains on.

A data folder holds ``shard-NNNNN.npz`` files (one per generation job, NNNNN its index; compressed)
with float32 arrays ``raw_D, raw_Z, M, tgt_D, tgt_Z`` of shape (n, H, W) (Z is +inf where M = 0) and ``meta``
(a JSON string: scene, seed, camera, dt, ...), plus ``manifest.json`` merging the metas. Readers
do not depend on the manifest: they scan the shard files, so a shard written after the last
manifest update is still used.

For training, each shard is expanded once into an uncompressed cache (``<dir>/cache/<stem>/``:
``maps.npy`` of shape (n, 5, H, W) and ``zstats.npy`` (n, 2) holding each frame's mean and
standard deviation of covered raw depth) that is memory-mapped, so data larger than memory works
and DataLoader workers share pages.
"""
from __future__ import annotations

import json
import os
import shutil
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from foam_warp.io.atomic import atomic_write, atomic_write_text
from foam_warp.scene.errors import UserError

SHARD_ARRAYS = ("raw_D", "raw_Z", "M", "tgt_D", "tgt_Z")
SHARD_GLOB = "shard-*.npz"
MANIFEST_FORMAT = "foam_warp.maps/1"


class DatasetError(UserError):
    """Unusable training data: ``path`` and a one-line ``reason``."""

    def __init__(self, path, reason: str):
        self.path = str(path)
        self.reason = reason
        super().__init__(f"{self.path}: {reason}")


def shard_name(job: int) -> str:
    return f"shard-{job:05d}.npz"


def write_shard(path, arrays: dict[str, np.ndarray], meta: dict) -> None:
    """Write one compressed shard atomically (temporary file in the same folder + rename)."""
    path = Path(path)
    missing = [k for k in SHARD_ARRAYS if k not in arrays]
    if missing:
        raise ValueError(f"shard arrays missing {missing}")
    shapes = {np.shape(arrays[k]) for k in SHARD_ARRAYS}
    if len(shapes) != 1 or len(next(iter(shapes))) != 3:
        raise ValueError(f"shard arrays must share one (n, H, W) shape, got {shapes}")
    data = {k: np.ascontiguousarray(arrays[k], dtype=np.float32) for k in SHARD_ARRAYS}
    data["meta"] = np.array(json.dumps(meta))
    with atomic_write(path, "wb") as f:
        np.savez_compressed(f, **data)


def read_shard_meta(path) -> dict:
    """The meta dict of a shard (plus its frame count and map shape), without loading the maps."""
    path = Path(path)
    try:
        with np.load(path, allow_pickle=False) as z:
            meta = json.loads(str(z["meta"]))
            n, h, w = z["M"].shape
    except Exception as e:
        raise DatasetError(path, f"unreadable shard ({type(e).__name__}: {e})") from None
    return {**meta, "file": path.name, "frames": int(n), "shape": [int(h), int(w)]}


def scan_shards(data_dir) -> list[Path]:
    return sorted(Path(data_dir).glob(SHARD_GLOB))


def summarize_shards(shards: list[dict]) -> dict:
    """The manifest of shard metas (``read_shard_meta``): the shards themselves, their scenes,
    seeds, map shapes, grid resolutions (from ``domain.resolution`` overrides) and frame count."""
    resolutions = {int(item.partition("=")[2]) for s in shards for item in s.get("overrides", [])
                   if item.startswith("domain.resolution=")}
    return {
        "format": MANIFEST_FORMAT,
        "shards": shards,
        "scenes": sorted({s.get("scene", "") for s in shards}),
        "seeds": sorted({s["seed"] for s in shards if "seed" in s}),
        "shapes": [list(t) for t in sorted({tuple(s["shape"]) for s in shards})],
        "resolutions": sorted(resolutions),
        "frames": sum(s["frames"] for s in shards),
    }


def write_manifest(data_dir) -> dict:
    """Merge the metas of every shard present into ``manifest.json`` (atomic); returns it."""
    data_dir = Path(data_dir)
    manifest = summarize_shards([read_shard_meta(p) for p in scan_shards(data_dir)])
    atomic_write_text(data_dir / "manifest.json", json.dumps(manifest, indent=1))
    return manifest


def frame_z_stats(raw_Z: np.ndarray, M: np.ndarray) -> np.ndarray:
    """(n, 2) mean and standard deviation of raw depth over covered nodes, per frame (float64)."""
    out = np.zeros((raw_Z.shape[0], 2))
    for i in range(raw_Z.shape[0]):
        z = raw_Z[i][M[i] > 0.5].astype(np.float64)
        if z.size:
            out[i] = z.mean(), z.std()
    return out


def _check_shard(path: Path, maps: np.ndarray) -> None:
    covered = maps[:, 2] > 0.5
    for i, name in ((0, "raw_D"), (1, "raw_Z"), (3, "tgt_D"), (4, "tgt_Z")):
        bad = covered & ~np.isfinite(maps[:, i])
        if bad.any():
            raise DatasetError(path, f"{name} is not finite at {int(bad.sum())} covered nodes")


def _build_cache(shard: Path, cache: Path) -> None:
    try:
        with np.load(shard, allow_pickle=False) as z:
            maps = np.stack([np.asarray(z[k], dtype=np.float32) for k in SHARD_ARRAYS], axis=1)
            meta = json.loads(str(z["meta"])) if "meta" in z else {}
    except DatasetError:
        raise
    except Exception as e:
        raise DatasetError(shard, f"unreadable shard ({type(e).__name__}: {e})") from None
    _check_shard(shard, maps)
    cache.parent.mkdir(parents=True, exist_ok=True)
    tmp = Path(tempfile.mkdtemp(prefix=f".{cache.name}.", dir=cache.parent))
    try:
        np.save(tmp / "maps.npy", maps)
        np.save(tmp / "zstats.npy", frame_z_stats(maps[:, 1], maps[:, 2]))
        st = shard.stat()
        (tmp / "source.json").write_text(json.dumps({"size": st.st_size, "mtime_ns": st.st_mtime_ns, "meta": meta}))
        if cache.exists():
            shutil.rmtree(cache, ignore_errors=True)
        os.rename(tmp, cache)
    except OSError:
        if not (cache / "source.json").exists():  # another process did not win the race either
            raise
    finally:
        if tmp.exists():
            shutil.rmtree(tmp, ignore_errors=True)


def _cache_fresh(shard: Path, cache: Path) -> bool:
    try:
        src = json.loads((cache / "source.json").read_text())
    except (OSError, ValueError):
        return False
    st = shard.stat()
    return src.get("size") == st.st_size and src.get("mtime_ns") == st.st_mtime_ns


@dataclass
class ShardInfo:
    path: Path
    frames: int
    shape: tuple[int, int]
    meta: dict


class MapStore:
    """Every frame of one or more data folders, memory-mapped; frames are (shard index, frame
    index) pairs over the shards of all folders in the order given.

    ``data_dir`` is a folder or a list of folders (e.g. runs generated at several grid
    resolutions). Each folder's cache is ``<folder>/cache`` unless ``cache_dir`` is given; with
    several folders and one ``cache_dir``, folder ``i`` caches under ``cache_dir/<i>-<name>``.
    """

    def __init__(self, data_dir, cache_dir=None):
        dirs = [Path(d) for d in data_dir] if isinstance(data_dir, (list, tuple)) else [Path(data_dir)]
        if not dirs:
            raise DatasetError(".", "no data folder given")
        self.data_dir = dirs[0]
        self.data_dirs = dirs
        self.shards: list[ShardInfo] = []
        self._maps: list[np.ndarray] = []
        self._zstats: list[np.ndarray] = []
        for i, folder in enumerate(dirs):
            if not folder.is_dir():
                raise DatasetError(folder, "no such data folder")
            paths = scan_shards(folder)
            if not paths:
                raise DatasetError(folder, f"no {SHARD_GLOB} files (run python -m training.generate first)")
            if cache_dir is None:
                cache_root = folder / "cache"
            elif len(dirs) == 1:
                cache_root = Path(cache_dir)
            else:
                cache_root = Path(cache_dir) / f"{i}-{folder.resolve().name}"
            for p in paths:
                cache = cache_root / p.stem
                if not _cache_fresh(p, cache):
                    _build_cache(p, cache)
                maps = np.load(cache / "maps.npy", mmap_mode="r")
                meta = json.loads((cache / "source.json").read_text()).get("meta", {})
                self._maps.append(maps)
                self._zstats.append(np.load(cache / "zstats.npy"))
                self.shards.append(ShardInfo(p, maps.shape[0], (maps.shape[2], maps.shape[3]), meta))
        self.cache_dir = Path(cache_dir) if cache_dir is not None else dirs[0] / "cache"
        self.frames = [(s, f) for s, info in enumerate(self.shards) for f in range(info.frames)]
        if not self.frames:
            raise DatasetError(self.data_dir, "the shards hold no frames")

    def maps(self, frame_id: int) -> np.ndarray:
        """(5, H, W) raw_D, raw_Z, M, tgt_D, tgt_Z of a frame (read-only memory map)."""
        s, f = self.frames[frame_id]
        return self._maps[s][f]

    def z_stats(self, frame_id: int) -> np.ndarray:
        s, f = self.frames[frame_id]
        return self._zstats[s][f]


def split_frames(store: MapStore, mode: str = "auto", val_fraction: float = 0.1,
                 window: int = 1) -> tuple[list[int], list[int]]:
    """Deterministic train / validation frame ids.

    ``shard``: whole shards (scene runs) are held out, evenly spaced over the sorted shard list;
    ``frame``: the last ``val_fraction`` of every shard's frames, at least ``window`` of them (a
    contiguous block, so the validation frames are not neighbours of training frames except at
    one boundary);
    ``auto``: ``shard`` with 4 or more shards, else ``frame``.
    """
    n = len(store.shards)
    if mode == "auto":
        mode = "shard" if n >= 4 else "frame"
    if not 0.0 < val_fraction < 1.0:
        raise ValueError("val_fraction must be in (0, 1)")
    val: set[int] = set()
    if mode == "shard":
        if n < 2:
            raise DatasetError(store.data_dir, "a shard split needs at least 2 shards")
        n_val = min(n - 1, max(1, round(n * val_fraction)))
        val_shards = {int((i + 0.5) * n / n_val) for i in range(n_val)}
        val = {k for k, (s, _) in enumerate(store.frames) if s in val_shards}
    elif mode == "frame":
        for s, info in enumerate(store.shards):
            n_val = min(info.frames - 1, max(window, int(np.ceil(info.frames * val_fraction)))) if info.frames > 1 else 0
            val |= {k for k, (ss, f) in enumerate(store.frames) if ss == s and f >= info.frames - n_val}
    else:
        raise ValueError(f"split mode must be auto, shard or frame; got {mode!r}")
    train = [k for k in range(len(store.frames)) if k not in val]
    if not train or not val:
        raise DatasetError(store.data_dir, f"too little data for a {mode} split "
                                           f"({len(train)} training, {len(val)} validation frames)")
    return train, sorted(val)


def estimate_normalization(store: MapStore, frame_ids: list[int], max_frames: int = 64,
                           z_eps: float = 1e-6) -> dict:
    """Normalisation constants of model.NetworkConfig from training frames (see model.py).

    d_scale: 99th percentile of covered raw D; res_scale_d / res_scale_z: RMS of the residual
    (target - raw) over covered nodes, in units of d_scale and of each frame's depth std.
    Degenerate values (all zero) fall back to 1.
    """
    ids = [frame_ids[i] for i in np.linspace(0, len(frame_ids) - 1, min(max_frames, len(frame_ids))).astype(int)]
    d_vals, rd, rz = [], [], []
    for k in ids:
        m = np.asarray(store.maps(k))
        cov = m[2] > 0.5
        if not cov.any():
            continue
        std = max(float(store.z_stats(k)[1]), z_eps)
        d_vals.append(m[0][cov])
        rd.append(m[3][cov] - m[0][cov])
        rz.append((m[4][cov] - m[1][cov]) / std)
    if not d_vals:
        return {"d_scale": 1.0, "res_scale_d": 1.0, "res_scale_z": 1.0}
    d_all = np.concatenate(d_vals).astype(np.float64)
    d_scale = float(np.percentile(d_all, 99)) if d_all.size else 0.0
    d_scale = d_scale if d_scale > 0 and np.isfinite(d_scale) else 1.0
    rms_d = float(np.sqrt(np.mean(np.concatenate(rd).astype(np.float64) ** 2))) / d_scale
    rms_z = float(np.sqrt(np.mean(np.concatenate(rz).astype(np.float64) ** 2)))
    return {"d_scale": d_scale,
            "res_scale_d": rms_d if rms_d > 0 and np.isfinite(rms_d) else 1.0,
            "res_scale_z": rms_z if rms_z > 0 and np.isfinite(rms_z) else 1.0}


class PatchDataset:
    """Random ``patch`` x ``patch`` crops of the given frames (a torch map-style Dataset).

    Item i of epoch e is drawn from a generator seeded by (seed, e, i), so the data are the same
    on every rank and every rerun. A crop covering less than ``min_coverage`` of its nodes is
    rejected and redrawn (up to ``tries`` times, then the best crop seen is kept). Maps smaller
    than the patch are padded as uncovered. Items: {"maps": (5, p, p) float32 (raw_D, raw_Z, M,
    tgt_D, tgt_Z), "z_stats": (2,) the frame's covered-depth mean and std}.

    ``window`` > 1 (temporal training): an item is the same crop of ``window`` consecutive
    frames of one run, all among ``frame_ids``, oldest first: "maps" (window, 5, p, p) and
    "z_stats" (window, 2); the coverage test applies to the newest frame.
    """

    def __init__(self, store: MapStore, frame_ids: list[int], patch: int = 128, length: int = 1024,
                 min_coverage: float = 0.1, seed: int = 0, tries: int = 16, window: int = 1):
        if window < 1:
            raise ValueError("window must be >= 1")
        ids = set(frame_ids)
        # a frame id k ends a window when the window - 1 ids before it are frames of its run
        ends = [k for k in frame_ids
                if all(k - j in ids and store.frames[k - j][0] == store.frames[k][0] for j in range(1, window))]
        if not ends:
            raise DatasetError(store.data_dir, f"no run has {window} consecutive frames in this split"
                               if window > 1 else "no frames in this split")
        self.store, self.frame_ids = store, ends
        self.patch, self.length, self.min_coverage = patch, length, min_coverage
        self.seed, self.tries, self.epoch, self.window = seed, tries, 0, window

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __len__(self) -> int:
        return self.length

    def _crop(self, m: np.ndarray, y: int, x: int) -> np.ndarray:
        p = self.patch
        out = np.zeros((5, p, p), np.float32)
        out[1] = out[4] = np.inf
        c = m[:, y:y + p, x:x + p]
        out[:, :c.shape[1], :c.shape[2]] = c
        return out

    def __getitem__(self, i: int):
        import torch

        rng = np.random.default_rng([self.seed, self.epoch, i])
        p = self.patch
        best, best_cov = None, -1.0
        for _ in range(self.tries):
            k = self.frame_ids[int(rng.integers(len(self.frame_ids)))]
            m = self.store.maps(k)
            h, w = m.shape[1:]
            y = int(rng.integers(max(h - p, 0) + 1))
            x = int(rng.integers(max(w - p, 0) + 1))
            cov = float((m[2, y:y + p, x:x + p] > 0.5).sum()) / (p * p)
            if cov > best_cov:
                best, best_cov = (k, y, x), cov
            if cov >= self.min_coverage:
                break
        k, y, x = best
        ks = range(k - self.window + 1, k + 1)
        crops = np.stack([self._crop(self.store.maps(j), y, x) for j in ks])
        zs = np.stack([self.store.z_stats(j).astype(np.float32) for j in ks])
        if self.window == 1:
            crops, zs = crops[0], zs[0]
        return {"maps": torch.from_numpy(crops), "z_stats": torch.from_numpy(zs)}
