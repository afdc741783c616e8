"""What the builder adds to a method's result: the verification of a pose the method did not
verify itself (a user's method), and the hint for a voxel far below the points' spacing."""

from __future__ import annotations


from ..result import RegistrationResult
from ..transforms import rigidity_problem


def verify_foreign(result: RegistrationResult, src, tgt, min_score: float) -> RegistrationResult:
    """Verify the pose of a method that did not (a user's method): with the correspondences it
    reports in ``info`` ("src_corr_points" / "tgt_corr_points", (K, 3) in the source / target
    frame) at its ``info["inlier_threshold"]`` (else 1.5 voxels). A pose without
    correspondences cannot be verified: not converged."""
    from ..verification import verify_pose

    if not result.converged:
        result.score = 0.0
        return result
    sc, tc = result.info.get("src_corr_points"), result.info.get("tgt_corr_points")
    if sc is None or tc is None or len(sc) == 0:
        result.score, result.converged = 0.0, False
        result.info["reason"] = ("the method reported no correspondences (info['src_corr_points'] / "
                                 "['tgt_corr_points']), so its pose cannot be verified")
        return result
    problem = rigidity_problem(result.transformation)
    if problem:
        result.score, result.converged = 0.0, False
        result.info["reason"] = f"the method's transformation is not a rigid transform: {problem}"
        return result
    threshold = result.info.get("inlier_threshold")
    if threshold is None:
        from .fpfh import auto_voxel_size

        threshold = 1.5 * float(result.info.get("voxel_size") or auto_voxel_size(src, tgt))
    return verify_pose(src, tgt, result.transformation, sc, tc, float(threshold), num_tests=max(result.num_iterations, 1),
                       min_score=min_score).apply(result)


# A chosen voxel this many times below the cloud's point spacing voxelises nothing away, and
# descriptors over a few voxels describe noise: the failure's likely cause, worth saying.
SMALL_VOXEL_RATIO = 0.1


def explain_small_voxel(result: RegistrationResult, src, voxel_size: float) -> None:
    from ..geometry import point_spacing  # the native core, loaded where a search runs

    spacing = point_spacing(src)
    if voxel_size < SMALL_VOXEL_RATIO * spacing:
        reason = result.info.get("reason") or "no trustworthy pose found"
        result.info["reason"] = (f"{reason}; note: voxel_size={voxel_size:g} is far below the source's point spacing "
                                 f"({spacing:.3g}, the median nearest-neighbour distance): try voxel_size='auto' "
                                 "or a value near the spacing")
