"""Method "open3d-fpfh": Open3D's global registration tutorial, as the peer to compare against.

The recipe (open3d.org, "Global registration"), with v the voxel size:

1. ``voxel_down_sample(v)``;
2. ``estimate_normals(KDTreeSearchParamHybrid(2 v, 30))``;
3. ``compute_fpfh_feature(KDTreeSearchParamHybrid(5 v, 100))``;
4. ``registration_ransac_based_on_feature_matching`` with ``mutual_filter=True``, distance
   threshold 1.5 v, ``TransformationEstimationPointToPoint(False)``, ``ransac_n=3``, checkers
   edge length 0.9 and distance 1.5 v, ``RANSACConvergenceCriteria(max_iterations, confidence)``
   (100,000 and 0.999 in the tutorial);
5. with ``refine=True``: point-to-plane ``registration_icp`` at 0.4 v (the tutorial's
   refinement; here on the voxelised clouds, which carry the normals).

The putative correspondences RANSAC drew from are recomputed with Open3D's own
``correspondences_from_features(mutual_filter=True)`` (the same search the RANSAC call makes),
so the result reports them, their inlier mask under the final pose and their coordinates
(``info["src_corr_points"]`` / ``["tgt_corr_points"]``, (M, 3) float64 in the source / target
frame) for the inlier ratio; that search is timed apart (``info["putative_seconds"]``), not
counted in ``timings``.
"""

from __future__ import annotations

import time

import numpy as np

from .. import _open3d as open3d_glue
from .._timing import StageTimer
from ..extras import require
from ..result import RegistrationResult
from ..transforms import apply
from ..verification import verify_pose

# The tutorial's RANSACConvergenceCriteria: Open3D's recipe, not gcnet's RANSAC (estimation.RANSAC_DEFAULTS).
TUTORIAL_MAX_ITERATIONS, TUTORIAL_CONFIDENCE = 100_000, 0.999


