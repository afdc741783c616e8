"""Overlap of a scan pair: the fraction of source points that have a target point nearby."""

from __future__ import annotations

import numpy as np

from .._validation import as_points, positive_float
from ..geometry import radius_neighbors
from ..transforms import apply, as_transform


def measure_overlap(source, target, T_target_source, radius: float) -> float:
    """Fraction of source points within ``radius`` of a target point after applying the pose.

    This is the benchmarks' overlap (3DMatch computes it at 3.75 cm on 2.5 cm fragments): it is
    asymmetric, counting source points only, and the distance is inclusive (``<= radius``).

    Args:
        source: (N, 3) float32/float64, source frame.
        target: (M, 3) float32/float64, target frame.
        T_target_source: 4x4 rigid transform mapping source into target
            (``p_target = R @ p_source + t``).
        radius: distance threshold in the points' unit, > 0.

    Returns:
        The overlap in [0, 1] as a Python float.
    """
    src = as_points(source, "source")
    tgt = as_points(target, "target")
    T = as_transform(T_target_source, "T_target_source")
    r = positive_float(radius, "radius")
    if len(src) == 0:
        raise ValueError("source must hold at least one point to measure an overlap")
    if len(tgt) == 0:
        raise ValueError("target must hold at least one point to measure an overlap")
    # A radius search with one neighbour answers "is there a target point within r" exactly as
    # knn(k=1) with distance <= r does, but its cost does not grow with the distance to the
    # target: knn took ~7 s for 40k queries 10 m off a 40k-point cloud (a pair at identity).
    nearest = radius_neighbors(apply(T, src), tgt, r, max_neighbors=1)
    return float(np.mean(nearest[:, 0] < len(tgt)))
