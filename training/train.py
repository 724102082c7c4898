"""Train the map denoiser on Warp-generated map pairs (Kim & Kim 2022, Eq 7).

    python -m training.train --data DIR --out RUN [--preset paper|compact|compact_half|small|fast] [--arch unet|dncnn]
        [--steps N] [--batch B] [--lr LR] [--resume]
    torchrun --nproc_per_node=G -m training.train --data DIR --out RUN ...      (DDP, one GPU each)

Random 128x128 patches of (raw -> adaptive-filtered) map pairs; loss = mean squared error between
the predicted residual and (target - input) in normalised residual units over covered nodes
(Eq 7; model.residual_loss); Adam (0.9, 0.999) with an exponential learning-rate schedule
(ExponentialLR stepped every ``--lr-every`` steps). The validation split is evaluated every
``--val-every`` steps; RUN/last.pt (model, config, optimizer, scheduler, step) is written then and
RUN/best.pt when the validation loss improves, with RUN/history.json, RUN/loss.png and at the end
RUN/metrics.json (samples per second, losses). ``--resume`` continues from RUN/last.pt; ``--init CKPT``
starts a new run from a checkpoint's weights (fine-tuning, with a fresh optimiser).

``--temporal`` trains a network with the previous frame's refined maps as input (model.py) on
windows of ``--window`` consecutive frames of a run (training/temporal_loss.py): the first frame
without a previous one (a run's first frame, a cut), each later one on the network's own output
for the frame before, gradients through the whole window; the loss adds ``--temporal-weight``
times the mean squared frame-to-frame change of the refined maps (the flicker of Fig 25).

``--until-flat F`` stops once the validation loss has been flat over the last fifth of the steps
(max / min - 1 <= F over the validations there, at least 4 of them; not before ``--min-steps``),
the convergence rule of the shipped weights; ``metrics.json`` records whether and where it held.

Under torchrun (WORLD_SIZE > 1) it runs DistributedDataParallel: NCCL on CUDA (device
cuda:LOCAL_RANK), gloo on CPU, a DistributedSampler over the patches, rank 0 writing every file.
``--batch`` is per process.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
import time
from pathlib import Path

import torch
from torch.nn.parallel import DistributedDataParallel
from torch.utils.data import DataLoader
from torch.utils.data.distributed import DistributedSampler

from foam_warp.denoise.checkpoint import (CheckpointError, check_architecture, config_from_checkpoint,
                                          load_checkpoint, load_state, save_checkpoint)
from foam_warp.denoise.model import (ARCHS, PRESETS, build_model, count_parameters, network_config, temporal_state,
                                     normalize_maps, residual_loss, residual_target)
from foam_warp.denoise.narrow import preset_state
from foam_warp.io.atomic import atomic_output_path, atomic_write_text
from foam_warp.scene.errors import UserError
from training.dataset import MapStore, PatchDataset, estimate_normalization, split_frames
from training.distributed import DistContext
from training.temporal_loss import flat_since, window_loss


def parse_args(argv=None) -> argparse.Namespace:
    p = argparse.ArgumentParser(prog="python -m training.train", description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, nargs="+",
                   help="folder(s) of shard-*.npz files (training.generate); several are merged")
    p.add_argument("--out", required=True, help="run folder for checkpoints, curves and metrics")
    p.add_argument("--arch", choices=ARCHS, default=None, help="network (default unet; on resume: the checkpoint's)")
    p.add_argument("--preset", choices=PRESETS, default=None, help="sizes (default paper; on resume: the checkpoint's)")
    p.add_argument("--steps", type=int, default=5000, help="total optimiser steps")
    p.add_argument("--time-limit", type=float, default=None, metavar="MINUTES",
                   help="stop after this much wall time (validating and checkpointing first); "
                        "--resume continues towards --steps")
    p.add_argument("--batch", type=int, default=16, help="patches per step and process")
    p.add_argument("--patch", type=int, default=128, help="patch size in map nodes")
    p.add_argument("--lr", type=float, default=2e-4, help="initial learning rate")
    p.add_argument("--lr-gamma", type=float, default=0.8, help="ExponentialLR factor per --lr-every steps")
    p.add_argument("--lr-every", type=int, default=1000, help="steps per learning-rate decay")
    p.add_argument("--val-every", type=int, default=250, help="steps between validations and checkpoints")
    p.add_argument("--val-patches", type=int, default=256, help="validation patches (fixed set)")
    p.add_argument("--val-fraction", type=float, default=0.1)
    p.add_argument("--split", choices=("auto", "shard", "frame"), default="auto")
    p.add_argument("--min-coverage", type=float, default=0.1, help="reject patches less covered than this")
    p.add_argument("--epoch-steps", type=int, default=500, help="steps per data epoch (sampler reshuffle)")
    p.add_argument("--workers", type=int, default=None, help="DataLoader workers (default 4 on CUDA, 0 on CPU)")
    p.add_argument("--device", default="auto", help="auto | cpu | cuda (cuda:LOCAL_RANK under torchrun)")
    p.add_argument("--amp", choices=("auto", "on", "off"), default="auto", help="bf16 autocast (auto: on CUDA)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cache", default=None, help="uncompressed cache folder (default DATA/cache)")
    p.add_argument("--temporal", action="store_true",
                   help="previous-frame input (a new run only; on resume: the checkpoint's; with --init of a "
                        "non-temporal checkpoint: its weights, the previous frame's inputs at zero weight)")
    p.add_argument("--window", type=int, default=3, help="frames per temporal training window")
    p.add_argument("--temporal-weight", type=float, default=0.003,
                   help="weight of the frame-to-frame change in the loss (temporal networks)")
    p.add_argument("--until-flat", type=float, default=None, metavar="F",
                   help="stop when the validation loss varied by at most F (e.g. 0.02) over the last fifth of the steps")
    p.add_argument("--min-steps", type=int, default=0,
                   help="--until-flat applies from this step on (a decaying learning rate flattens the loss early)")
    p.add_argument("--resume", action="store_true", help="continue from OUT/last.pt if it exists")
    p.add_argument("--init", default=None, metavar="CKPT",
                   help="a new run starts from these weights, with their architecture and normalisation "
                        "(fine-tuning: a fresh optimiser at --lr); not used when --resume finds OUT/last.pt")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")
    args = p.parse_args(argv)
    if args.steps < 1 or args.batch < 1 or args.val_every < 1 or args.lr_every < 1 or args.epoch_steps < 1:
        p.error("--steps, --batch, --val-every, --lr-every and --epoch-steps must be >= 1")
    if args.window < 2 or args.temporal_weight < 0 or (args.until_flat is not None and args.until_flat <= 0):
        p.error("--window must be >= 2, --temporal-weight >= 0, --until-flat > 0")
    return args


def _batch_loss(model, config, batch, device, amp: bool, temporal_weight: float = 0.0):
    """The loss of a batch: (mean loss, sum of squared errors, number of terms); Eq 7 on single
    frames, the window loss of training/temporal_loss.py for a temporal network."""
    maps = batch["maps"].to(device, non_blocking=True)
    zs = batch["z_stats"].to(device, non_blocking=True)
    if config.temporal:
        return window_loss(model, config, maps, zs, amp, temporal_weight)
    D, Z, M, tD, tZ = maps.unbind(1)
    z_stats = (zs[:, 0].view(-1, 1, 1), zs[:, 1].view(-1, 1, 1).clamp_min(config.z_eps))
    norm = normalize_maps(config, D, Z, M, z_stats)
    r_true = residual_target(config, norm, D, Z, tD, tZ)
    with torch.autocast(device.type, dtype=torch.bfloat16, enabled=amp):
        r_pred = model(norm.x)
    loss = residual_loss(r_pred.float(), r_true, norm.covered)
    count = 2.0 * norm.covered.sum()
    return loss, loss.detach() * count.clamp_min(1.0), count


def _validate(model, config, loader, ctx: DistContext, amp: bool, temporal_weight: float = 0.0) -> float:
    model.eval()
    acc = torch.zeros(2, dtype=torch.float64, device=ctx.device)
    with torch.no_grad():
        for batch in loader:
            _, sq, count = _batch_loss(model, config, batch, ctx.device, amp, temporal_weight)
            acc += torch.stack([sq.double(), count.double()])
    model.train()
    acc = ctx.all_sum(acc)
    return float(acc[0] / acc[1].clamp_min(1.0))


def plot_history(history: list[dict], path: Path) -> None:
    """Loss curve (training loss per logging interval, validation loss) as a PNG."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(6, 4))
    tr = [(h["step"], h["train_loss"]) for h in history if h.get("train_loss") is not None]
    va = [(h["step"], h["val_loss"]) for h in history if h.get("val_loss") is not None]
    if tr:
        ax.plot(*zip(*tr), label="training")
    if va:
        ax.plot(*zip(*va), "o-", label="validation")
    ax.set_xlabel("step")
    ax.set_ylabel("residual MSE (Eq 7, normalised units)")
    ax.set_yscale("log")
    ax.grid(True, alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with atomic_output_path(path) as tmp:
        fig.savefig(tmp, dpi=100, format="png")
    plt.close(fig)


def _write_json(path: Path, data) -> None:
    atomic_write_text(path, json.dumps(data, indent=1))


def train(args: argparse.Namespace) -> dict:
    """Run (or resume) one training; returns the metrics written to OUT/metrics.json (rank 0)."""
    ctx = DistContext(args.device)
    try:
        return _train(args, ctx)
    finally:
        ctx.close()


def _train(args, ctx: DistContext) -> dict:
    out = Path(args.out)
    device = ctx.device
    amp = args.amp == "on" or (args.amp == "auto" and device.type == "cuda")
    workers = args.workers if args.workers is not None else (4 if device.type == "cuda" else 0)
    if ctx.main:
        out.mkdir(parents=True, exist_ok=True)
        store = MapStore(args.data, args.cache)  # rank 0 builds the cache, the others then map it
    ctx.barrier()
    if not ctx.main:
        store = MapStore(args.data, args.cache)
    train_ids, val_ids = split_frames(store, args.split, args.val_fraction,
                                      window=args.window if args.temporal else 1)

    last = out / "last.pt"
    ckpt = None
    if args.resume and last.exists():
        ckpt = load_checkpoint(last)
        config = config_from_checkpoint(last, ckpt)
        check_architecture(last, config, args.arch, args.preset)
    elif args.init:
        init = load_checkpoint(args.init)
        config = config_from_checkpoint(args.init, init)
        init_state = {k: v.float() for k, v in init["model"].items()}
        if args.preset not in (None, config.preset) and config.arch == "unet" and args.arch in (None, "unet"):
            try:  # a smaller U-Net from these weights (narrow.py)
                config, init_state = preset_state(config, init_state, args.preset)
            except ValueError as e:
                raise CheckpointError(args.init, f"cannot start a {args.preset} network from its {config.preset} "
                                                 f"weights: {e}") from None
        check_architecture(args.init, config, args.arch, args.preset)
        if args.temporal and not config.temporal:
            config, init_state = temporal_state(config, init_state)
    else:
        norm = estimate_normalization(store, train_ids)
        config = network_config(args.arch or "unet", args.preset or "paper", temporal=args.temporal, **norm)
    torch.manual_seed(args.seed)
    model = build_model(config)
    start_step = 0
    history: list[dict] = []
    best_val = math.inf
    if ckpt is not None:
        load_state(last, model, ckpt["model"])
        start_step = int(ckpt["step"])
        history = list(ckpt["extra"].get("history", []))
        best_val = float(ckpt["extra"].get("best_val_loss", math.inf))
    elif args.init:
        load_state(args.init, model, init_state)
    model.to(device)
    if device.type == "cuda":
        model.to(memory_format=torch.channels_last)
        model.memory_format = torch.channels_last
    net = DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda" else None) \
        if ctx.world > 1 else model
    optimizer = torch.optim.Adam(net.parameters(), lr=args.lr, betas=(0.9, 0.999))
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=args.lr_gamma)
    if ckpt is not None:
        if ckpt.get("optimizer") is not None:
            optimizer.load_state_dict(ckpt["optimizer"])
        if ckpt.get("scheduler") is not None:
            scheduler.load_state_dict(ckpt["scheduler"])

    window = args.window if config.temporal else 1
    tw = args.temporal_weight if config.temporal else 0.0
    train_set = PatchDataset(store, train_ids, args.patch, args.batch * ctx.world * args.epoch_steps,
                             args.min_coverage, seed=args.seed, window=window)
    val_set = PatchDataset(store, val_ids, args.patch, args.val_patches, args.min_coverage, seed=args.seed + 1,
                           window=window)
    train_sampler = DistributedSampler(train_set, ctx.world, ctx.rank, shuffle=True, seed=args.seed,
                                       drop_last=True) if ctx.world > 1 else None
    val_sampler = DistributedSampler(val_set, ctx.world, ctx.rank, shuffle=False) if ctx.world > 1 else None
    loader_kw = dict(num_workers=workers, pin_memory=device.type == "cuda")
    train_loader = DataLoader(train_set, batch_size=args.batch, sampler=train_sampler, drop_last=True, **loader_kw)
    val_loader = DataLoader(val_set, batch_size=args.batch, sampler=val_sampler, **loader_kw)

    extra_base = {
        "train_args": {k: v for k, v in vars(args).items()},
        "data": {"dirs": [str(Path(d).resolve()) for d in args.data], "shards": len(store.shards),
                 "train_frames": len(train_ids), "val_frames": len(val_ids),
                 "scenes": sorted({s.meta.get("scene", "") for s in store.shards})},
        "world_size": ctx.world,
        "parameters": count_parameters(model),
    }

    def save(step: int, val_loss: float) -> None:
        nonlocal best_val
        improved = val_loss < best_val
        best_val = min(best_val, val_loss)
        extra = {**extra_base, "history": history, "best_val_loss": best_val, "val_loss": val_loss}
        save_checkpoint(last, net, config, optimizer, step, extra, scheduler)
        if improved:
            save_checkpoint(out / "best.pt", net, config, None, step, extra, None)
        _write_json(out / "history.json", history)
        plot_history(history, out / "loss.png")

    from tqdm import tqdm

    bar = tqdm(total=args.steps, initial=start_step, disable=not ctx.main or args.no_progress,
               desc="train", dynamic_ncols=True)
    if start_step == 0:
        val_loss = _validate(net, config, val_loader, ctx, amp, tw)
        history.append({"step": 0, "train_loss": None, "val_loss": val_loss, "lr": args.lr})
        if ctx.main:
            save(0, val_loss)
    net.train()
    step = start_step
    run_loss = torch.zeros((), device=device)
    run_n = 0
    t0, samples, t_excluded = None, 0, 0.0  # validation and checkpoint time is not training time
    val_loss = history[-1]["val_loss"] if history else math.inf
    deadline = time.perf_counter() + 60.0 * args.time_limit if args.time_limit else None
    stopped_early = False
    converged_at = (start_step if args.until_flat and start_step >= args.min_steps
                    and flat_since(history, args.until_flat) else None)
    stopped_early = converged_at is not None
    while step < args.steps and not stopped_early:
        train_set.set_epoch(step)  # unique per data pass, also after a resume
        if train_sampler is not None:
            train_sampler.set_epoch(step)
        for batch in train_loader:
            if step >= args.steps:
                break
            loss, _, _ = _batch_loss(net, config, batch, device, amp, tw)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            step += 1
            if step % args.lr_every == 0:
                scheduler.step()
            run_loss += loss.detach()
            run_n += 1
            if t0 is None:  # the first step (allocation, autotuning) is not timed
                if device.type == "cuda":
                    torch.cuda.synchronize(device)
                t0 = time.perf_counter()
            else:
                samples += args.batch * ctx.world
            bar.update(1)
            if deadline is not None and step < args.steps and step % 10 == 0:
                # every rank reaches this at the same step, so the decision is collective
                late = time.perf_counter() > deadline
                if ctx.world > 1:
                    late = bool(ctx.all_sum(torch.tensor([float(late)], device=device)).item() > 0)
                stopped_early = late
            if step % args.val_every == 0 or step == args.steps or stopped_early:
                train_loss = float(ctx.all_sum(run_loss.clone()) / (run_n * ctx.world))
                run_loss.zero_()
                run_n = 0
                tv = time.perf_counter()
                val_loss = _validate(net, config, val_loader, ctx, amp, tw)
                history.append({"step": step, "train_loss": train_loss, "val_loss": val_loss,
                                "lr": optimizer.param_groups[0]["lr"]})
                if args.until_flat is not None and converged_at is None and step >= args.min_steps:
                    converged_at = step if flat_since(history, args.until_flat) else None
                    stopped_early = stopped_early or converged_at is not None
                bar.set_postfix(train=f"{train_loss:.4g}", val=f"{val_loss:.4g}")
                if ctx.main:
                    save(step, val_loss)
                ctx.barrier()
                t_excluded += time.perf_counter() - tv
            if stopped_early:
                break
    if device.type == "cuda":
        torch.cuda.synchronize(device)
    elapsed = time.perf_counter() - t0 - t_excluded if t0 is not None else 0.0
    bar.close()
    metrics = {
        "steps": step,
        "steps_this_run": step - start_step,
        "stopped_at_time_limit": stopped_early and converged_at is None,
        "converged_at_step": converged_at,
        "convergence_rule": (f"validation loss max/min - 1 <= {args.until_flat} over the last fifth of the steps"
                             if args.until_flat else None),
        "temporal": config.temporal,
        "temporal_weight": tw,
        "batch_per_process": args.batch,
        "world_size": ctx.world,
        "device": torch.cuda.get_device_name(device) if device.type == "cuda" else "cpu",
        "samples_per_second": samples / elapsed if elapsed > 0 else None,
        "elapsed_s": elapsed,
        "amp_bf16": amp,
        "arch": config.arch,
        "preset": config.preset,
        "parameters": count_parameters(model),
        "train_loss": next((h["train_loss"] for h in reversed(history) if h.get("train_loss") is not None), None),
        "val_loss": val_loss,
        "best_val_loss": best_val,
        "initial_val_loss": history[0]["val_loss"] if history else None,
    }
    if ctx.main:
        _write_json(out / "metrics.json", metrics)
    ctx.barrier()
    return metrics


def main(argv=None) -> int:
    args = parse_args(argv)
    try:
        train(args)
    except UserError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
