"""Training GCNet (``gcnet train``): SGD + ExponentialLR, per-epoch validation, checkpoints,
resume, and data-parallel training through PyTorch's own DDP when started with torchrun.

One step is one pair (the releases' batch size). Under torchrun every process trains on its own
share of the pairs (DistributedSampler) and DDP averages the gradients, so the replicas stay
identical; validation, checkpoints and logs happen on rank 0, and the decisions taken there
(the saliency switch) are broadcast to every rank.

Files in ``out_dir``: ``last.pt`` (every epoch), ``best.pt`` (best validation inlier ratio of
the h level; without validation the lowest training loss), ``history.json`` (one record per
epoch) and ``curve.png``. An ``out_dir`` that already holds a run is refused unless the run is
resumed (``resume``) or replaced (``overwrite``). Each epoch logs one line (INFO), and the end
one naming the best checkpoint.
"""

from __future__ import annotations

import json
import logging
import math
import os
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch

from ._atomic import atomic_path, write_text
from .model.inputs import batch_to_device, calibrate_neighbor_limits
from .model.checkpoint import load_checkpoint, save_checkpoint
from .model.config import GCNetConfig, get_config
from .model.gcnet import GCNet
from .model.loss import GCNetLoss, feature_nearest
from .model.training_pairs import GCNetPairs, collate_single

__all__ = ["TrainOptions", "train", "match_metrics", "existing_run", "epoch_line", "best_line"]

log = logging.getLogger(__name__)
LEVELS = ("h", "m", "l")


@dataclass
class TrainOptions:
    out_dir: str | os.PathLike = "runs/gcnet"
    epochs: int | None = None  # None: config.training.epochs
    device: str = "cpu"
    seed: int = 0
    workers: int = 0  # DataLoader worker processes
    steps_per_epoch: int | None = None  # cap on training pairs per epoch (per process)
    max_val_pairs: int | None = None
    resume: str | os.PathLike | None = None  # a checkpoint, or "auto" for out_dir/last.pt if present
    calibration_pairs: int = 50
    progress: bool = True
    num_threads: int | None = None  # torch / native threads per process
    overwrite: bool = False  # replace a run already in out_dir (else it is refused unless resumed)


# The files of a run in out_dir: what refuses a fresh start there, and what overwrite removes.
RUN_FILES = ("last.pt", "best.pt", "history.json", "curve.png")


def existing_run(out_dir) -> list[str]:
    """The files of a training run already in ``out_dir`` (none: an empty list)."""
    return [name for name in RUN_FILES if (Path(out_dir) / name).exists()]


def _metric(record: dict) -> float:
    """What best.pt is chosen by: the validation inlier ratio (h level), else minus the training loss."""
    return record.get("val_ir_h", -record.get("train_loss", math.inf))


def epoch_line(record: dict, epochs: int) -> str:
    """One human-readable line for a history record:
    ``epoch 3/12: loss 0.412, val loss 0.503, val IR 31.0 %, val FMR 71.2 %, 8.1 s``."""
    parts = [f"loss {record['train_loss']:.3f}" if "train_loss" in record else "no steps"]
    if "val_loss" in record:
        parts.append(f"val loss {record['val_loss']:.3f}")
    if "val_ir_h" in record:
        parts.append(f"val IR {100 * record['val_ir_h']:.1f} %")
    if "val_fmr_h" in record:
        parts.append(f"val FMR {100 * record['val_fmr_h']:.1f} %")
    parts.append(f"{record['seconds']:.1f} s")
    if record.get("skipped"):
        parts.append(f"{record['skipped']} of {record['steps']} pairs skipped (non-finite loss)")
    return f"epoch {record['epoch']}/{epochs}: " + ", ".join(parts)


def best_line(history: list[dict], out_dir) -> str | None:
    """The line naming the best checkpoint of ``history`` (None before the first epoch)."""
    if not history:
        return None
    best = max(history, key=_metric)  # the first of equals, as training keeps it
    if "val_ir_h" in best:
        why = f"val IR {100 * best['val_ir_h']:.1f} %"
    else:
        why = f"no validation: lowest training loss {best.get('train_loss', math.nan):.3f}"
    return f"best checkpoint: {Path(out_dir) / 'best.pt'} (epoch {best['epoch']}, {why})"


