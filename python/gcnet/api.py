"""gcnet.register: the one front door."""

from __future__ import annotations

import numbers
import os
import time

import numpy as np

from ._inputs import as_cloud
from ._validation import positive_float, positive_int, thread_count
from .methods import as_result, get_method
from .result import RegistrationResult
from .transforms import rigidity_problem
from .verification import DEFAULT_MIN_SCORE, apply_min_score, check_min_score, verify_pose

MAX_SEED = 2**63 - 1


def _seed(value) -> int:
    """A seed is a whole number in [0, 2**63): numpy's generators refuse negatives, and a
    float would be truncated silently."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"seed must be an integer, got {type(value).__name__} {value!r}")
    if not 0 <= value <= MAX_SEED:
        raise ValueError(f"seed must be in [0, 2**63 - 1], got {value}")
    return int(value)


def _verify_foreign(result: RegistrationResult, src, tgt, min_score: float, num_threads) -> RegistrationResult:
    """Verify the pose of a method that did not (a user's method): with the correspondences it
    reports in ``info`` ("src_corr_points" / "tgt_corr_points") at its ``info["inlier_threshold"]``
    (else 1.5 voxels). A pose without correspondences cannot be verified: not converged."""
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
        from .methods.fpfh import auto_voxel_size

        threshold = 1.5 * float(result.info.get("voxel_size") or auto_voxel_size(src, tgt))
    return verify_pose(src, tgt, result.transformation, sc, tc, float(threshold), num_tests=max(result.num_iterations, 1),
                       min_score=min_score, num_threads=num_threads).apply(result)


def register(
    source,
    target,
    *,
    method: str = "fpfh-gc",
    voxel_size: float | str = "auto",
    num_samples: int = 5000,
    max_iterations: int = 1_000_000,
    confidence: float = 0.999,
    refine: bool = False,
    seed: int = 0,
    min_score: float = DEFAULT_MIN_SCORE,
    num_threads: int | None = None,
    **options,
) -> RegistrationResult:
    """Find the rigid transform that aligns ``source`` onto ``target``.

    Args:
        source, target: (N, 3) arrays of real numbers (float16/32/64 or integers, converted
            exactly to float64; metres or any unit), nested lists of numbers, Open3D point
            clouds, torch tensors or paths to point files. They may start in any relative pose.
        method: "fpfh-gc" (multi-scale FPFH + consistent voting + RANSAC, the default),
            "fpfh" (single-scale FPFH + mutual matching + RANSAC), "gcnet" (the learned
            network: needs ``weights=`` a checkpoint and the learned extra), "open3d-fpfh"
            (Open3D's FPFH + RANSAC recipe, the peer baseline: the open3d extra), or any method
            registered with :func:`gcnet.methods.register_method`
            (:func:`gcnet.methods.available_methods` lists them).
        voxel_size: working resolution in the clouds' unit, or "auto" (chosen from the clouds'
            extent and density; reported in ``result.info["voxel_size"]``).
        num_samples: points per cloud that get descriptors.
        max_iterations, confidence: RANSAC's draw limit and stopping confidence.
        refine: polish the RANSAC pose with point-to-plane ICP.
        seed: an integer in [0, 2**63); the same seed gives the same result at any thread count.
        min_score: the verification score (in [0, 1]) at and above which the result counts as
            converged (:data:`gcnet.verification.DEFAULT_MIN_SCORE` by default; lower accepts
            more poses and more wrong ones).
        num_threads: OpenMP threads (None: :func:`gcnet.set_num_threads`'s default).
        **options: method-specific settings (e.g. ``weights=`` for "gcnet"). The FPFH methods
            turn their normals to face each cloud's sensor: ``viewpoint="auto"`` (the default:
            the origin of each cloud's frame, where scans put their sensor, unless it lies more
            than a bounding-box diagonal off the cloud, then its centroid), ``"origin"``,
            ``"centroid"``, or one (3,) point for both; ``source_viewpoint=`` /
            ``target_viewpoint=`` give each cloud its own, and a ``.pcd`` path whose header
            names a VIEWPOINT passes its translation as that cloud's (unless ``viewpoint`` is
            given). ``info["viewpoint"]`` says which rule each cloud got.

    Returns:
        RegistrationResult: ``transformation`` is T_target_source (4x4 float64,
        ``p_target = R @ p_source + t``); ``score`` the calibrated verification score (about a
        fraction ``score`` of results with this score are right); ``converged`` is
        ``score >= min_score``, False when no trustworthy pose was found, with the reason in
        words in ``info["reason"]``.

    Every input form of the same points (float32, float64 or integer arrays, lists, Open3D
    clouds, torch tensors, .ply / .pcd / .npy / ... files) is brought to one float64 form first, so they all
    give bit-identical poses.
    """
    started = time.perf_counter()
    src = as_cloud(source, "source")
    tgt = as_cloud(target, "target")
    for cloud, name in ((src, "source"), (tgt, "target")):
        if len(cloud) < 3:
            raise ValueError(f"{name} must hold at least 3 points, got {len(cloud)}")
    if voxel_size != "auto":
        voxel_size = positive_float(voxel_size, "voxel_size")
    settings = dict(
        voxel_size=voxel_size,
        num_samples=positive_int(num_samples, "num_samples"),
        max_iterations=positive_int(max_iterations, "max_iterations"),
        confidence=float(confidence),
        refine=bool(refine),
        seed=_seed(seed),
        num_threads=thread_count(num_threads) or None,
        **options,
    )
    if not 0 < settings["confidence"] < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    min_score = check_min_score(min_score)
    if method in VIEWPOINT_METHODS and "viewpoint" not in options:
        settings.update(_file_viewpoints(source, target, options))
    result = as_result(get_method(method, **settings)(src, tgt))
    if result.score is None:
        _verify_foreign(result, src, tgt, min_score, settings["num_threads"])
    else:
        apply_min_score(result, min_score)
    if not result.converged and voxel_size != "auto":
        _explain_small_voxel(result, src, voxel_size)
    result.info.setdefault("total_seconds", time.perf_counter() - started)
    return result


# The methods whose normals face a viewpoint (FPFHConfig.viewpoint): a cloud file that names its
# sensor's position (a PCD's VIEWPOINT) gives them that point.
VIEWPOINT_METHODS = ("fpfh", "fpfh-gc")


def _file_viewpoints(source, target, options) -> dict:
    """source_viewpoint / target_viewpoint from the files that name one, unless given."""
    from .io import read_viewpoint

    found = {}
    for value, key in ((source, "source_viewpoint"), (target, "target_viewpoint")):
        if key not in options and isinstance(value, (str, os.PathLike)):
            point = read_viewpoint(value)
            if point is not None:
                found[key] = point
    return found


# A chosen voxel this many times below the cloud's point spacing voxelises nothing away, and
# descriptors over a few voxels describe noise: the failure's likely cause, worth saying.
SMALL_VOXEL_RATIO = 0.1


def point_spacing(points, sample: int = 2000) -> float:
    """The median distance from a point to its nearest other point (an evenly strided subset
    of at most ``sample`` points of the (N, 3) ``points`` as queries, all points as supports)."""
    from .geometry import knn

    queries = points[:: max(1, len(points) // sample)]
    _, distances = knn(queries, points, 2)
    return float(np.median(distances[:, 1]))


def _explain_small_voxel(result: RegistrationResult, src, voxel_size: float) -> None:
    spacing = point_spacing(src)
    if voxel_size < SMALL_VOXEL_RATIO * spacing:
        reason = result.info.get("reason") or "no trustworthy pose found"
        result.info["reason"] = (f"{reason}; note: voxel_size={voxel_size:g} is far below the source's point spacing "
                                 f"({spacing:.3g}, the median nearest-neighbour distance): try voxel_size='auto' "
                                 "or a value near the spacing")
