"""Turn whatever a user hands register() into an (N, 3) float64 numpy array."""

from __future__ import annotations

import os

import numpy as np

from ._validation import as_points


def as_cloud(value, name: str) -> np.ndarray:
    """Accepts an (N, 3) array, an Open3D PointCloud (legacy or tensor), a torch tensor or a path."""
    if isinstance(value, (str, os.PathLike)):
        from .io import read_points

        value = read_points(value)
    elif hasattr(value, "points") and not isinstance(value, np.ndarray):
        points = value.points
        if hasattr(value, "point") and hasattr(value.point, "positions"):  # open3d.t.geometry.PointCloud
            points = value.point.positions.numpy()
        value = np.asarray(points)
    points = as_points(value, name)
    if not np.isfinite(points).all():
        raise ValueError(f"{name} contains NaN or infinite coordinates")
    return points
