"""``gcnet train``: train GCNet on any dataset ``gcnet eval`` reads.

    gcnet train --data 3dmatch:ROOT [--val-data SPEC] --config 3dmatch|kitti|mvp|small|tiny|FILE.yaml
                [--epochs N] [--device cpu|cuda] [--out runs/NAME] [--resume auto|CKPT | --overwrite]

Without --config the paper's 3dmatch network (8.9 M parameters, for a GPU) is trained; on a CPU
a note on stderr names ``small``, which fits a CPU (its first epoch of 16 synthetic pairs took
83 s on 2 cores, issue 26). An --out that already holds a
run is refused unless it is resumed (--resume) or replaced (--overwrite). Each epoch prints one
line, the end the best checkpoint.

Several processes (one machine or many): ``torchrun --nproc_per_node 4 -m gcnet train ...``
(gloo on CPU, nccl with --device cuda). ``--set key=value`` overrides any config field.
"""

from __future__ import annotations

import logging
import sys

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


# What each preset is, for the help of --config: its size and where it trains (the parameter
# counts are those of build_model; tests/test_train.py checks them).
PRESET_NOTES = {
    "3dmatch": "the paper's indoor network, 8.9 M parameters: for a GPU",
    "kitti": "LiDAR, 23.6 M parameters: for a GPU",
    "mvp": "objects, 24.1 M parameters: for a GPU",
    "small": "0.56 M parameters: fits a CPU (measured: 83 s for a first epoch of 16 synthetic pairs on 2 cores)",
    "tiny": "0.14 M parameters: for tests and overfitting checks",
}
DEFAULT_CONFIG = "3dmatch"


def _config_help() -> str:
    presets = "; ".join(f"{name} ({note})" for name, note in PRESET_NOTES.items())
    return f"preset or a YAML file (default: {DEFAULT_CONFIG}). Presets: {presets}"


def run(args) -> int:
    require("learned", "gcnet train")
    from ..data import open_dataset
    from ..model.config import get_config
    from ..train import TrainOptions, close_distributed, init_distributed, train

    if args.resume is not None and args.overwrite:
        raise ValueError("--resume continues the run in --out and --overwrite replaces it: give one of them")
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    init_distributed(args.device)
    try:
        if args.config is None and args.device == "cpu":
            print(f"gcnet train: no --config: training {DEFAULT_CONFIG} ({PRESET_NOTES[DEFAULT_CONFIG]}) on the "
                  "CPU; --config small fits a CPU", file=sys.stderr)
        config = get_config(args.config or DEFAULT_CONFIG, **_overrides(args.set))
        train_set = open_dataset(args.data, args.split)
        val_set = open_dataset(args.val_data, args.val_split) if args.val_data else None
        settings = TrainOptions(out_dir=args.out, epochs=args.epochs, device=args.device, seed=args.seed,
                                workers=args.workers, steps_per_epoch=args.steps_per_epoch,
                                max_val_pairs=args.max_val_pairs, resume=args.resume, progress=options.progress(args),
                                num_threads=args.threads, overwrite=args.overwrite)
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
    p.add_argument("--config", default=None, help=_config_help())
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
                   help="a checkpoint, or 'auto' for OUT/last.pt when present (default: start afresh, in an --out "
                        "that holds no run)")
    p.add_argument("--overwrite", action="store_true",
                   help="replace the run already in --out (its checkpoints, history and curve); without it, or "
                        "--resume, such an --out is refused")
    p.add_argument("--workers", type=int, default=0, metavar="N", help="DataLoader worker processes")
    options.add_threads(p, help="torch and native threads per process (default: gcnet.set_num_threads's, "
                                "all cores)")
    options.add_seed(p, help="random seed of the initial weights, the pair order and the augmentation")
    options.add_quiet(p, shows="the progress bars on stderr")
    p.set_defaults(run=run)
