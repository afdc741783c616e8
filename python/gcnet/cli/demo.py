"""``gcnet demo``: register a synthetic indoor scan pair, no data needed.

Generates a 3DMatch-like pair by ray casting a furnished room (the source under a random
rotation), registers it with the chosen method, prints the rotation and translation errors
against the exact ground truth and the per-stage timings, and writes a before/after PNG (axes
in metres, the inlier correspondences drawn) to --out, whose folder must exist.
"""

from __future__ import annotations

import time

from ..evaluation.metrics import relative_rotation_error, relative_translation_error
from . import options
from .outputs import check_outputs
from .register import PLOT_SUFFIXES


def run_demo(method: str, seed: int, overlap: tuple[float, float], out: str, threads: int | None) -> int:
    from .. import api, get_num_threads
    from ..data.synthetic import indoor_pair
    from ..viz import plot_before_after

    if method in options.WEIGHTED_METHODS:
        raise ValueError(f"--method {method} needs weights, which gcnet demo does not take: run "
                         f"`gcnet register SOURCE TARGET --method {method} --weights CKPT`")
    check_outputs([("--out", out, PLOT_SUFFIXES, "picture")])  # refused before the work, not after it
    started = time.perf_counter()
    source, target, T_gt, meta = indoor_pair(seed, overlap=overlap)
    print(f"synthetic indoor pair (seed {seed}): {len(source):,} + {len(target):,} points, "
          f"overlap {100 * meta['overlap']:.0f} %, generated in {time.perf_counter() - started:.1f} s")
    result = api.register(source, target, method=method, seed=seed, num_threads=threads)
    T = result.transformation
    rre = float(relative_rotation_error(T[:3, :3], T_gt[:3, :3]))
    rte = float(relative_translation_error(T[:3, 3], T_gt[:3, 3]))
    print(f"{method} on {threads or get_num_threads()} threads: "
          f"{1000 * sum(result.timings.values()):.0f} ms  ("
          + ", ".join(f"{k} {1000 * v:.0f}" for k, v in result.timings.items()) + " ms)")
    print(f"voxel {result.info.get('voxel_size', float('nan')):.3f} m, {result.num_correspondences} correspondences, "
          f"{result.num_inliers} inliers, {result.num_iterations} RANSAC draws")
    print(f"rotation error {rre:.2f} deg, translation error {100 * rte:.1f} cm")
    plot_before_after(source, target, T, out, title=f"gcnet {method}: RRE {rre:.2f} deg, RTE {100 * rte:.1f} cm",
                      unit="m", src_corr_points=result.info.get("src_corr_points"),
                      tgt_corr_points=result.info.get("tgt_corr_points"), inlier_mask=result.inlier_mask)
    print(f"before/after picture: {out}")
    ok = result.converged and rre < 15 and rte < 0.3
    print("result: OK (registered within 15 deg / 30 cm)" if ok else "result: FAILED to register this pair")
    return 0 if ok else 1


def add_parser(subparsers) -> None:
    p = options.add_command(subparsers, "demo", "register a synthetic indoor scan pair (no data needed)")
    options.add_method(p, weights=False)
    options.add_seed(p, help="seed of the synthetic pair and of the registration")
    p.add_argument("--overlap", type=float, nargs=2, default=(0.4, 0.8), metavar=("LO", "HI"),
                   help="overlap range of the generated pair")
    p.add_argument("--out", default="gcnet-demo.png", metavar="PNG", help="where to write the before/after picture")
    options.add_threads(p)
    options.add_quiet(p, shows=None)
    p.set_defaults(run=lambda a: run_demo(a.method, a.seed, tuple(a.overlap), a.out, a.threads))
