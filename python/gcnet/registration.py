"""The one registration back end: descriptors in, a verified pose out.

Every method (the classical FPFH ones, the learned GCNet one, a user's own descriptor) ends in
:func:`register_descriptors`: match the descriptors (consistent voting over several levels, or
nearest neighbours on one), estimate the pose robustly (RANSAC), optionally refine it
(point-to-plane ICP), and judge it with :func:`evaluate_registration`, so that ``fitness`` and
``inlier_rmse`` mean the same thing whatever the method.

Bring your own descriptor::

    levels_s = [my_descriptor(source)]          # (N, C) per level, coarsest first
    levels_t = [my_descriptor(target)]
    result = gcnet.registration.register_descriptors(source, target, levels_s, levels_t,
                                                     inlier_threshold=0.05)

Frames: every pose is ``T_target_source`` (4x4 float64, ``p_target = R @ p_source + t``) in the
frames and unit of the points passed in.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace
from typing import Callable

import numpy as np

from . import estimation, geometry, transforms
from . import matching as descriptor_matching  # the name `matching` is register_descriptors' settings
from ._timing import StageTimer
from ._validation import as_points, derived_seed, non_negative_int, positive_float
from .estimation import RANSAC_DEFAULTS, RansacSettings
from .result import RegistrationResult
from .verification import DEFAULT_MIN_SCORE, settle_pose, verify_pose

__all__ = ["evaluate_registration", "register_descriptors", "Estimator", "MatchingSettings", "PoseSettings",
           "RansacSettings"]


@dataclass(frozen=True)
class MatchingSettings:
    """How :func:`register_descriptors` pairs the descriptors (its first stage)."""

    # GCNet's consistent voting over two or more levels with this geometric consistency distance
    # (the points' unit); None matches one level by nearest neighbours instead
    voting_distance: float | None = None
    match_level: int = -1  # the level matched without voting (the last, the finest)
    mutual: bool = True  # keep only mutual nearest neighbours when matching one level


@dataclass(frozen=True)
class PoseSettings:
    """What :func:`register_descriptors` does with RANSAC's best pose."""

    alternative_hypotheses: int = 2  # distinct runner-up poses verified against the best (0: none)
    refine: bool = False  # point-to-plane ICP (needs target_normals)
    settle: bool = True  # without refine, the pose the verification's settling ICP moves it to


_STAGES = (MatchingSettings, RansacSettings, PoseSettings)


def _stage_settings(matching, ransac, pose, keywords: dict) -> tuple:
    """The three stages' settings, with the flat keywords of the old signature (voting_distance,
    match_level, mutual, max_iterations, confidence, edge_ratio, polish, alternative_hypotheses,
    refine, settle) folded in: callers that pass them keep working."""
    stages = [matching or MatchingSettings(), ransac or RANSAC_DEFAULTS, pose or PoseSettings()]
    for key, value in keywords.items():
        owner = next((i for i, stage in enumerate(_STAGES) if key in {f.name for f in fields(stage)}), None)
        if owner is None:
            raise TypeError(f"register_descriptors() got an unexpected keyword argument {key!r}")
        stages[owner] = replace(stages[owner], **{key: value})
    return tuple(stages)

# estimator(source_key_points, target_key_points, source_levels, target_levels, voted_pairs,
#           fixed_by, inlier_threshold) -> RegistrationResult whose correspondences index the key
# points: a pose estimator other than the native RANSAC (the authors' Open3D RANSAC is one).
Estimator = Callable[..., RegistrationResult]


def evaluate_registration(source, target, transformation, inlier_threshold: float, *, num_threads=None) -> dict:
    """How well ``transformation`` aligns ``source`` onto ``target`` (Open3D's definition).

    Every source point is moved by ``transformation`` and paired with its nearest target point;
    the pairs closer than ``inlier_threshold`` are the inliers.

    Args:
        source: (N, 3) source points; target: (M, 3) target points (float32/float64, the
            caller's frames). transformation: 4x4 T_target_source. inlier_threshold: inlier
            distance in the points' unit.

    Returns:
        dict with ``fitness`` (inliers / N), ``inlier_rmse`` (RMS distance of the inlier pairs,
        inf when there are none) and ``correspondence_set`` ((K, 2) int64 (source index,
        target index) of the inlier pairs).
    """
    src = as_points(source, "source")
    tgt = as_points(target, "target")
    T = np.asarray(transformation, dtype=np.float64)
    if T.shape != (4, 4) or not np.isfinite(T).all():
        raise ValueError(f"transformation must be a finite 4x4 matrix, got shape {T.shape}")
    threshold = positive_float(inlier_threshold, "inlier_threshold")
    evaluation, _ = _evaluate(src, tgt, T, threshold, num_threads)
    return evaluation


