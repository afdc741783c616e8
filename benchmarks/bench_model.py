#!/usr/bin/env python
"""Time GCNet's CPU inference (pyramid + network) for the full-size 3DMatch configuration.

    python benchmarks/bench_model.py               # the three 3DMatch pairs, 5 runs each, updates RESULTS.md
    python benchmarks/bench_model.py --no-write    # print only
    python benchmarks/bench_model.py --runs 1      # the quickest check that it runs (one run after the warm-up)
    python benchmarks/bench_model.py --profile     # also print torch's operator profile of one forward
    python benchmarks/bench_model.py --train-steps 10   # also time training steps (small config)
    python benchmarks/bench_model.py --threads 4   # another thread count (default 2)

What is timed, per real 3DMatch pair under ``<repo>/../shared/data/pairs`` (both fragments,
about 35k points together after the 2.5 cm grid): ``prepare_pair`` in the paper configuration's
release collate (voxelisation, Open3D-identical normals, the native KPConv pyramid in the
release's row order with its neighbour lists and limits [38, 36, 35, 38], the superpoint
normals averaged up the pyramid) and the network's forward pass, its point pair features
included, under ``torch.inference_mode`` (``GCNet(get_config("3dmatch"))``: the authors'
network, 8,862,229 parameter values, randomly initialised: the cost does not depend on the
weights). ``--threads`` threads, 2 by default: ``torch.set_num_threads`` and the native kernels'
``num_threads``. Median of ``--runs`` (default 5) runs after one warm-up. Target (issues 5 and
13): pyramid + network <= 1.5 s; the authors' implementation was measured at 4.5-6.5 s for the
forward pass of a comparable pair on this machine (not rerun here: their code is not part of
this repository). The plumbing (threads, load, version header, tables, RESULTS.md) is
benchmarks/timing.py.
"""

from __future__ import annotations

import sys

import timing

timing.threads_from_argv()  # OMP_NUM_THREADS before torch loads

TARGET_S = 1.5
PAIRS = ("3dmatch-hotel3-15-8", "3dmatch-redkitchen-5-0", "3dmatch-redkitchen-6-0")


def main(argv=None) -> int:
    parser = timing.argument_parser(__doc__)
    parser.add_argument("--runs", type=int, default=5)
    parser.add_argument("--profile", action="store_true")
    parser.add_argument("--train-steps", type=int, default=0, help="also time this many training steps")
    args = parser.parse_args(argv)

    import torch

    timing.import_gcnet()  # the gcnet of this checkout, before its submodules below
    from gcnet.data import PairFolder
    from gcnet.model import build_model, get_config
    from gcnet.model.gcnet import count_parameters
    from gcnet.model.inputs import prepare_pair

    session = timing.Session(__file__, args, "GCNet CPU inference benchmark", argv=argv)
    load = session.load
    data = PairFolder(timing.SHARED_DATA / "pairs")
    config = get_config("3dmatch")
    torch.manual_seed(0)
    model = build_model(config).eval()
    rows, verdicts = [], []
    for name in PAIRS:
        source, target, _, _ = data[name]
        prep = load.measure(lambda s=source, t=target: prepare_pair(s, t, config, num_threads=args.threads),
                            min_runs=args.runs, max_runs=args.runs, budget_s=0)
        batch = prep.timing.result

        def forward(batch=batch):
            with torch.inference_mode():
                return model(batch)

        net = load.measure(forward, min_runs=args.runs, max_runs=args.runs, budget_s=0)
        others = timing.combined_share([prep, net])
        total = prep.timing.median_ms + net.timing.median_ms
        points = int(batch["lengths"][0].sum())
        rows.append([name, f"{points:,}", " / ".join(f"{int(n.sum()):,}" for n in batch["lengths"][1:]),
                     timing.fmt_ms(prep.timing.median_ms), timing.fmt_ms(net.timing.median_ms), timing.fmt_ms(total),
                     f"{TARGET_S * 1000 / total:.2f}x", timing.fmt_share(others)])
        verdicts.append(timing.Verdict("pyramid + network per pair", name, f"{timing.fmt_ms(total)} ms",
                                       f"<= {TARGET_S * 1000:.0f} ms", total <= TARGET_S * 1000))
    table = timing.markdown_table(["pair", "points (level 0)", "levels 1 / 2 / 3", "pyramid ms", "network ms",
                                   "total ms", "1.5 s / total", "others' CPU"], rows, align="lrrrrrrr")
    blocks = [f"GCNet 3DMatch configuration, {count_parameters(model) / 1e6:.2f} M parameters, {args.threads} threads",
              table]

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
        opt = torch.optim.SGD(net.parameters(), lr=small.training.lr, momentum=small.training.momentum)
        source, target, T, _ = data[PAIRS[0]]
        batch = prepare_pair(source, target, small, T_target_source=T, augment=True, rng=0, num_threads=args.threads)

        def step():
            opt.zero_grad()
            loss_fn(net(batch), batch, use_saliency=True)["loss"].backward()
            opt.step()

        steps = load.measure(step, min_runs=args.train_steps, max_runs=args.train_steps, budget_s=0).timing
        blocks.append(f"Training step, `small` configuration ({count_parameters(net) / 1e6:.2f} M parameters), one "
                      f"{PAIRS[0]} pair (augmented, {int(batch['lengths'][0].sum()):,} points), CPU {args.threads} "
                      f"threads: median {timing.fmt_ms(steps.median_ms)} ms = {1000 / steps.median_ms:.2f} it/s "
                      "(preparing the pair excluded).")

    method = [f"- Model: the authors' GCNet ({count_parameters(model, trainable_only=False):,} parameter values); "
              "pyramid = `prepare_pair` in the release collate (grid, Open3D-identical normals, the native KPConv "
              "pyramid in the release's row order and neighbour lists, superpoint normals); network = "
              f"`GCNet.forward` under inference_mode; median of {args.runs} runs after one warm-up. "
              f"Target: pyramid + network <= {TARGET_S} s per pair."]
    return session.finish(blocks, verdicts, method)


if __name__ == "__main__":
    sys.exit(main())
