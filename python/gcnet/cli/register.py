"""``gcnet register SRC TGT``: register two point files and print T_target_source."""

from __future__ import annotations

import json
import sys

import numpy as np

from . import options


def _format_matrix(T: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v: .8f}" for v in row) for row in T)


def run(args) -> int:
    from .. import api, io, transforms

    source = io.read_points(args.source)
    target = io.read_points(args.target)
    result = api.register(source, target, method=args.method, num_threads=args.threads,
                          **options.register_options(args))
    T = result.transformation
    if args.out:
        io.write_pose(args.out, T)
    if args.save_aligned:
        io.write_points(args.save_aligned, transforms.apply(T, source))
    if args.json:
        # The result's own summary: its keys are RegistrationResult attribute names, and its
        # values plain Python (a method's numpy scalars would not serialise).
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print("T_target_source =")
        print(_format_matrix(T))
        print(f"converged: {result.converged}   fitness: {result.fitness:.3f}   inlier RMSE: {result.inlier_rmse:.4f}")
        print(f"voxel size: {result.info.get('voxel_size', float('nan')):.4f}   correspondences: "
              f"{result.num_correspondences} ({result.num_inliers} inliers)")
        print("timings: " + ", ".join(f"{k} {1000 * v:.0f} ms" for k, v in result.timings.items()))
        if not result.converged:
            print(f"warning: {result.info.get('reason', 'no trustworthy pose found')}", file=sys.stderr)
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
    p.add_argument("--json", action="store_true", help="print the result as JSON (keys: RegistrationResult "
                                                       "attributes) instead of text")
    p.set_defaults(run=run)