def _evaluate(src, tgt, T, threshold, num_threads) -> tuple[dict, np.ndarray]:
    """evaluate_registration's dict, and each moved source point's nearest-target distance."""
    if len(src) == 0 or len(tgt) == 0:
        empty = {"fitness": 0.0, "inlier_rmse": float("inf"), "correspondence_set": np.zeros((0, 2), np.int64)}
        return empty, np.zeros(0)
    index, dist = geometry.knn(transforms.apply(T, src), tgt, 1, num_threads=num_threads)
    close = dist[:, 0] < threshold
    return {
        "fitness": float(close.mean()),
        "inlier_rmse": float(np.sqrt(np.mean(dist[close, 0] ** 2))) if close.any() else float("inf"),
        "correspondence_set": np.stack([np.flatnonzero(close), index[close, 0]], axis=1).astype(np.int64),
    }, dist[:, 0]


# Draws of each runner-up search: the runner-ups only need to be found, not polished to the
# last inlier, and this keeps the search a few percent of a registration.
ALTERNATIVE_ITERATIONS = 3_000
# A correspondence within this many inlier thresholds of an earlier pose counts as explained by
# it: the next search must find a pose apart from the earlier ones, not their near-inliers.
EXPLAINED = 3.0
# A runner-up is verified (and may win) when it has at least this share of the best's inliers.
CONTENDER_SUPPORT = 0.7


def _residuals(T, src_corr, tgt_corr) -> np.ndarray:
    """|T s - t| of each correspondence (s, t)."""
    return np.linalg.norm(transforms.apply(T, src_corr) - tgt_corr, axis=1)


def _distinct_hypotheses(src, tgt, correspondences, best, threshold, count, ransac: RansacSettings, seed,
                         num_threads) -> list[np.ndarray]:
    """Up to ``count`` runner-up poses, each RANSAC's best on the correspondences that no
    earlier pose explains (sequential RANSAC): distinct poses a symmetric scene offers."""
    src_corr, tgt_corr = src[correspondences[:, 0]], tgt[correspondences[:, 1]]
    unexplained = np.ones(len(correspondences), bool)
    found, latest = [], best.transformation
    for round_ in range(count):
        unexplained &= _residuals(latest, src_corr, tgt_corr) >= EXPLAINED * threshold
        rest = np.flatnonzero(unexplained)
        if len(rest) < 3:
            break
        pairs = np.stack([rest, rest], axis=1)
        runner_up = estimation.ransac(src_corr, tgt_corr, pairs, threshold, max_iterations=ransac.max_iterations,
                                      confidence=ransac.confidence, edge_ratio=ransac.edge_ratio,
                                      seed=derived_seed(seed, round_ + 1), num_threads=num_threads,
                                      polish=ransac.polish)
        if not runner_up.converged or runner_up.num_inliers < 3:
            break
        latest = runner_up.transformation
        found.append(latest)
    return found


def _key_indices(keys, count: int, name: str) -> np.ndarray:
    if keys is None:
        return np.arange(count)
    keys = np.asarray(keys)
    if keys.ndim != 1 or (keys.size and not np.issubdtype(keys.dtype, np.integer)):
        raise ValueError(f"{name} must be a 1-D integer array of point indices")
    if keys.size and (keys.min() < 0 or keys.max() >= count):
        raise ValueError(f"{name} indexes outside its cloud of {count} points")
    return keys


def _levels(levels, rows: int, name: str) -> list[np.ndarray]:
    if isinstance(levels, np.ndarray) and levels.ndim == 2:
        levels = [levels]
    levels = list(levels)
    if not levels:
        raise ValueError(f"{name} must hold at least one (N, C) descriptor array")
    for i, level in enumerate(levels):
        if np.ndim(level) != 2 or len(level) != rows:
            raise ValueError(f"{name}[{i}] must be ({rows}, C), one row per key point; got shape {np.shape(level)}")
    # Checked here under the caller's names (matching would call them queries / refs).
    return [descriptor_matching.checked_features(level, f"{name}[{i}]") for i, level in enumerate(levels)]


