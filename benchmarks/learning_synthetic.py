#!/usr/bin/env python
"""Does GCNet learn on a CPU? Two checks on ray-cast synthetic indoor pairs (issue 5).

    python benchmarks/learning_synthetic.py --work /tmp/gcnet-learning            # both checks (~3 h, 2 cores)
    python benchmarks/learning_synthetic.py --work DIR --only overfit              # ~10 min
    python benchmarks/learning_synthetic.py --work DIR --only generalise

1. generalise: the ``small`` configuration (0.55 M parameters, Adam) is trained for 42 epochs
   on 60 pairs (``gcnet synth --camera-frames --seed 100``: 3DMatch's convention, each
   fragment in its camera's frame), then continued for 10 epochs on 180 (120 more, seed 400)
   and for 13 on 300 (120 more, seed 500), with 6 validation pairs (seed 300) choosing the
   checkpoint; then ``gcnet eval`` compares ``--method gcnet --weights best.pt`` with
   ``--method fpfh-gc`` on 20 held-out pairs (seed 200) and on 60 more (seed 600). Compared:
   the inlier ratio of each method's putative correspondences (|T_gt x - y| < 0.10 m) and the
   registration success.
2. overfit: the ``tiny`` configuration on one fixed pair (4,000 points per cloud, no
   augmentation, the same clouds at every step), reporting the
   validation inlier ratio of feature nearest neighbours from 1,000 random source points
   (``gcnet.train.match_metrics``) per epoch; the target is > 0.5.

Every step runs through the command line a user would type (``gcnet synth``, ``gcnet train``,
``gcnet eval``); the training curves (``curve.png``) and ``history.json`` stay in ``--work``.
``--threads`` (default 2) goes to every ``gcnet train`` / ``gcnet eval``. The version header is
benchmarks/timing.py's; the smallest run that checks the script end to end is
``--only overfit --epochs 1`` (~2 min).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import timing


def gcnet(*args: str) -> None:
    cmd = [sys.executable, "-m", "gcnet", *args]
    print("$ gcnet " + " ".join(args), flush=True)
    subprocess.run(cmd, check=True)


def summary(folder: Path) -> dict:
    return json.loads((folder / "summary.json").read_text())


def _union(work: Path, names: list[str]) -> Path:
    """A folder of links to the pairs of the named folders (no copies)."""
    if len(names) == 1:
        return work / names[0]
    both = work / "+".join(names)
    both.mkdir(exist_ok=True)
    for name in names:
        for folder in (work / name).iterdir():
            if not (both / folder.name).exists():
                (both / folder.name).symlink_to(folder.resolve())
    return both


def generalise(work: Path, threads: str, epochs: int, more_epochs: int, final_epochs: int) -> None:
    for name, seed, pairs in (("train", 100, 60), ("more", 400, 120), ("more2", 500, 120), ("val", 300, 6),
                              ("test", 200, 20), ("test600", 600, 60)):
        if not (work / name).is_dir():
            gcnet("synth", "--pairs", str(pairs), "--seed", str(seed), "--camera-frames", "--out", str(work / name),
                  "--quiet")
    common = ["--val-data", str(work / "val"), "--config", "small", "--set", "max_points=10000",
              "--set", "augment_rotation=15", "--out", str(work / "run-small"), "--resume", "auto", "--quiet",
              "--threads", threads]
    # One run, its data grown twice: on 60 pairs the validation loss stopped improving after
    # about 20 epochs while the training loss kept falling; 180 and then 300 pairs lifted the
    # validation inlier ratio again.
    stages = ((["train"], epochs), (["train", "more"], epochs + more_epochs),
              (["train", "more", "more2"], epochs + more_epochs + final_epochs))
    for names, until in stages:
        gcnet("train", "--data", str(_union(work, names)), "--epochs", str(until), *common)
    # Two held-out sets: the 20 pairs used from the start, and 60 drawn after training.
    for test in ("test", "test600"):
        gcnet("eval", "--data", str(work / test), "--method", "gcnet", "--weights",
              str(work / "run-small" / "best.pt"), "--out", str(work / f"eval-gcnet-{test}"), "--threads", threads,
              "--quiet")
        gcnet("eval", "--data", str(work / test), "--method", "fpfh-gc", "--out", str(work / f"eval-fpfh-gc-{test}"),
              "--threads", threads, "--quiet")
        for method in ("gcnet", "fpfh-gc"):
            print(test, method, json.dumps(summary(work / f"eval-{method}-{test}"), indent=1)[:2000])


def _fixed_pair(source_folder: Path, out: Path, points: int = 4000) -> Path:
    """The pair voxelised at 2.5 cm and cut to a fixed random subset of ``points`` per cloud,
    so every training step sees exactly the same clouds (training's own max_points subset is
    redrawn every step, which is augmentation, not overfitting)."""
    import numpy as np

    from gcnet import geometry
    from gcnet.data import read_pair, write_pair

    source, target, T, _ = read_pair(source_folder)
    rng = np.random.default_rng(0)

    def cut(cloud):
        voxels = geometry.grid_subsample(cloud, 0.025).points
        return voxels[np.sort(rng.choice(len(voxels), min(points, len(voxels)), replace=False))]

    return write_pair(out, cut(source), cut(target), T, {"name": out.name})


def overfit(work: Path, threads: str, epochs: int) -> None:
    if not (work / "one").is_dir():
        gcnet("synth", "--pairs", "1", "--seed", "1", "--out", str(work / "one"), "--quiet")
    fixed = _fixed_pair(next((work / "one").iterdir()), work / "one-fixed" / "pair")
    # The fixed pair repeated 16 times per epoch (links, not copies).
    repeated = work / "one-x16"
    repeated.mkdir(exist_ok=True)
    for i in range(16):
        link = repeated / f"p{i:02d}"
        if not link.exists():
            link.symlink_to(fixed.resolve())
    gcnet("train", "--data", str(repeated), "--val-data", str(fixed.parent), "--config", "tiny",
          "--set", "max_points=4000", "--set", "augment_rotation=0", "--set", "augment_noise=0",
          "--set", "lr_gamma=0.99", "--epochs", str(epochs), "--out", str(work / "run-overfit"),
          "--resume", "auto", "--quiet", "--threads", threads)
    history = json.loads((work / "run-overfit" / "history.json").read_text())
    best = max(h["val_ir_h"] for h in history)
    print(f"overfit: best validation IR (h) {best:.3f} (target > 0.5)")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--work", required=True, help="folder for the data, runs and evaluations")
    parser.add_argument("--only", choices=("overfit", "generalise"), default=None)
    timing.add_threads_argument(parser)
    parser.add_argument("--epochs", type=int, default=None, help="default: 42 (generalise, on 60 pairs) / 60 (overfit)")
    parser.add_argument("--more-epochs", type=int, default=10, help="generalise: epochs continued on 180 pairs")
    parser.add_argument("--final-epochs", type=int, default=13, help="generalise: epochs continued on 300 pairs")
    args = parser.parse_args()
    work = Path(args.work)
    work.mkdir(parents=True, exist_ok=True)
    print(f"GCNet learning check (learning_synthetic.py, {timing.today()})")
    print("  " + ", ".join(f"{k} {v}" for k, v in timing.versions().items()))
    print(f"  {timing.machine_line().replace('`', '')}; {args.threads} threads", flush=True)
    threads = str(args.threads)
    if args.only in (None, "overfit"):
        overfit(work, threads, args.epochs or 60)
    if args.only in (None, "generalise"):
        generalise(work, threads, args.epochs or 42, args.more_epochs, args.final_epochs)
    return 0


if __name__ == "__main__":
    sys.exit(main())
