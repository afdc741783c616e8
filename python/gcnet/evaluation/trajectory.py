"""Trajectory errors of a multiway registration against exact poses (numpy only).

Poses are (n, 4, 4) float64 ``T_0_i`` (scan i's points into scan 0's frame). There is no
alignment: scan 0 fixes the frame of both trajectories, which is what a user of the result
gets. Scan 0 is exact by construction in both, so every per-scan figure is over scans 1..n-1;
a scan the method did not place (its estimated pose NaN) counts as not placed and is left out
of the error averages, never as an error of zero.

* ATE: the RMSE of the translation errors ``|t_est_i - t_gt_i|`` over the placed scans, and the
  rotation errors' RMSE (degrees) beside it;
* RPE: the same errors for the relative poses between consecutive scans, ``T_i_{i+1}``, over the
  pairs whose scans were both placed;
* placed within: the share of scans 1..n-1 placed and within the kind's rule (``RULES``: indoor
  15 deg / 0.3 m, street 5 deg / 2 m).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from ..transforms import invert, relative_rotation_error, relative_translation_error

__all__ = ["RULES", "TrajectoryErrors", "trajectory_errors", "pose_errors"]

# kind -> (max rotation error degrees, max translation error metres) for a scan to count as placed right
RULES = {"indoor": (15.0, 0.3), "street": (5.0, 2.0)}


@dataclass
class TrajectoryErrors:
    """Trajectory errors (see the module); lengths in the poses' unit, angles in degrees."""

    scans: int  # n, scan 0 included
    placed: int  # scans 1..n-1 with a finite estimated pose
    within: int  # of those, within the rule
    ate_translation: float  # RMSE over placed scans 1..n-1 (NaN if none)
    ate_rotation: float
    rpe_translation: float  # RMSE over consecutive pairs both placed (NaN if none)
    rpe_rotation: float
    max_translation: float
    rule: tuple

    @property
    def share_placed(self) -> float:
        return self.placed / max(1, self.scans - 1)

    @property
    def share_within(self) -> float:
        return self.within / max(1, self.scans - 1)

    def to_dict(self) -> dict:
        return {**asdict(self), "rule": list(self.rule), "share_placed": self.share_placed,
                "share_within": self.share_within}


def _poses(value, name: str) -> np.ndarray:
    poses = np.asarray(value, dtype=np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or len(poses) < 2:
        raise ValueError(f"{name} must be an (n, 4, 4) array of poses with n >= 2, got shape {poses.shape}")
    return poses


def pose_errors(estimated, ground_truth) -> tuple[np.ndarray, np.ndarray]:
    """Per-pose (rotation error degrees (n,), translation error (n,)); NaN where the estimate is NaN."""
    est, gt = _poses(estimated, "estimated"), _poses(ground_truth, "ground_truth")
    if est.shape != gt.shape:
        raise ValueError(f"estimated {est.shape} and ground_truth {gt.shape} must hold as many poses")
    return (np.asarray(relative_rotation_error(est[:, :3, :3], gt[:, :3, :3]), dtype=float),
            np.asarray(relative_translation_error(est[:, :3, 3], gt[:, :3, 3]), dtype=float))


def _rmse(values: np.ndarray) -> float:
    return float(np.sqrt(np.mean(values ** 2))) if len(values) else float("nan")


def trajectory_errors(estimated, ground_truth, rule="indoor") -> TrajectoryErrors:
    """ATE, RPE and the share placed within ``rule`` of an estimated trajectory.

    Args:
        estimated: (n, 4, 4) float64 ``T_0_i``; a not-placed scan's pose is NaN.
        ground_truth: (n, 4, 4) float64 exact ``T_0_i``.
        rule: "indoor", "street" or (max rotation degrees, max translation).
    """
    limits = RULES[rule] if isinstance(rule, str) and rule in RULES else rule
    try:
        max_rot, max_trans = (float(v) for v in limits)
    except (TypeError, ValueError):
        raise ValueError(f"rule must be one of {', '.join(RULES)} or (degrees, distance), got {rule!r}") from None
    est, gt = _poses(estimated, "estimated"), _poses(ground_truth, "ground_truth")
    rot, trans = pose_errors(est, gt)
    placed = np.isfinite(est).all(axis=(1, 2))
    later = np.arange(len(est)) >= 1
    use = placed & later
    within = use & (rot <= max_rot) & (trans <= max_trans)
    rel_rot, rel_trans = [], []
    for i in range(len(est) - 1):
        if placed[i] and placed[i + 1]:
            r, t = pose_errors(np.stack([np.eye(4), invert(est[i]) @ est[i + 1]]),
                               np.stack([np.eye(4), invert(gt[i]) @ gt[i + 1]]))
            rel_rot.append(r[1])
            rel_trans.append(t[1])
    return TrajectoryErrors(
        scans=len(est), placed=int(use.sum()), within=int(within.sum()),
        ate_translation=_rmse(trans[use]), ate_rotation=_rmse(rot[use]),
        rpe_translation=_rmse(np.array(rel_trans)), rpe_rotation=_rmse(np.array(rel_rot)),
        max_translation=float(trans[use].max()) if use.any() else float("nan"), rule=(max_rot, max_trans))