def register_descriptors(
    source,
    target,
    source_levels,
    target_levels,
    *,
    inlier_threshold: float,
    source_keys=None,
    target_keys=None,
    matching: MatchingSettings | None = None,
    ransac: RansacSettings | None = None,
    pose: PoseSettings | None = None,
    seed: int = 0,
    target_normals=None,
    estimator: Estimator | None = None,
    min_score: float = DEFAULT_MIN_SCORE,
    num_threads=None,
    timer: StageTimer | None = None,
    **stage_keywords,
) -> RegistrationResult:
    """Register two clouds from per-point descriptors.

    Args:
        source: (N, 3) and target: (M, 3) points (float32/float64, each in its own frame): the
            clouds the pose is estimated on and evaluated against.
        source_levels, target_levels: the descriptors of the key points, a list of levels
            (each (Ns, C_l) / (Nt, C_l), float32 or float64, coarsest first) or one (N, C) array.
        inlier_threshold: RANSAC's inlier distance, ICP's correspondence distance and the
            evaluation's inlier distance, in the points' unit.
        source_keys, target_keys: (Ns,) / (Nt,) indices of the described points in
            ``source`` / ``target`` (None: every point is described).
        matching: :class:`MatchingSettings`. ``voting_distance``: with two or more levels, match
            by GCNet's consistent voting (:func:`gcnet.matching.consistent_voting`) with this geometric
            consistency distance; None matches one level (``match_level``, ``mutual``) instead.
        ransac: :class:`gcnet.estimation.RansacSettings`, the native RANSAC's draw limit,
            stopping confidence, edge check and polish (its defaults: ``RANSAC_DEFAULTS``).
        seed: RANSAC's seed, in [0, 2**63) (the same seed gives the same pose at any thread count).
        pose: :class:`PoseSettings`. ``refine``: polish the pose with point-to-plane ICP against
            ``target_normals`` ((M, 3), required then); the inlier mask is then recomputed at
            the refined pose.
            ``settle``: without ``refine``, return the pose the verification's short settling ICP
            (:func:`gcnet.verification.settle_pose`) moves RANSAC's pose to: RANSAC fits sparse,
            noisy correspondences and can leave a right pose a few degrees off on low-overlap
            pairs; settled, it lies on the surfaces. Native RANSAC only (another estimator's pose
            is returned as it gave it). False: RANSAC's pose as it is.
            ``alternative_hypotheses``: besides RANSAC's best, how many distinct runner-up poses to
            find (sequential RANSAC on the correspondences no earlier pose explains, at most
            ALTERNATIVE_ITERATIONS draws each) and verify; the verified best is kept. 0 keeps
            RANSAC's best as it is. Native RANSAC only.
        estimator: a pose estimator other than the native RANSAC (see :data:`Estimator`).
        min_score: the verification score at and above which the pose counts as converged
            (:mod:`gcnet.verification`).
        **stage_keywords: the stage settings' fields one by one (``voting_distance=``,
            ``refine=``, ``max_iterations=``, ...), as this function took them before the
            settings objects; each replaces that field of its stage's settings.
        timer: a StageTimer whose stages this call extends ("voting" or "matching",
            "ransac", "hypotheses", "icp" or "settle", "evaluate", "verify"); the result's ``timings`` are its
            stages.

    Returns:
        RegistrationResult: ``transformation`` T_target_source; ``correspondences`` (K, 2) int64
        (source index, target index) into ``source`` / ``target``; ``inlier_mask`` (K,) at the
        final pose; ``fitness`` / ``inlier_rmse`` from :func:`evaluate_registration` over the
        whole ``source``; ``score`` and ``converged`` from :func:`gcnet.verification.verify_pose`
        at the final pose (``info["reason"]`` says why when not converged,
        ``info["verification"]`` holds the evidence); ``info`` also has
        ``num_correspondences``, ``voting_levels`` (when voting), ``settled_from`` (the pose
        before settling, when settling moved it) and the matched points (``src_corr_points`` /
        ``tgt_corr_points``).
    """
    matching, ransac, pose = _stage_settings(matching, ransac, pose, stage_keywords)
    timer = timer or StageTimer()
    src = as_points(source, "source")
    tgt = as_points(target, "target")
    src_keys = _key_indices(source_keys, len(src), "source_keys")
    tgt_keys = _key_indices(target_keys, len(tgt), "target_keys")
    src_levels = _levels(source_levels, len(src_keys), "source_levels")
    tgt_levels = _levels(target_levels, len(tgt_keys), "target_levels")
    if len(src_levels) != len(tgt_levels):
        raise ValueError(f"source_levels has {len(src_levels)} levels but target_levels {len(tgt_levels)}")
    threshold = positive_float(inlier_threshold, "inlier_threshold")
    alternative_hypotheses = non_negative_int(pose.alternative_hypotheses, "alternative_hypotheses")
    match_level = matching.match_level
    if isinstance(match_level, bool) or not isinstance(match_level, (int, np.integer)) \
            or not -len(src_levels) <= match_level < len(src_levels):
        raise ValueError(f"match_level must index the {len(src_levels)} descriptor levels "
                         f"({-len(src_levels)} to {len(src_levels) - 1}), got {match_level!r}")
    if pose.refine and target_normals is None:
        raise ValueError("refine=True needs target_normals (one unit normal per target point)")
    info: dict = {}

    pairs, fixed_by = _match(src[src_keys], tgt[tgt_keys], src_levels, tgt_levels, matching, info, timer, num_threads)

    alternatives: list[np.ndarray] = []
    if estimator is None:
        correspondences = np.stack([src_keys[pairs[:, 0]], tgt_keys[pairs[:, 1]]], axis=1).astype(np.int64)
        result = estimation.ransac(src, tgt, correspondences, threshold, max_iterations=ransac.max_iterations,
                                   confidence=ransac.confidence, edge_ratio=ransac.edge_ratio, seed=seed,
                                   num_threads=num_threads, polish=ransac.polish)
        if result.converged and alternative_hypotheses:
            runner_ups = replace(ransac, max_iterations=min(ransac.max_iterations, ALTERNATIVE_ITERATIONS))
            alternatives = _distinct_hypotheses(src, tgt, correspondences, result, threshold, alternative_hypotheses,
                                                runner_ups, seed, num_threads)
    else:
        result = estimator(src[src_keys], tgt[tgt_keys], src_levels, tgt_levels,
                           pairs if fixed_by is not None else None, fixed_by, threshold)
        # The estimator's correspondences index the key points: back to the clouds' indices.
        key_pairs = np.asarray(result.correspondences, dtype=np.int64).reshape(-1, 2)
        result.correspondences = np.stack([src_keys[key_pairs[:, 0]], tgt_keys[key_pairs[:, 1]]], axis=1).astype(np.int64)
        correspondences = result.correspondences
    info["num_correspondences"] = len(correspondences)
    timer.lap("ransac")

    src_corr, tgt_corr = src[correspondences[:, 0]], tgt[correspondences[:, 1]]
    runner_up = rival = None  # inliers of the strongest distinct pose not chosen; the best rival's score
    if alternatives:
        runner_up, rival = _choose_hypothesis(src, tgt, result, alternatives, src_corr, tgt_corr, threshold, seed,
                                              info)
        timer.lap("hypotheses")

    hypothesis = result.transformation
    transformation = _final_pose(src, tgt, result, src_corr, tgt_corr, threshold, pose, estimator is None,
                                 target_normals, seed, info, timer, num_threads)

    evaluation, distances = _evaluate(src, tgt, transformation, threshold, num_threads)
    result.transformation = transformation
    result.fitness = evaluation["fitness"]
    result.inlier_rmse = evaluation["inlier_rmse"]
    result.info.update(info, src_corr_points=src_corr, tgt_corr_points=tgt_corr)
    timer.lap("evaluate")
    if result.converged:
        verify_pose(src, tgt, transformation, src_corr, tgt_corr, threshold, num_tests=result.num_iterations,
                    nearest_distances=distances, runner_up_inliers=runner_up, rival_score=rival,
                    correspondence_pose=hypothesis,
                    min_score=min_score, seed=seed).apply(result)
        timer.lap("verify")
    else:
        result.score = 0.0
    result.timings = timer.timings
    return result


