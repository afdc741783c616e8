"""``gcnet eval``: run a method over a dataset, with resumable per-pair records and a summary.

    gcnet eval --data DIR|3dmatch:ROOT|3dlomatch:ROOT|kitti:ROOT|mvp:FILE --method NAME
               [--weights CKPT] [--voxel-size V] [--workers N | --scheduler local:N|tcp://HOST:PORT]
               [--limit N] --out results/

The progress bar goes to stderr, the summary table (and, for up to 20 pairs, one row per pair)
to stdout; files under ``--out`` are described in :mod:`gcnet.evaluation.runner`; ``--data``
is read by :func:`gcnet.data.open_dataset`.
"""

from __future__ import annotations

import sys

from . import options
from .batch import add_scheduler

PAIR_TABLE_LIMIT = 20
INLIER_RATIO_DISTANCE = 0.10  # 3DMatch's: a putative correspondence within 10 cm under the ground truth
PIPED_WIDTH = 400  # columns when stdout is not a terminal: wide enough that nothing wraps


def run(args) -> int:
    from rich.console import Console

    from ..data import open_dataset
    from ..evaluation.runner import run_evaluation
    from ..evaluation.summary import pairs_table, summary_table

    if args.scheduler is not None:
        from ..batch import parse_scheduler

        parse_scheduler(args.scheduler)  # a bad --scheduler fails before the data is opened
    distance = args.inlier_ratio_distance
    if args.old_inlier_threshold is not None:
        options.deprecated_flag("gcnet eval", "--inlier-threshold", "--inlier-ratio-distance")
        distance = args.old_inlier_threshold if distance is None else distance
    dataset = open_dataset(args.data, args.split, args.gt_root)
    summary = run_evaluation(dataset, args.method, args.out, options=options.register_options(args),
                             workers=args.workers, limit=args.limit, threads=args.threads,
                             inlier_ratio_distance=INLIER_RATIO_DISTANCE if distance is None else distance,
                             min_score=args.min_score, data_label=args.data,
                             progress=options.progress(args), scheduler=args.scheduler)
    # Piped to a file, rich would wrap the tables at 80 columns and fold the pair names.
    console = Console() if sys.stdout.isatty() else Console(width=PIPED_WIDTH)
    records = summary.pop("records")
    if len(records) <= PAIR_TABLE_LIMIT:
        console.print(pairs_table(records, title=f"{args.method} on {args.data}"))
    console.print(summary_table(summary, title=f"{args.method} on {args.data}"))
    print(f"results in {args.out}", file=sys.stderr)
    return 0


def add_parser(subparsers) -> None:
    p = options.add_command(subparsers, "eval", "evaluate a method over a dataset (resumable; summary, plots)")
    p.add_argument("--data", required=True, metavar="SPEC", help="the pairs to evaluate: " + options.DATA_SPEC_HELP)
    p.add_argument("--out", required=True, metavar="DIR", help="results folder (re-running into it resumes)")
    p.add_argument("--split", default=None, help="dataset split (default: test)")
    p.add_argument("--gt-root", default=None, metavar="DIR",
                   help="3DMatch ground truth folder, <benchmark>/<scene>/gt.log (default: ROOT/benchmarks)")
    p.add_argument("--limit", type=int, default=None, metavar="N", help="evaluate only the first N pairs "
                                                                        "(default: all)")
    p.add_argument("--inlier-ratio-distance", type=float, default=None, metavar="D",
                   help="the inlier ratio's distance in the clouds' unit: a putative correspondence within D of "
                        "its partner under the ground truth counts (scores the method; not RANSAC's threshold; "
                        f"default: {INLIER_RATIO_DISTANCE:g})")
    # The old spelling, kept for scripts (a deprecation note on stderr).
    p.add_argument("--inlier-threshold", dest="old_inlier_threshold", type=float, default=None, metavar="D",
                   help="deprecated spelling of --inlier-ratio-distance (default: that option's)")
    options.add_min_score(p)
    options.add_method_options(p, factories=True)
    p.add_argument("--workers", type=int, default=1, metavar="N",
                   help="worker processes on this machine (no Dask needed; --scheduler local:N is the same on Dask)")
    add_scheduler(p)
    options.add_threads(p, help="threads per worker (default: cores / workers)")
    options.add_quiet(p, shows="the progress bar on stderr")
    p.set_defaults(run=run)
