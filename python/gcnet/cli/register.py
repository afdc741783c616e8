"""``gcnet register SRC TGT``: register two point files and print T_target_source."""

from __future__ import annotations

import json
import os
import sys

import numpy as np

from ..verification import DEFAULT_MIN_SCORE
from . import options


def _format_matrix(T: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v: .8f}" for v in row) for row in T)


def _check_output_folder(path, option: str) -> None:
    """Refuse an output path whose folder does not exist before the registration runs, not after."""
    folder = os.path.dirname(os.path.abspath(path))
    if not os.path.isdir(folder):
        raise ValueError(f"{option} {path}: the folder {folder} does not exist")


def run(args) -> int:
    from .. import api, io, transforms

    for path, option in ((args.out, "--out"), (args.save_aligned, "--save-aligned")):
        if path:
            _check_output_folder(path, option)
    source = io.read_points(args.source)
    target = io.read_points(args.target)
    result = api.register(source, target, method=args.method, num_threads=args.threads, min_score=args.min_score,
                          **options.register_options(args))
    T = result.transformation
    # An untrusted pose is not written where a pipeline would pick it up as a result.
    write = result.converged or args.write_anyway
    if write and args.out:
        io.write_pose(args.out, T)
    if write and args.save_aligned:
        io.write_points(args.save_aligned, transforms.apply(T, source))
    if args.json:
        # The result's own summary: its keys are RegistrationResult attribute names, and its
        # values plain Python (a method's numpy scalars would not serialise).
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print("T_target_source =")
        print(_format_matrix(T))
        score = "n/a" if result.score is None else f"{result.score:.3f}"
        print(f"converged: {result.converged}   score: {score}   fitness: {result.fitness:.3f}   "
              f"inlier RMSE: {result.inlier_rmse:.4f}")
        print(f"voxel size: {result.info.get('voxel_size', float('nan')):.4f}   correspondences: "
              f"{result.num_correspondences} ({result.num_inliers} inliers)")
        print("timings: " + ", ".join(f"{k} {1000 * v:.0f} ms" for k, v in result.timings.items()))
    if not result.converged:
        reason = result.info.get("reason", "no trustworthy pose found")
        unwritten = [f"{option} {path}" for path, option in ((args.out, "--out"), (args.save_aligned, "--save-aligned"))
                     if path]
        note = ""
        if unwritten and not args.write_anyway:
            note = f" (not written: {', '.join(unwritten)}; --write-anyway writes them)"
        print(f"gcnet register: not converged: {reason}{note}", file=sys.stderr)
    return 0 if result.converged else 1


def add_parser(subparsers) -> None:
    p = options.add_command(subparsers, "register", "register SOURCE onto TARGET and print T_target_source")
    p.add_argument("source", help="source cloud (.ply .pcd .xyz .npy .npz .bin .pth)")
    p.add_argument("target", help="target cloud (same formats)")
    options.add_method_options(p)
    options.add_threads(p)
    options.add_quiet(p, shows=None)
    p.add_argument("--out", default=None, metavar="FILE",
                   help="also write the 4x4 T_target_source to this text file (default: print only)")
    p.add_argument("--save-aligned", default=None, metavar="FILE",
                   help="also write the transformed source cloud here (default: not written)")
    p.add_argument("--min-score", type=float, default=DEFAULT_MIN_SCORE, metavar="S",
                   help="verification score in [0, 1] at and above which the pose is trusted (exit status 0)")
    p.add_argument("--write-anyway", action="store_true",
                   help="write --out / --save-aligned even when the pose is not trusted (exit status is still 1)")
    p.add_argument("--json", action="store_true", help="print the result as JSON (keys: RegistrationResult "
                                                       "attributes) instead of text")
    p.set_defaults(run=run)