def _match(src_key_points, tgt_key_points, src_levels, tgt_levels, matching: MatchingSettings, info: dict,
           timer: StageTimer, num_threads) -> tuple[np.ndarray, np.ndarray | None]:
    """The putative (source key, target key) pairs, and the level that fixed each (voting only)."""
    if matching.voting_distance is not None and len(src_levels) >= 2:
        pairs, fixed_by = descriptor_matching.consistent_voting(
            src_levels, tgt_levels, src_key_points, tgt_key_points,
            positive_float(matching.voting_distance, "voting_distance"), num_threads=num_threads)
        info["voting_levels"] = np.bincount(fixed_by, minlength=len(src_levels)).tolist()
        timer.lap("voting")
        return pairs, fixed_by
    pairs = descriptor_matching.match_features(src_levels[matching.match_level], tgt_levels[matching.match_level],
                                               mutual=matching.mutual, num_threads=num_threads)
    timer.lap("matching")
    return pairs, None


def _choose_hypothesis(src, tgt, result, alternatives, src_corr, tgt_corr, threshold, seed,
                       info: dict) -> tuple[int, float | None]:
    """The verified best of RANSAC's distinct hypotheses wins (most inliers is not always the
    right pose: a symmetric scene has two good ones); ``result`` takes its pose and inlier
    mask. Only runner-ups with a real share of the winner's support are verified: the usual
    runner-up is noise, and skipping it keeps the search cheap. Returns (the inliers of the
    strongest pose not chosen, the best rival's verified score or None)."""
    hypotheses = [result.transformation] + alternatives
    support = [int(np.count_nonzero(_residuals(T, src_corr, tgt_corr) < threshold)) for T in hypotheses]
    contenders = [i for i, n in enumerate(support) if i == 0 or n >= CONTENDER_SUPPORT * support[0]]
    info["hypotheses"] = [{"num_inliers": n, "transformation": T.tolist()} for n, T in zip(support, hypotheses)]
    best, rival = 0, None
    if len(contenders) > 1:
        # Contenders are compared on their own evidence; the chosen pose meets its symmetric
        # rivals once, in the final verification (symmetry=False keeps this cheap).
        scores = {i: verify_pose(src, tgt, hypotheses[i], src_corr, tgt_corr, threshold,
                                 num_tests=result.num_iterations, symmetry=False, seed=seed).score
                  for i in contenders}
        for i, score in scores.items():
            info["hypotheses"][i]["score"] = score
        best = max(contenders, key=lambda i: (scores[i], -i))
        info["chosen_hypothesis"] = best
        rival = max(score for i, score in scores.items() if i != best)
        if best:
            result.transformation = hypotheses[best]
            result.inlier_mask = _residuals(result.transformation, src_corr, tgt_corr) < threshold
    return max(n for i, n in enumerate(support) if i != best), rival


def _final_pose(src, tgt, result, src_corr, tgt_corr, threshold, pose: PoseSettings, native: bool, target_normals,
                seed, info: dict, timer: StageTimer, num_threads) -> np.ndarray:
    """The chosen hypothesis refined by point-to-plane ICP (``pose.refine``), or settled by the
    verification's short ICP (``pose.settle``, native RANSAC only), or as it is; ``result``'s
    inlier mask follows the pose."""
    hypothesis = result.transformation
    if result.converged and pose.refine:
        refined = estimation.icp_point_to_plane(src, tgt, target_normals, hypothesis, inlier_threshold=threshold,
                                                num_threads=num_threads)
        info["icp_iterations"] = refined.num_iterations
        result.inlier_mask = _residuals(refined.transformation, src_corr, tgt_corr) < threshold
        timer.lap("icp")
        return refined.transformation
    if result.converged and pose.settle and native:
        transformation = settle_pose(src, tgt, hypothesis, threshold, seed=seed)
        if not np.array_equal(transformation, hypothesis):
            info["settled_from"] = hypothesis.tolist()
        result.inlier_mask = _residuals(transformation, src_corr, tgt_corr) < threshold
        timer.lap("settle")
        return transformation
    return hypothesis
