"""``gcnet eval``: run a method over a dataset, with resumable per-pair records and a summary.

    gcnet eval --data DIR|3dmatch:ROOT|3dlomatch:ROOT|kitti:ROOT|mvp:FILE --method NAME
               [--weights CKPT] [--voxel-size V] [--workers N] [--limit N] --out results/

The progress bar goes to stderr, the summary table (and, for up to 20 pairs, one row per pair)
to stdout; files under ``--out`` are described in :mod:`gcnet.evaluation.runner`; ``--data``
is read by :func:`gcnet.data.open_dataset`.
"""

from __future__ import annotations

import sys

PAIR_TABLE_LIMIT = 20


def run(args) -> int:
    from rich.console import Console

    from ..data import open_dataset
    from ..evaluation.runner import run_evaluation
    from ..evaluation.summary import pairs_table, summary_table

    dataset = open_dataset(args.data, args.split, args.gt_root)
    options = {}
    for key in ("voxel_size", "weights", "config", "estimator", "seed", "device"):
        if getattr(args, key) is not None:
            options[key] = getattr(args, key)
    if args.refine:
        options["refine"] = True
    summary = run_evaluation(dataset, args.method, args.out, options=options, workers=args.workers, limit=args.limit,
                             threads=args.threads, inlier_threshold=args.inlier_threshold, data_label=args.data,
                             progress=not args.quiet)
    console = Console()
    records = summary.pop("records")
    if len(records) <= PAIR_TABLE_LIMIT:
        console.print(pairs_table(records, title=f"{args.method} on {args.data}"))
    console.print(summary_table(summary, title=f"{args.method} on {args.data}"))
    print(f"results in {args.out}", file=sys.stderr)
    return 0


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("eval", help="evaluate a method over a dataset (resumable; summary, plots)")
    p.add_argument("--data", required=True,
                   help="a folder of pair folders, or 3dmatch:ROOT, 3dlomatch:ROOT, kitti:ROOT, mvp:FILE")
    p.add_argument("--method", default="fpfh-gc", help="a registered method (fpfh-gc, fpfh, open3d-fpfh, gcnet) "
                                                       "or module:factory")
    p.add_argument("--out", required=True, help="results folder (re-running into it resumes)")
    p.add_argument("--weights", default=None, help="checkpoint for learned methods: a native one or an authors' "
                                                     "GCNet .pth")
    p.add_argument("--config", default=None, help="configuration of an authors' checkpoint (3dmatch, kitti, mvp; "
                                                    "default: recognised from its shapes)")
    p.add_argument("--voxel-size", type=float, default=None, help="working voxel (default: the method's, auto)")
    p.add_argument("--device", default=None, help="torch device of learned methods (cpu, cuda)")
    p.add_argument("--estimator", default=None, choices=["auto", "authors", "native"],
                   help="pose estimator of --method gcnet: the authors' Open3D RANSAC, gcnet's native RANSAC, "
                        "or auto (the authors' for their weights; the default)")
    p.add_argument("--workers", type=int, default=1, help="worker processes (default 1)")
    p.add_argument("--threads", type=int, default=None, help="threads per worker (default: cores / workers)")
    p.add_argument("--limit", type=int, default=None, help="evaluate only the first N pairs")
    p.add_argument("--split", default=None, help="dataset split (default: test)")
    p.add_argument("--gt-root", default=None, help="3DMatch ground truth folder (<benchmark>/<scene>/gt.log)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--refine", action="store_true", help="ask the method to refine its pose (ICP)")
    p.add_argument("--inlier-threshold", type=float, default=0.10, help="inlier-ratio distance (default 0.10 m)")
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.set_defaults(run=run)
