"""``gcnet register SRC TGT``: register two point files and print T_target_source."""

from __future__ import annotations

import json
import sys

import numpy as np


def _format_matrix(T: np.ndarray) -> str:
    return "\n".join(" ".join(f"{v: .8f}" for v in row) for row in T)


def run(args) -> int:
    from .. import api, io

    source = io.read_points(args.source)
    target = io.read_points(args.target)
    voxel = "auto" if args.voxel_size is None else args.voxel_size
    options = {"weights": args.weights} if args.weights else {}
    if args.config:
        if not args.weights:
            raise ValueError("--config names the configuration of --weights: give --weights too")
        options["config"] = args.config
    if args.device:
        options["device"] = args.device
    if args.estimator:
        options["estimator"] = args.estimator
    result = api.register(source, target, method=args.method, voxel_size=voxel, refine=args.refine, seed=args.seed,
                          num_threads=args.threads, **options)
    T = result.transformation
    if args.out:
        io.write_pose(args.out, T)
    if args.save_aligned:
        io.write_points(args.save_aligned, source @ T[:3, :3].T + T[:3, 3])
    if args.json:
        # The result's own summary: its keys are RegistrationResult attribute names, and its
        # values plain Python (a method's numpy scalars would not serialise).
        print(json.dumps(result.to_dict(), indent=2))
    else:
        print("T_target_source =")
        print(_format_matrix(T))
        print(f"converged: {result.converged}   fitness: {result.fitness:.3f}   inlier RMSE: {result.inlier_rmse:.4f}")
        print(f"voxel size: {result.info.get('voxel_size', float('nan')):.4f}   correspondences: "
              f"{len(result.correspondences)} ({int(np.count_nonzero(result.inlier_mask))} inliers)")
        print("timings: " + ", ".join(f"{k} {1000 * v:.0f} ms" for k, v in result.timings.items()))
        if not result.converged:
            print(f"warning: {result.info.get('reason', 'no trustworthy pose found')}", file=sys.stderr)
    return 0 if result.converged else 1


def add_parser(subparsers) -> None:
    p = subparsers.add_parser("register", help="register SOURCE onto TARGET and print T_target_source")
    p.add_argument("source", help="source cloud (.ply .pcd .xyz .npy .npz .bin .pth)")
    p.add_argument("target", help="target cloud")
    p.add_argument("--method", default="fpfh-gc", help="fpfh-gc (default), fpfh, or gcnet with --weights")
    p.add_argument("--voxel-size", type=float, default=None, help="working voxel in the clouds' unit (default: auto)")
    p.add_argument("--weights", default=None, help="checkpoint for --method gcnet: a native one or an authors' "
                                                     "GCNet .pth")
    p.add_argument("--config", default=None, help="configuration of an authors' checkpoint (3dmatch, kitti, mvp; "
                                                    "default: recognised from its shapes)")
    p.add_argument("--device", default=None, help="torch device of --method gcnet (cpu, cuda)")
    p.add_argument("--estimator", default=None, choices=["auto", "authors", "native"],
                   help="pose estimator of --method gcnet: the authors' Open3D RANSAC, gcnet's native RANSAC, "
                        "or auto (the authors' for their weights; the default)")
    p.add_argument("--refine", action="store_true", help="polish the pose with point-to-plane ICP")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=None)
    p.add_argument("--out", default=None, help="write the 4x4 T_target_source to this text file")
    p.add_argument("--save-aligned", default=None, help="write the transformed source cloud here")
    p.add_argument("--json", action="store_true", help="print a JSON report instead of text")
    p.set_defaults(run=run)