def _distributed() -> tuple[int, int]:
    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not torch.distributed.is_initialized():
        raise RuntimeError("WORLD_SIZE > 1 but no process group: start with torchrun (gcnet train calls "
                           "init_distributed for you)")
    if world > 1:
        return torch.distributed.get_rank(), torch.distributed.get_world_size()
    return 0, 1


def init_distributed(device: str) -> bool:
    """Join the torchrun process group (gloo on CPU, nccl on CUDA); False when not under torchrun."""
    if int(os.environ.get("WORLD_SIZE", "1")) <= 1 or torch.distributed.is_initialized():
        return torch.distributed.is_available() and torch.distributed.is_initialized()
    backend = "nccl" if device.startswith("cuda") else "gloo"
    torch.distributed.init_process_group(backend=backend)
    if device.startswith("cuda"):
        torch.cuda.set_device(int(os.environ.get("LOCAL_RANK", "0")))
    return True


def close_distributed() -> None:
    """Leave the process group (if any) before the interpreter exits: a gloo group left to the
    interpreter's teardown can abort the process ("terminate called without an active
    exception") after training has finished. The DistributedDataParallel wrapper sits in
    reference cycles, so its reducer would otherwise be freed by a later garbage collection,
    after the group it works on is gone: collect it first, and let every rank arrive before
    the group goes."""
    if torch.distributed.is_available() and torch.distributed.is_initialized():
        import gc

        gc.collect()
        torch.distributed.barrier()
        torch.distributed.destroy_process_group()
        gc.collect()


@torch.no_grad()
def match_metrics(output: dict, batch: dict, config: GCNetConfig, *, num_points: int = 1000, seed: int = 0) -> dict:
    """Per level, the inlier ratio of feature nearest-neighbour matches from up to
    ``num_points`` random source points to all target points (|T x - y| <
    eval_inlier_threshold), as the benchmarks' IR / FMR use it."""
    n_src = int(batch["lengths"][0][0])
    points = batch["points"][0].cpu().double()
    T = batch["T_target_source"].cpu().double()
    gen = torch.Generator().manual_seed(seed)
    rows = torch.randperm(n_src, generator=gen)[:num_points]
    moved = points[rows] @ T[:3, :3].T + T[:3, 3]
    out = {}
    for name in LEVELS:
        feats = output[f"feats_{name}"].float().cpu()
        src, tgt = feats[rows], feats[n_src:]
        nearest = feature_nearest(src, tgt)
        dist = (moved - points[n_src:][nearest]).norm(dim=1)
        ir = float((dist < config.training.eval_inlier_threshold).double().mean()) if len(dist) else 0.0
        out[f"ir_{name}"] = ir
        out[f"fmr_{name}"] = float(ir > config.training.fmr_ratio)
    return out


def replica_spread(model: torch.nn.Module) -> float:
    """Largest difference between any rank's parameters and rank 0's (0.0 when alone): DDP
    replicas must stay identical, and training checks it every epoch."""
    flat = torch.cat([p.detach().reshape(-1) for p in model.parameters()]).float()
    if not (torch.distributed.is_available() and torch.distributed.is_initialized()):
        return 0.0
    gathered = [torch.empty_like(flat) for _ in range(torch.distributed.get_world_size())]
    torch.distributed.all_gather(gathered, flat)
    return float(max((g - gathered[0]).abs().max() for g in gathered))


def _loader(pairs: GCNetPairs, shuffle: bool, seed: int, workers: int, world: int, rank: int):
    sampler = None
    if world > 1:
        sampler = torch.utils.data.distributed.DistributedSampler(pairs, world, rank, shuffle=shuffle, seed=seed)
    generator = torch.Generator().manual_seed(seed)
    return torch.utils.data.DataLoader(pairs, batch_size=1, shuffle=shuffle and sampler is None, sampler=sampler,
                                       num_workers=workers, collate_fn=collate_single, generator=generator)


def _progress(iterable, total, desc, enabled):
    if not enabled:
        return iterable
    from tqdm import tqdm

    return tqdm(iterable, total=total, desc=desc, leave=False, dynamic_ncols=True)


