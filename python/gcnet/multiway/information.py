"""An edge's information matrix, from its inlier correspondences (numpy + gcnet's kNN).

For a correspondence at point p = (x, y, z), a small motion (omega, v) moves it by
``omega x p + v = G (omega, v)`` with ``G = [[0, z, -y, 1, 0, 0], [-z, 0, x, 0, 1, 0],
[y, -x, 0, 0, 0, 1]]``, so the sum of ``G^T G`` over the inliers is the Gauss-Newton information
of the alignment (the formula of Open3D's ``get_information_matrix_from_point_clouds``, written
here in numpy). The points are taken in the frame in which the optimiser perturbs the edge
(:func:`gcnet.multiway.pose_graph.information_frame`).

Scale: the sum is divided by the inlier count and by ``sigma**2`` (sigma: the edge's inlier
distance), then multiplied by the edge's score. A right edge whose pose is off by about sigma
then has a whitened error of about 1, which is what the robust kernel's scale assumes; a
thousand correlated inliers do not make one edge a thousand times surer, and a less certain
edge (lower score) weighs less.
"""

from __future__ import annotations

import numpy as np

from ..geometry import grid_subsample, knn
from ..transforms import apply

__all__ = ["information_matrix", "inlier_points"]

MIN_INLIERS = 10


def inlier_points(source, target, T_target_source, inlier_threshold: float, voxel_size: float | None = None):
    """The source points (in the source's frame) and their images (in the target's frame) whose
    nearest target point lies within ``inlier_threshold`` after ``T_target_source``.

    Args:
        source: (N, 3) float array, source frame; target: (M, 3), target frame.
        T_target_source: (4, 4) float64.
        inlier_threshold: distance in the clouds' unit.
        voxel_size: both clouds are grid-subsampled at this size first (speed); None: not.

    Returns:
        ``(points_source (K, 3) float64, points_target_frame (K, 3) float64)``.
    """
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if voxel_size:
        source = grid_subsample(source, voxel_size).points
        target = grid_subsample(target, voxel_size).points
    if not len(source) or not len(target):
        return np.empty((0, 3)), np.empty((0, 3))
    moved = apply(T_target_source, source)
    _, distances = knn(moved, target, 1)
    keep = distances[:, 0] <= inlier_threshold
    return source[keep], moved[keep]


def information_matrix(points, sigma: float, weight: float = 1.0) -> np.ndarray:
    """(6, 6) float64 information of an alignment over ``points`` (K, 3) (see the module):
    ``weight * sum(G^T G) / (K * sigma**2)``, in (rotation, translation) order. Fewer than
    ``MIN_INLIERS`` points give a ValueError naming ``points`` (no such edge is a constraint)."""
    points = np.asarray(points, dtype=np.float64)
    if points.ndim != 2 or points.shape[1] != 3:
        raise ValueError(f"points must be a (K, 3) array, got shape {points.shape}")
    if len(points) < MIN_INLIERS:
        raise ValueError(f"points: {len(points)} inlier correspondences, fewer than {MIN_INLIERS}: "
                         "too few for an information matrix")
    if not sigma > 0:
        raise ValueError(f"sigma must be positive, got {sigma}")
    x, y, z = points.T
    zero, one = np.zeros_like(x), np.ones_like(x)
    G = np.stack([np.stack([zero, z, -y, one, zero, zero], axis=1),
                  np.stack([-z, zero, x, zero, one, zero], axis=1),
                  np.stack([y, -x, zero, zero, zero, one], axis=1)], axis=1)  # (K, 3, 6)
    information = np.einsum("kri,krj->ij", G, G)
    return float(weight) * information / (len(points) * sigma ** 2)