@open3d_glue.messages_to_stderr()
def register_open3d_fpfh(source, target, voxel_size: float, *, max_iterations: int = TUTORIAL_MAX_ITERATIONS,
                         confidence: float = TUTORIAL_CONFIDENCE, refine: bool = False,
                         seed: int = 0) -> RegistrationResult:
    """Register (N, 3) ``source`` onto (M, 3) ``target`` (float arrays, same unit as
    ``voxel_size``) with the tutorial recipe; returns T_target_source in the caller's frames.

    ``correspondences`` (M, 2) int64 index the voxelised clouds (``info["source_points"]`` /
    ``["target_points"]`` points). ``num_iterations`` is 0: Open3D does not report it.
    ``converged`` is False when RANSAC kept fewer than 3 inlier correspondences or the pose
    fails :func:`gcnet.verification.verify_pose` (the ``score`` and reason every method gives).
    """
    import open3d as o3d

    reg = o3d.pipelines.registration
    open3d_glue.seed(o3d, seed)
    timer = StageTimer()
    lap, timings = timer.lap, timer.timings
    src = open3d_glue.cloud(o3d, source).voxel_down_sample(voxel_size)
    tgt = open3d_glue.cloud(o3d, target).voxel_down_sample(voxel_size)
    lap("voxelize")
    info = {"method": "open3d-fpfh", "voxel_size": voxel_size, "source_points": len(src.points),
            "target_points": len(tgt.points)}
    if min(len(src.points), len(tgt.points)) < 3:
        info["reason"] = f"fewer than 3 voxels at voxel_size={voxel_size:g}"
        return RegistrationResult(np.eye(4), converged=False, timings=timings, info=info)
    for cloud in (src, tgt):
        cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * voxel_size, max_nn=30))
    lap("normals")
    feature_search = o3d.geometry.KDTreeSearchParamHybrid(radius=5 * voxel_size, max_nn=100)
    src_fpfh = reg.compute_fpfh_feature(src, feature_search)
    tgt_fpfh = reg.compute_fpfh_feature(tgt, feature_search)
    lap("fpfh")
    threshold = 1.5 * voxel_size
    ransac = reg.registration_ransac_based_on_feature_matching(
        src, tgt, src_fpfh, tgt_fpfh, True, threshold,
        reg.TransformationEstimationPointToPoint(False), 3,
        [reg.CorrespondenceCheckerBasedOnEdgeLength(0.9), reg.CorrespondenceCheckerBasedOnDistance(threshold)],
        reg.RANSACConvergenceCriteria(int(max_iterations), float(confidence)),
    )
    lap("ransac")
    T = np.array(ransac.transformation, dtype=np.float64)
    converged = len(ransac.correspondence_set) >= 3
    fitness = float(ransac.fitness)
    rmse = float(ransac.inlier_rmse) if converged else float("inf")
    if converged and refine:
        icp = reg.registration_icp(src, tgt, 0.4 * voxel_size, T, reg.TransformationEstimationPointToPlane())
        T, fitness, rmse = np.array(icp.transformation, dtype=np.float64), float(icp.fitness), float(icp.inlier_rmse)
        lap("icp")

    started = time.perf_counter()
    corr = np.asarray(reg.correspondences_from_features(src_fpfh, tgt_fpfh, True), dtype=np.int64).reshape(-1, 2)
    src_pts, tgt_pts = np.asarray(src.points), np.asarray(tgt.points)
    src_corr, tgt_corr = src_pts[corr[:, 0]], tgt_pts[corr[:, 1]]
    residual = np.linalg.norm(apply(T, src_corr) - tgt_corr, axis=1)
    info.update(num_correspondences=len(corr), src_corr_points=src_corr, tgt_corr_points=tgt_corr,
                putative_seconds=time.perf_counter() - started)
    timer.skip()
    result = RegistrationResult(
        transformation=T,
        fitness=fitness if converged else 0.0,
        inlier_rmse=rmse,
        correspondences=corr,
        inlier_mask=residual < threshold,
        num_iterations=0,
        converged=converged,
        score=0.0,
        timings=timings,
        info=info,
    )
    if not converged:
        info["reason"] = "RANSAC found no pose with 3 or more inlier correspondences"
        return result
    # The same verification as every gcnet method; Open3D does not report its draws, so the
    # a-contrario test counts the most it may have made (conservative).
    verify_pose(src_pts, tgt_pts, T, src_corr, tgt_corr, threshold, num_tests=int(max_iterations), seed=seed).apply(result)
    lap("verify")
    return result


def make_open3d_fpfh(voxel_size="auto", max_iterations: int = TUTORIAL_MAX_ITERATIONS,
                     confidence: float = TUTORIAL_CONFIDENCE,
                     refine: bool = False, seed: int = 0, num_threads=None):
    """Factory of "open3d-fpfh" (see :mod:`gcnet.methods`).

    ``voxel_size``: a number or "auto" (:func:`gcnet.methods.fpfh.auto_voxel_size`, about 6,000
    points in the larger cloud). ``max_iterations`` / ``confidence`` go to
    ``RANSACConvergenceCriteria`` (the tutorial's 100,000 draws unless given, through every door).
    ``num_threads`` caps Open3D's threads with ``open3d.utility.set_max_threads`` (process-wide,
    when this Open3D has it). Open3D's RANSAC threads share one random generator: with more than
    one thread the same seed can give another pose from call to call; ``num_threads=1`` makes the
    pose a function of the seed. The recipe describes every voxel, so there is no ``num_samples``:
    it, like any other option, is refused (TypeError) by :func:`gcnet.methods.builder.build_method`.
    """
    o3d = require("open3d", "method 'open3d-fpfh'")

    open3d_glue.limit_threads(o3d, num_threads)

    def run(source, target) -> RegistrationResult:
        from .fpfh import auto_voxel_size

        src, tgt = np.asarray(source), np.asarray(target)
        voxel = auto_voxel_size(src, tgt) if voxel_size == "auto" else float(voxel_size)
        return register_open3d_fpfh(src, tgt, voxel, max_iterations=max_iterations, confidence=confidence,
                                    refine=refine, seed=seed)

    return run
