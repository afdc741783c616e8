"""``gcnet train``: train GCNet on any dataset ``gcnet eval`` reads.

    gcnet train --data 3dmatch:ROOT [--val-data SPEC] --config 3dmatch|kitti|mvp|small|tiny|FILE.yaml
                [--epochs N] [--device cpu|cuda] [--out runs/NAME] [--resume auto|CKPT]

Several processes (one machine or many): ``torchrun --nproc_per_node 4 -m gcnet train ...``
(gloo on CPU, nccl with --device cuda). ``--set key=value`` overrides any config field.
"""

from __future__ import annotations

import logging

from ..extras import require
from . import options


def _overrides(items) -> dict:
    import yaml

    out = {}
    for item in items or []:
        key, sep, value = item.partition("=")
        if not sep:
            raise SystemExit(f"--set expects key=value, got {item!r}")
        out[key.strip()] = yaml.safe_load(value)
    return out


def run(args) -> int:
    require("learned", "gcnet train")
    from ..data import open_dataset
    from ..model.config import get_config
    from ..train import TrainOptions, close_distributed, init_distributed, train

    logging.basicConfig(level=logging.INFO, format="%(asctime)s %(message)s")
    init_distributed(args.device)
    try:
        config = get_config(args.config, **_overrides(args.set))
        train_set = open_dataset(args.data, args.split)
        val_set = open_dataset(args.val_data, args.val_split) if args.val_data else None
        settings = TrainOptions(out_dir=args.out, epochs=args.epochs, device=args.device, seed=args.seed,
                                workers=args.workers, steps_per_epoch=args.steps_per_epoch,
                                max_val_pairs=args.max_val_pairs, resume=args.resume, progress=options.progress(args),
                                num_threads=args.threads)
        train(config, train_set, val_set, settings)
    finally:
        close_distributed()
    return 0


def add_parser(subparsers) -> None:
    p = options.add_command(subparsers, "train", "train GCNet (checkpoints, validation, resume; DDP under torchrun)")
    p.add_argument("--data", required=True, metavar="SPEC", help="training pairs: " + options.DATA_SPEC_HELP)
    p.add_argument("--split", default="train", help="split of --data")
    p.add_argument("--val-data", default=None, metavar="SPEC",
                   help="validation pairs, same syntax as --data (default: no validation)")
    p.add_argument("--val-split", default="val", help="split of --val-data")
    p.add_argument("--config", default="3dmatch", help="preset (3dmatch, kitti, mvp, small, tiny) or a YAML file")
    p.add_argument("--set", action="append", metavar="KEY=VALUE",
                   help="override a config field (repeatable; default: none)")
    p.add_argument("--epochs", type=int, default=None, metavar="N", help="epochs (default: the config's)")
    p.add_argument("--steps-per-epoch", type=int, default=None, metavar="N",
                   help="cap on pairs per epoch and process (default: every pair)")
    p.add_argument("--max-val-pairs", type=int, default=None, metavar="N",
                   help="cap on validation pairs (default: every pair)")
    p.add_argument("--device", default="cpu", help="torch device: cpu or cuda[:N]")
    p.add_argument("--out", default="runs/gcnet", metavar="DIR", help="checkpoints, history.json and curve.png go here")
    p.add_argument("--resume", default=None, metavar="CKPT",
                   help="a checkpoint, or 'auto' for OUT/last.pt when present (default: start afresh)")
    p.add_argument("--workers", type=int, default=0, metavar="N", help="DataLoader worker processes")
    options.add_threads(p, help="torch and native threads per process (default: gcnet.set_num_threads's, "
                                "all cores)")
    options.add_seed(p, help="random seed of the initial weights, the pair order and the augmentation")
    options.add_quiet(p, shows="the progress bars on stderr")
    p.set_defaults(run=run)