def _validate(model, loss_fn, val_set, config, options, use_saliency, device) -> dict:
    model.eval()
    sums: dict[str, float] = {}
    count = 0
    pairs = GCNetPairs(val_set, config, augment=False, seed=options.seed)
    total = len(pairs) if options.max_val_pairs is None else min(len(pairs), options.max_val_pairs)
    with torch.inference_mode():
        for index in _progress(range(total), total, "validate", options.progress):
            batch = batch_to_device(pairs[index], device)
            out = model(batch)
            values = {k: float(v) for k, v in loss_fn(out, batch, use_saliency=use_saliency).items()}
            values.update(match_metrics(out, batch, config, seed=options.seed + index))
            for key, value in values.items():
                sums[key] = sums.get(key, 0.0) + value
            count += 1
    model.train()
    return {f"val_{k}": v / max(count, 1) for k, v in sums.items()}


def _plot_history(history: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, (ax_loss, ax_ir) = plt.subplots(1, 2, figsize=(10, 4))

    def curve(ax, key, label):
        points = [(h["epoch"], h[key]) for h in history if key in h]
        if points:
            ax.plot(*zip(*points), marker=".", label=label)

    curve(ax_loss, "train_loss", "train loss")
    curve(ax_loss, "val_loss", "validation loss")
    ax_loss.set_xlabel("epoch")
    ax_loss.legend()
    for name in LEVELS:
        curve(ax_ir, f"val_ir_{name}", f"validation IR ({name})")
    ax_ir.set_xlabel("epoch")
    ax_ir.set_ylim(0, 1)
    from matplotlib.ticker import MaxNLocator

    epochs = sorted({h["epoch"] for h in history})
    for ax in (ax_loss, ax_ir):  # epochs are whole numbers, also when there is one
        if len(epochs) <= 12:
            ax.set_xticks(epochs)
        else:
            ax.xaxis.set_major_locator(MaxNLocator(integer=True))
    if ax_ir.lines:
        ax_ir.legend()
    fig.tight_layout()
    try:
        with atomic_path(path) as tmp:
            fig.savefig(tmp, dpi=100)
    finally:
        plt.close(fig)


def train(config, train_set, val_set=None, options: TrainOptions | None = None) -> GCNet:
    """Train a GCNet on ``train_set`` (any sequence of (source, target, T_target_source,
    metadata) pairs) and return the trained network (unwrapped, on ``options.device``)."""
    options = options or TrainOptions()
    config = get_config(config)
    rank, world = _distributed()
    device = torch.device(options.device)
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ValueError(f"device={options.device!r} but torch sees no CUDA device")
    if options.num_threads:
        torch.set_num_threads(int(options.num_threads))
    if len(train_set) == 0:
        raise ValueError("train_set is empty")
    out_dir = Path(options.out_dir)
    torch.manual_seed(options.seed)
    np.random.seed(options.seed)

    resume = options.resume
    if resume == "auto":
        resume = out_dir / "last.pt" if (out_dir / "last.pt").is_file() else None
    if resume is None:
        found = existing_run(out_dir)
        if found and not options.overwrite:
            if options.resume == "auto":
                raise ValueError(f"{out_dir} holds a training run ({', '.join(found)}) but no last.pt to resume: "
                                 "replace it with --overwrite (overwrite=True) or train into another --out")
            raise ValueError(f"{out_dir} already holds a training run ({', '.join(found)}): continue it with "
                             "--resume auto (resume='auto'), replace it with --overwrite (overwrite=True), or "
                             "train into another --out")
        if found and rank == 0:
            for name in found:  # a stale best.pt must never pass for this run's
                (out_dir / name).unlink()
            log.info("replacing the run in %s (%s)", out_dir, ", ".join(found))
    state = load_checkpoint(resume, map_location="cpu") if resume else None
    if state is not None:
        config = GCNetConfig.from_dict(state["config"])
    elif config.inputs.neighbor_limits is None:
        # Every rank draws the same calibration pairs, so all agree without communicating.
        config = config.replace(inputs={"neighbor_limits": calibrate_neighbor_limits(
            train_set, config, num_pairs=options.calibration_pairs, rng=options.seed,
            num_threads=options.num_threads)})
        log.info("calibrated neighbour limits: %s", config.inputs.neighbor_limits)

    model = GCNet(config).to(device)
    schedule = config.training
    if schedule.optimizer == "adam":
        optimizer = torch.optim.Adam(model.parameters(), lr=schedule.lr, weight_decay=schedule.weight_decay)
    else:
        optimizer = torch.optim.SGD(model.parameters(), lr=schedule.lr, momentum=schedule.momentum,
                                    weight_decay=schedule.weight_decay)
    scheduler = torch.optim.lr_scheduler.ExponentialLR(optimizer, gamma=schedule.lr_gamma)
    start_epoch, history, use_saliency, best = 0, [], False, -math.inf
    if state is not None:
        model.load_state_dict(state["model"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        start_epoch, history = int(state["epoch"]) + 1, list(state.get("history", []))
        use_saliency, best = bool(state.get("use_saliency", False)), float(state.get("best", -math.inf))
    trained = model
    if world > 1:
        trained = torch.nn.parallel.DistributedDataParallel(model, device_ids=[device.index] if device.type == "cuda"
                                                            else None)
    loss_fn = GCNetLoss(config)
    pairs = GCNetPairs(train_set, config, augment=True, seed=options.seed, num_threads=options.num_threads)
    loader = _loader(pairs, True, options.seed, options.workers, world, rank)
    epochs = int(options.epochs or schedule.epochs)

    for epoch in range(start_epoch, epochs):
        pairs.set_epoch(epoch)
        if world > 1:
            loader.sampler.set_epoch(epoch)
        started, sums, steps, skipped = time.perf_counter(), {}, 0, 0
        total = len(loader) if options.steps_per_epoch is None else min(len(loader), options.steps_per_epoch)
        for step, batch in enumerate(_progress(loader, total, f"epoch {epoch + 1}/{epochs}",
                                               options.progress and rank == 0)):
            if step >= total:
                break
            batch = batch_to_device(batch, device)
            losses = loss_fn(trained(batch), batch, use_saliency=use_saliency)
            optimizer.zero_grad(set_to_none=True)
            if torch.isfinite(losses["loss"]):
                losses["loss"].backward()
                optimizer.step()
            else:
                # A non-finite loss would poison every weight: this pair contributes a zero
                # gradient. Under DDP every rank must still join the all-reduce and take the
                # same (averaged) step, or the replicas would drift apart.
                skipped += 1
                (losses["loss"].nan_to_num(0.0, 0.0, 0.0) * 0.0).backward()
                if world > 1:
                    optimizer.step()
            for key, value in losses.items():
                sums[key] = sums.get(key, 0.0) + float(value.detach())
            steps += 1
        scheduler.step()
        spread = replica_spread(model) if world > 1 else 0.0
        if spread > 0:
            log.warning("DDP replicas differ by up to %g after epoch %d", spread, epoch + 1)
        record = {"epoch": epoch + 1, "world_size": world, "replica_spread": spread, "lr": optimizer.param_groups[0]["lr"],
                  "steps": steps, "skipped": skipped,
                  "seconds": time.perf_counter() - started, "steps_per_second": steps / max(time.perf_counter() - started, 1e-9),
                  "use_saliency": use_saliency, **{f"train_{k}": v / max(steps, 1) for k, v in sums.items()}}
        decision = [use_saliency]
        if rank == 0:
            if val_set is not None and len(val_set):
                record.update(_validate(model, loss_fn, val_set, config, options, use_saliency, device))
                if not use_saliency and record["val_fmr_h"] > schedule.saliency_switch_recall:
                    decision = [True]
            history.append(record)
            metric = _metric(record)
            save_state = dict(optimizer=optimizer.state_dict(), scheduler=scheduler.state_dict(), epoch=epoch,
                              use_saliency=decision[0], history=history, best=max(best, metric))
            save_checkpoint(out_dir / "last.pt", model, **save_state)
            if metric > best:
                best = metric
                save_checkpoint(out_dir / "best.pt", model, **save_state)
            write_text(out_dir / "history.json", json.dumps(history, indent=1))
            _plot_history(history, out_dir / "curve.png")
            log.info("%s", epoch_line(record, epochs))
        if world > 1:
            torch.distributed.broadcast_object_list(decision, src=0)
        use_saliency = bool(decision[0])
    last = best_line(history, out_dir) if rank == 0 and (out_dir / "best.pt").is_file() else None
    if last:
        log.info("%s", last)
    return model
