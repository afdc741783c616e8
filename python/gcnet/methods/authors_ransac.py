"""The authors' pose estimator for GCNet (their ``eval_3dmatch.py``), on this project's voting.

After consistent voting the release keeps the voted source samples, gives each the descriptor of
the level that fixed it (h, or m where only m agreed; the m-matched target samples get their m
descriptor too), and hands kept source and all target samples to Open3D's
``registration_ransac_based_on_feature_matching``: nearest target descriptor per source sample
(not mutual), 3-point hypotheses, edge-length (0.9) and distance checkers, 50,000 iterations,
the configuration's distance threshold. This module reproduces that step, so that the authors'
weights give the authors' numbers; the project's native RANSAC is the other estimator.
"""

from __future__ import annotations

import numpy as np

from .. import _open3d as open3d_glue
from ..extras import require
from ..result import RegistrationResult
from ..transforms import apply

__all__ = ["authors_ransac", "AUTHORS_MAX_ITERATIONS"]

AUTHORS_MAX_ITERATIONS = 50_000


def _feature(o3d, rows: np.ndarray):
    feature = o3d.pipelines.registration.Feature()
    feature.data = np.ascontiguousarray(rows.T, dtype=np.float64)
    return feature


@open3d_glue.messages_to_stderr()
def authors_ransac(source_points: np.ndarray, target_points: np.ndarray, source_levels: list[np.ndarray],
                   target_levels: list[np.ndarray], voted: np.ndarray | None, fixed_by: np.ndarray | None,
                   threshold: float, *, seed: int = 0, num_threads=None,
                   max_iterations: int = AUTHORS_MAX_ITERATIONS, confidence: float = 0.999) -> RegistrationResult:
    """The release's RANSAC on sampled points.

    Args:
        source_points: (Ns, 3) sampled source points; target_points: (Nt, 3) sampled target points.
        source_levels, target_levels: [h, m, l] (N, C) descriptors of the samples.
        voted: (M, 2) int64 (source sample, target sample) from consistent voting, or None
            (no voting: every source sample with its h descriptor).
        fixed_by: (M,) level that fixed each voted pair (0 = h, 1 = m), or None.
        threshold: RANSAC inlier distance, in the points' unit.

    Returns a RegistrationResult whose ``correspondences`` index the sampled points (the
    feature matches Open3D drew its hypotheses from) and whose ``fitness`` / ``inlier_rmse``
    are Open3D's (over the kept source samples).
    """
    o3d = require("open3d", "the authors' RANSAC (estimator='authors')")

    reg = o3d.pipelines.registration
    open3d_glue.limit_threads(o3d, num_threads)
    open3d_glue.seed(o3d, seed)
    if (voted is None) != (fixed_by is None):
        raise ValueError("voted and fixed_by go together: give both (consistent voting's output) or neither")
    src_desc, tgt_desc = np.array(source_levels[0], copy=True), np.array(target_levels[0], copy=True)
    if voted is None:
        keep = np.arange(len(source_points))
    else:
        keep = voted[:, 0]
        by_m = voted[fixed_by == 1]
        src_desc[by_m[:, 0]] = source_levels[1][by_m[:, 0]]
        tgt_desc[by_m[:, 1]] = target_levels[1][by_m[:, 1]]
    if len(keep) < 3:
        return RegistrationResult(np.eye(4), converged=False,
                                  info={"reason": f"only {len(keep)} voted correspondences: RANSAC needs 3"})
    src, tgt = open3d_glue.cloud(o3d, source_points[keep]), open3d_glue.cloud(o3d, target_points)
    src_feat, tgt_feat = _feature(o3d, src_desc[keep]), _feature(o3d, tgt_desc)
    result = reg.registration_ransac_based_on_feature_matching(
        src, tgt, src_feat, tgt_feat, False, float(threshold), reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(float(threshold))],
        reg.RANSACConvergenceCriteria(int(max_iterations), float(confidence)))
    T = np.array(result.transformation, dtype=np.float64)
    matches = np.asarray(reg.correspondences_from_features(src_feat, tgt_feat, False), dtype=np.int64).reshape(-1, 2)
    correspondences = np.stack([keep[matches[:, 0]], matches[:, 1]], axis=1)
    residual = np.linalg.norm(apply(T, source_points[correspondences[:, 0]])
                              - target_points[correspondences[:, 1]], axis=1)
    converged = len(result.correspondence_set) >= 3
    info = {"estimator": "authors (Open3D feature-matching RANSAC)"}
    if not converged:
        info["reason"] = "RANSAC found no pose with 3 or more inlier correspondences"
    return RegistrationResult(
        transformation=T if converged else np.eye(4),
        fitness=float(result.fitness) if converged else 0.0,
        inlier_rmse=float(result.inlier_rmse) if converged else float("inf"),
        correspondences=correspondences,
        inlier_mask=residual < threshold,
        num_iterations=0,  # Open3D does not report how many it ran
        converged=converged,
        info=info,
    )
