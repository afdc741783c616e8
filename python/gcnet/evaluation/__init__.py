"""Benchmark evaluation: the metrics of the 3DMatch / 3DLoMatch, KITTI and MVP-RG protocols (:mod:`gcnet.evaluation.metrics`).

The metrics are plain numpy and re-exported here; nothing heavier is imported.
"""

from __future__ import annotations

from .metrics import (
    MVPLosses,
    RecallResult,
    feature_matching_recall,
    inlier_ratio,
    kitti_recall,
    mvp_losses,
    registration_recall_3dmatch,
    registration_recall_rre_rte,
    registration_rmse_sq,
    relative_rotation_error,
    relative_translation_error,
    transformation_errors,
)

__all__ = [
    "MVPLosses",
    "RecallResult",
    "feature_matching_recall",
    "inlier_ratio",
    "kitti_recall",
    "mvp_losses",
    "registration_recall_3dmatch",
    "registration_recall_rre_rte",
    "registration_rmse_sq",
    "relative_rotation_error",
    "relative_translation_error",
    "transformation_errors",
]
