"""Registration metrics of the 3DMatch / 3DLoMatch, KITTI and MVP-RG benchmarks (their published protocols).

Conventions:

* A pose is ``T_target_source``, (4, 4) float64 with ``p_target = R @ p_source + t``; the
  estimate and the ground truth of a pair must map the same source frame into the same target
  frame (for a 3DMatch ``gt.log`` entry (i, j): source = fragment j, target = fragment i).
* Batches stack pairs along leading axes: (P, 4, 4), (P, 3, 3), (P, 3). Any numeric input is
  computed in float64.
* An estimate holding NaN (a method that gave up) makes that pair a failure, not an error.
* Angles are in degrees, distances in the clouds' unit (metres on the benchmarks).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

# The pose errors live with the transforms; re-exported here, the benchmarks' names.
from ..transforms import _array, _scalar_or_array, apply
from ..transforms import relative_rotation_error, relative_translation_error, transformation_errors

__all__ = [
    "relative_rotation_error",
    "relative_translation_error",
    "transformation_errors",
    "inlier_ratio",
    "feature_matching_recall",
    "registration_rmse_sq",
    "registration_recall_3dmatch",
    "registration_recall_rre_rte",
    "kitti_recall",
    "mvp_losses",
    "RecallResult",
    "MVPLosses",
]


def _same_batch(a: np.ndarray, b: np.ndarray, names: str) -> None:
    if a.shape != b.shape:
        raise ValueError(f"{names} must hold the same number of pairs, got shapes {a.shape} and {b.shape}")


# ----------------------------------------------------------------------------- correspondences


def inlier_ratio(src_corr_points, tgt_corr_points, T_gt, threshold: float = 0.10) -> float:
    """Fraction of putative correspondences with ``|T_gt x - y| < threshold``.

    Args:
        src_corr_points: (M, 3) source points x of the correspondences, source frame.
        tgt_corr_points: (M, 3) target points y, row k matched with source row k, target frame.
        T_gt: (4, 4) ground-truth ``T_target_source``.
        threshold: inlier distance, 0.10 m on 3DMatch.

    Returns:
        The ratio in [0, 1]; 0.0 for no correspondences.
    """
    src = _array(src_corr_points, (3,), "src_corr_points", finite=True)
    tgt = _array(tgt_corr_points, (3,), "tgt_corr_points", finite=True)
    T = _array(T_gt, (4, 4), "T_gt", finite=True)
    if src.ndim != 2 or src.shape != tgt.shape or T.ndim != 2:
        raise ValueError(
            "src_corr_points and tgt_corr_points must both be (M, 3) and T_gt (4, 4), "
            f"got {src.shape}, {tgt.shape}, {T.shape}"
        )
    if len(src) == 0:
        return 0.0
    residual = np.linalg.norm(apply(T, src) - tgt, axis=1)
    return float(np.mean(residual < threshold))


def feature_matching_recall(inlier_ratios, scenes=None, threshold: float = 0.05) -> float:
    """FMR: the fraction of pairs whose inlier ratio exceeds ``threshold`` (5 %).

    Args:
        inlier_ratios: (P,) inlier ratio per pair (see :func:`inlier_ratio`).
        scenes: optional (P,) scene label per pair; then the fraction is taken per scene and
            the scene fractions are averaged (the benchmarks' convention).
    """
    ratios = np.asarray(inlier_ratios, dtype=np.float64)
    if ratios.ndim != 1:
        raise ValueError(f"inlier_ratios must be a 1-D array, got shape {ratios.shape}")
    _, scene, _ = _summary(ratios > threshold, np.ones(len(ratios), bool), scenes)
    return scene


# --------------------------------------------------------------------------------- recalls


@dataclass(frozen=True)
class RecallResult:
    """Registration recall over P pairs.

    Attributes:
        recall: success rate over the evaluated pairs, all pooled (pair average).
        scene_recall: mean over scenes of the per-scene success rate (= recall without scenes).
        per_scene: {scene label: success rate} in order of first appearance ({} without scenes).
        success: (P,) bool, the pair meets the criterion (False for pairs not evaluated).
        evaluated: (P,) bool, the pair counts (3DMatch: |i - j| > 1).
        rre: (P,) float64 rotation error in degrees; rte: (P,) float64 translation error.
        rmse_sq: (P,) float64 gt.info error (squared RMSE) for the 3DMatch criterion, else None.
    """

    recall: float
    scene_recall: float
    per_scene: dict
    success: np.ndarray
    evaluated: np.ndarray
    rre: np.ndarray
    rte: np.ndarray
    rmse_sq: np.ndarray | None = None

    @property
    def successful_rre(self) -> float:
        """Mean RRE (degrees) over the successful pairs, the KITTI convention; NaN if none."""
        return float(np.mean(self.rre[self.success])) if self.success.any() else float("nan")

    @property
    def successful_rte(self) -> float:
        """Mean RTE over the successful pairs, the KITTI convention; NaN if none."""
        return float(np.mean(self.rte[self.success])) if self.success.any() else float("nan")


def _summary(success: np.ndarray, evaluated: np.ndarray, scenes):
    """(pair average, scene average, per-scene rates) of ``success`` over ``evaluated`` pairs."""
    if not evaluated.any():
        raise ValueError("no pair to evaluate (empty input, or every pair is consecutive |i - j| <= 1)")
    pair = float(np.mean(success[evaluated]))
    if scenes is None:
        return pair, pair, {}
    labels = np.asarray(scenes)
    if labels.shape != success.shape:
        raise ValueError(f"scenes must hold one label per pair ({len(success)}), got shape {labels.shape}")
    per_scene = {}
    for label in dict.fromkeys(labels.tolist()):
        mask = (labels == label) & evaluated
        if mask.any():  # a scene with only consecutive pairs has no rate, and is not averaged
            per_scene[label] = float(np.mean(success[mask]))
    return pair, float(np.mean(list(per_scene.values()))), per_scene


def _evaluated(pairs, count: int) -> np.ndarray:
    if pairs is None:
        return np.ones(count, bool)
    ij = np.asarray(pairs)
    if ij.shape != (count, 2) or not np.issubdtype(ij.dtype, np.integer):
        raise ValueError(f"pairs must be ({count}, 2) integer fragment indices (i, j), got {ij.shape} {ij.dtype}")
    return np.abs(ij[:, 0] - ij[:, 1]) > 1


def _pose_batches(T_est, T_gt):
    T_est = _array(T_est, (4, 4), "T_est")
    T_gt = _array(T_gt, (4, 4), "T_gt", finite=True)
    if T_est.ndim != 3:
        raise ValueError(f"T_est must be a (P, 4, 4) batch of poses, got shape {T_est.shape}")
    _same_batch(T_est, T_gt, "T_est and T_gt")
    return T_est, T_gt


def _quaternion_wxyz(R: np.ndarray) -> np.ndarray:
    """(..., 4) unit quaternions (w, x, y, z), w >= 0, of (..., 3, 3) rotations (Shepperd's
    method: divide by the largest of the four candidate components, so no step loses accuracy)."""
    (m00, m01, m02), (m10, m11, m12), (m20, m21, m22) = (np.moveaxis(R[..., k, :], -1, 0) for k in range(3))
    tr = m00 + m11 + m22
    # Row c is 4 * q_c * q for pivot c = w, x, y, z; any row normalises to +-q.
    candidates = np.stack(
        [
            np.stack([1 + tr, m21 - m12, m02 - m20, m10 - m01], -1),
            np.stack([m21 - m12, 1 + 2 * m00 - tr, m01 + m10, m02 + m20], -1),
            np.stack([m02 - m20, m01 + m10, 1 + 2 * m11 - tr, m12 + m21], -1),
            np.stack([m10 - m01, m02 + m20, m12 + m21, 1 + 2 * m22 - tr], -1),
        ],
        axis=-2,
    )
    pivot = np.argmax(np.diagonal(candidates, axis1=-2, axis2=-1), axis=-1)  # largest 4 q_c^2
    q = np.take_along_axis(candidates, pivot[..., None, None], axis=-2)[..., 0, :]
    q = q / np.linalg.norm(q, axis=-1, keepdims=True)
    return np.where(q[..., :1] < 0, -q, q)


def registration_rmse_sq(T_est, T_gt, info):
    """The 3DMatch error of an estimate: approximately the mean squared displacement of the
    pair's points under ``dT = T_gt^-1 @ T_est`` (the squared RMSE).

    With xi = (t, q_xyz) of dT (the unit quaternion's vector part, real part >= 0), the error is
    ``xi^T Sigma xi / Sigma[0, 0]``: Sigma (from ``gt.info``) is the sum over the source points
    p of J^T J with J = [I, -2 [p]_x], the linearised displacement t + 2 q_xyz x p of p under dT,
    and Sigma[0, 0] is the number of points.

    Args:
        T_est, T_gt: (..., 4, 4) ``T_target_source`` (gt.log pair (i, j): ``T_i_j``).
        info: (..., 6, 6) information matrices, one per pair.

    Returns:
        float for one pair, else (...,) float64 (squared distance; NaN for NaN estimates).
    """
    T_est = _array(T_est, (4, 4), "T_est")
    T_gt = _array(T_gt, (4, 4), "T_gt", finite=True)
    info = _array(info, (6, 6), "info", finite=True)
    # The general inverse, as the benchmark's evaluation takes it: gt.log matrices are orthonormal
    # only to ~7e-4, so transforms.invert (the transpose) would shift the error.
    dT = np.linalg.inv(T_gt) @ T_est
    xi = np.concatenate([dT[..., :3, 3], _quaternion_wxyz(dT[..., :3, :3])[..., 1:]], axis=-1)
    return _scalar_or_array(np.einsum("...i,...ij,...j->...", xi, info, xi) / info[..., 0, 0])


def registration_recall_3dmatch(T_est, T_gt, info, pairs=None, scenes=None, rmse_threshold: float = 0.2) -> RecallResult:
    """3DMatch / 3DLoMatch registration recall: success when ``registration_rmse_sq <= rmse_threshold**2``.

    Args:
        T_est, T_gt: (P, 4, 4) estimated and ground-truth ``T_target_source``.
        info: (P, 6, 6) gt.info matrices of the same pairs.
        pairs: optional (P, 2) integer fragment indices (i, j); only pairs with |i - j| > 1
            are evaluated (the benchmark's rule). None evaluates every pair.
        scenes: optional (P,) scene labels, for the scene average and ``per_scene``.
        rmse_threshold: 0.2 m on the benchmark.
    """
    T_est, T_gt = _pose_batches(T_est, T_gt)
    info = _array(info, (6, 6), "info", finite=True)
    if info.shape[:-2] != T_gt.shape[:-2]:
        raise ValueError(f"info must be ({len(T_gt)}, 6, 6), one per pair, got {info.shape}")
    rmse_sq = registration_rmse_sq(T_est, T_gt, info)
    rre, rte = transformation_errors(T_est, T_gt)
    evaluated = _evaluated(pairs, len(T_gt))
    success = evaluated & (rmse_sq <= rmse_threshold**2)  # NaN compares False: a failure
    pair, scene, per_scene = _summary(success, evaluated, scenes)
    return RecallResult(pair, scene, per_scene, success, evaluated, rre, rte, rmse_sq)


def registration_recall_rre_rte(
    T_est, T_gt, pairs=None, scenes=None, rre_threshold: float = 15.0, rte_threshold: float = 0.3
) -> RecallResult:
    """Registration recall by pose error: success when RRE < ``rre_threshold`` degrees and
    RTE < ``rte_threshold`` (15 deg / 0.3 m, the variant some 3DMatch papers report).
    Arguments as :func:`registration_recall_3dmatch`, without ``info``."""
    T_est, T_gt = _pose_batches(T_est, T_gt)
    rre, rte = transformation_errors(T_est, T_gt)
    evaluated = _evaluated(pairs, len(T_gt))
    success = evaluated & (rre < rre_threshold) & (rte < rte_threshold)
    pair, scene, per_scene = _summary(success, evaluated, scenes)
    return RecallResult(pair, scene, per_scene, success, evaluated, rre, rte)


def kitti_recall(T_est, T_gt, rre_threshold: float = 5.0, rte_threshold: float = 2.0) -> RecallResult:
    """KITTI odometry recall: success when RRE < 5 deg and RTE < 2 m; the reported RRE and RTE
    are ``successful_rre`` / ``successful_rte`` of the result (means over successful pairs).

    Args:
        T_est, T_gt: (P, 4, 4) ``T_target_source`` of the scan pairs, metres.
    """
    return registration_recall_rre_rte(T_est, T_gt, rre_threshold=rre_threshold, rte_threshold=rte_threshold)


# ---------------------------------------------------------------------------------- MVP-RG


class MVPLosses(NamedTuple):
    L_R: float  # mean RRE over all pairs, degrees
    L_t: float  # mean |t_est - t_gt| over all pairs
    L_RMSE: float  # mean over pairs of the mean over source points of |T_est x - T_gt x|


def mvp_losses(T_est, T_gt, source_points: np.ndarray | Sequence[np.ndarray]) -> MVPLosses:
    """The MVP-RG errors over P pairs (all pairs count; NaN estimates make the means NaN).

    Args:
        T_est, T_gt: (P, 4, 4) ``T_target_source``.
        source_points: the source clouds in their own frame, a (P, N, 3) array or a sequence of
            P (N_p, 3) arrays.

    Returns:
        ``MVPLosses(L_R, L_t, L_RMSE)``; L_RMSE is a mean distance, not a root mean square.
    """
    T_est, T_gt = _pose_batches(T_est, T_gt)
    rre, rte = transformation_errors(T_est, T_gt)
    if len(source_points) != len(T_gt):
        raise ValueError(f"source_points must hold one cloud per pair ({len(T_gt)}), got {len(source_points)}")
    # |T_est x - T_gt x| = |(R_est - R_gt) x + (t_est - t_gt)|: one matrix per pair (inline, not
    # transforms.apply, which refuses a NaN matrix: here a NaN estimate makes the means NaN).
    dR = T_est[:, :3, :3] - T_gt[:, :3, :3]
    dt = T_est[:, :3, 3] - T_gt[:, :3, 3]
    distances = []
    for k, cloud in enumerate(source_points):
        x = _array(cloud, (3,), f"source_points[{k}]", finite=True).reshape(-1, 3)
        if len(x) == 0:
            raise ValueError(f"source_points[{k}] is empty")
        distances.append(np.mean(np.linalg.norm(x @ dR[k].T + dt[k], axis=1)))
    return MVPLosses(float(np.mean(rre)), float(np.mean(rte)), float(np.mean(distances)))
