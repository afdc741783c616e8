"""RegistrationResult: what every registration method returns."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


def _finite_or_none(value):
    """JSON has no inf / NaN: they become None (also inside the verification evidence)."""
    if isinstance(value, dict):
        return {k: _finite_or_none(v) for k, v in value.items()}
    if isinstance(value, float) and not np.isfinite(value):
        return None
    return value


@dataclass
class RegistrationResult:
    """The outcome of registering a source cloud onto a target cloud.

    Attributes:
        transformation: (4, 4) float64 ``T_target_source``: ``p_target = R @ p_source + t``.
        fitness: fraction of source points (after the method's subsampling) that land within
            the inlier threshold of a target point under ``transformation``.
        inlier_rmse: RMS distance of those inlier points, in the clouds' unit.
        correspondences: (M, 2) int64 putative correspondences (source index, target index)
            into the clouds the method matched (see ``info`` for which ones).
        inlier_mask: (M,) bool, the correspondences consistent with ``transformation``.
        num_iterations: RANSAC (or other solver) iterations run.
        converged: True only when the pose passed verification (``score >= min_score``, see
            :mod:`gcnet.verification`); False when there is no pose or it cannot be trusted,
            with the reason in ``info["reason"]``. The transformation is then not to be used.
        score: the verification score in [0, 1], calibrated: of results with score s, about a
            fraction s are correct. None when the method's result was not verified.
        timings: seconds per stage, e.g. {"normals": 0.01, "fpfh": 0.05, ...}.
        info: method-specific extras (voxel size used, number of points, ...).
    """

    transformation: np.ndarray
    fitness: float = 0.0
    inlier_rmse: float = float("inf")
    correspondences: np.ndarray = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    inlier_mask: np.ndarray = field(default_factory=lambda: np.zeros(0, bool))
    num_iterations: int = 0
    converged: bool = False
    score: float | None = None
    timings: dict[str, float] = field(default_factory=dict)
    info: dict = field(default_factory=dict)

    def __post_init__(self):
        self.transformation = np.asarray(self.transformation, dtype=np.float64)
        if self.transformation.shape != (4, 4):
            raise ValueError(f"transformation must be 4x4, got {self.transformation.shape}")

    @property
    def T_target_source(self) -> np.ndarray:
        """``transformation`` by the name that says its frames (the name the CLI's JSON and
        pose files use)."""
        return self.transformation

    @property
    def num_correspondences(self) -> int:
        return int(len(self.correspondences))

    @property
    def num_inliers(self) -> int:
        return int(np.count_nonzero(self.inlier_mask))

    def to_dict(self) -> dict:
        """A JSON-ready summary whose keys are this object's attribute names: T_target_source
        (nested lists), converged, score, fitness, inlier_rmse, num_correspondences, num_inliers,
        num_iterations, timings, and the scalar / string / list entries of ``info`` (arrays such
        as the correspondence points are left out)."""
        return {
            "T_target_source": self.transformation.tolist(),
            "converged": bool(self.converged),
            "score": None if self.score is None else float(self.score),
            "fitness": float(self.fitness),
            "inlier_rmse": float(self.inlier_rmse),
            "num_correspondences": self.num_correspondences,
            "num_inliers": self.num_inliers,
            "num_iterations": int(self.num_iterations),
            "timings": {k: float(v) for k, v in self.timings.items()},
            "info": {k: _finite_or_none(v) for k, v in self.info.items()
                     if isinstance(v, (int, float, str, list, bool)) or (k == "verification" and isinstance(v, dict))},
        }

    @property
    def rotation(self) -> np.ndarray:
        return self.transformation[:3, :3]

    @property
    def translation(self) -> np.ndarray:
        return self.transformation[:3, 3]

    def __repr__(self) -> str:
        t = self.translation
        angle = np.degrees(np.arccos(np.clip((np.trace(self.rotation) - 1) / 2, -1, 1)))
        stages = ", ".join(f"{k} {1000 * v:.0f} ms" for k, v in self.timings.items())
        return (
            f"RegistrationResult(converged={self.converged}"
            + (f", score {self.score:.2f}" if self.score is not None else "")
            + f", rotation {angle:.2f} deg, "
            f"translation [{t[0]:.3f}, {t[1]:.3f}, {t[2]:.3f}], fitness {self.fitness:.3f}, "
            f"inlier_rmse {self.inlier_rmse:.4f}, {len(self.correspondences)} correspondences "
            f"({self.num_inliers} inliers), {self.num_iterations} iterations"
            + (f"; {stages}" if stages else "")
            + ")"
        )
