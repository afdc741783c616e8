#!/usr/bin/env python
"""Time GCNet's CPU inference (pyramid + network) for the full-size 3DMatch configuration.

    python benchmarks/bench_model.py               # the three 3DMatch pairs, 5 runs each, updates RESULTS.md
    python benchmarks/bench_model.py --no-write    # print only
    python benchmarks/bench_model.py --profile     # also print torch's operator profile of one forward
    python benchmarks/bench_model.py --train-steps 10   # also time training steps (small config)

What is timed, per real 3DMatch pair under ``<repo>/../shared/data/pairs`` (both fragments,
about 35k points together after the 2.5 cm grid): ``prepare_pair`` in the paper configuration's
release collate (voxelisation, Open3D-identical normals, the native KPConv pyramid in the
release's row order with its neighbour lists and limits [38, 36, 35, 38], the superpoint
normals averaged up the pyramid) and the network's forward pass, its point pair features
included, under ``torch.inference_mode`` (``GCNet(get_config("3dmatch"))``: the authors'
network, 8,862,229 parameter values, randomly initialised: the cost does not depend on the
weights). 2 threads:
``torch.set_num_threads(2)`` and the native kernels' ``num_threads=2``.
Median of >= 5 runs after one warm-up. Target (issues 5 and 13): pyramid + network <= 1.5 s; the
authors' implementation was measured at 4.5-6.5 s for the forward pass of a comparable pair on
this machine (not rerun here: their code is not part of this repository).
"""

from __future__ import annotations

import os

THREADS = 2
os.environ["OMP_NUM_THREADS"] = str(THREADS)

import argparse  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402
from pathlib import Path  # noqa: E402

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE))

from timing import (fmt_ms, markdown_table, measure, others_share, print_summary,  # noqa: E402
                    write_results_section)

TARGET_S = 1.5
PAIRS = ("3dmatch-hotel3-15-8", "3dmatch-redkitchen-5-0", "3dmatch-redkitchen-6-0")


def _git_head() -> str:
    import subprocess

    try:
        return subprocess.run(["git", "rev-parse", "--short", "HEAD"], cwd=HERE, capture_output=True, text=True,
                              check=True).stdout.strip()
    except (OSError, subprocess.CalledProcessError):
        return "unknown"


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--no-write", action="store_true")
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--train-steps", type=int, default=0, help="also time this many training steps")
    args = parser.parse_args()

    import numpy as np
    import torch

    import gcnet
    from gcnet.data.collate import prepare_pair
    from gcnet.data.pair_folder import PairFolder
    from gcnet.model import build_model, get_config
    from gcnet.model.gcnet import count_parameters

    torch.set_num_threads(THREADS)
    gcnet.set_num_threads(THREADS)
    started = time.perf_counter()
    data = PairFolder(HERE.parent.parent / "shared" / "data" / "pairs")
    config = get_config("3dmatch")
    torch.manual_seed(0)
    model = build_model(config).eval()
    rows, totals, warnings = [], [], []
    for name in PAIRS:
        source, target, _, _ = data[name]
        prep = measure(lambda: prepare_pair(source, target, config, num_threads=THREADS), min_runs=args.runs,
                       max_runs=args.runs, budget_s=0)
        batch = prep.result

        def forward():
            with torch.inference_mode():
                return model(batch)

        share_before = others_share()
        net = measure(forward, min_runs=args.runs, max_runs=args.runs, budget_s=0)
        if share_before and share_before > 0.1:
            warnings.append(f"{name}: other processes used {100 * share_before:.0f} % of the CPUs before timing")
        total = prep.median_ms + net.median_ms
        totals.append(total)
        points = int(batch["lengths"][0].sum())
        rows.append([name, f"{points:,}", " / ".join(f"{int(l.sum()):,}" for l in batch["lengths"][1:]),
                     fmt_ms(prep.median_ms), fmt_ms(net.median_ms), fmt_ms(total),
                     f"{TARGET_S * 1000 / total:.2f}x", "PASS" if total <= TARGET_S * 1000 else "FAIL"])
    table = markdown_table(["pair", "points (level 0)", "levels 1 / 2 / 3", "pyramid", "network", "total",
                            "1.5 s / total", "target"], rows)
    print(f"\nGCNet 3DMatch configuration, {count_parameters(model) / 1e6:.2f} M parameters, {THREADS} threads")
    print(table)
    blocks = [table]

    if args.profile:
        from torch.profiler import profile

        with profile() as prof, torch.inference_mode():
            model(batch)
        print(prof.key_averages().table(sort_by="self_cpu_time_total", row_limit=20))

    if args.train_steps:
        from gcnet.model.loss import GCNetLoss

        small = get_config("small", neighbor_limits=[38, 36, 35, 38])
        net = build_model(small).train()
        loss_fn = GCNetLoss(small, seed=0)
        opt = torch.optim.SGD(net.parameters(), lr=small.lr, momentum=small.momentum)
        source, target, T, _ = data[PAIRS[0]]
        batch = prepare_pair(source, target, small, T_target_source=T, augment=True, rng=0, num_threads=THREADS)

        def step():
            opt.zero_grad()
            loss_fn(net(batch), batch, use_saliency=True)["loss"].backward()
            opt.step()

        timing = measure(step, min_runs=args.train_steps, max_runs=args.train_steps, budget_s=0)
        line = (f"Training step, `small` configuration ({count_parameters(net) / 1e6:.2f} M parameters), one "
                f"{PAIRS[0]} pair (augmented, {int(batch['lengths'][0].sum()):,} points), CPU {THREADS} threads: "
                f"median {fmt_ms(timing.median_ms)} = {1000 / timing.median_ms:.2f} it/s (preparing the pair excluded).")
        print(line)
        blocks.append(line)

    n_pass = sum(t <= TARGET_S * 1000 for t in totals)
    elapsed = time.perf_counter() - started
    print_summary(n_pass, len(totals), elapsed, 0.0, f"median over the pairs: {fmt_ms(float(np.median(totals)))}",
                  warnings)
    if not args.no_write:
        method = [f"- Model: the authors' GCNet ({count_parameters(model, trainable_only=False):,} parameter values, "
                  f"git {_git_head()}); pyramid = `prepare_pair` in the release collate (grid, Open3D-identical "
                  f"normals, the native KPConv pyramid in the release's row order and neighbour lists, "
                  f"superpoint normals); "
                  f"network = `GCNet.forward` under inference_mode; median of {args.runs} runs after one warm-up; "
                  f"{THREADS} threads. Target: pyramid + network <= {TARGET_S} s per pair."]
        write_results_section(HERE / "RESULTS.md", "bench_model.py", "" if args.runs == 5 else f" --runs {args.runs}",
                              False, elapsed, 0.0, {"torch": torch.__version__, "gcnet": gcnet.__version__}, method,
                              blocks, n_pass, len(totals), warnings)
    return 0


if __name__ == "__main__":
    sys.exit(main())
