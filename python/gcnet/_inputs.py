"""The front door's canonical form: whatever a user hands register() becomes one (N, 3) float64
C-contiguous numpy array.

Why one form: the pipeline's arithmetic differs with the dtype it is given (a float32 cloud and
the same values as float64 voxelise and describe through different conversions), so a .pcd read
as float32 and a .ply read as float64 of the same points gave different poses. Every float32
value is exactly a float64, so converting everything to float64 here loses nothing and makes
the answer depend on the points alone, never on the file format or container they came in.
"""

from __future__ import annotations

import logging
import os

import numpy as np

from ._validation import as_finite_points


def drop_nonfinite(points: np.ndarray) -> tuple[np.ndarray, int]:
    """(the rows of the (N, 3) ``points`` whose coordinates are all finite, how many were dropped).

    Files keep invalid points as NaN: an organised PCD (what depth cameras write) has one per
    pixel without a return. Open3D's reader drops them; so do gcnet's doors for files."""
    keep = np.isfinite(points).all(axis=1)
    dropped = int(len(points) - keep.sum())
    return (points[keep] if dropped else points), dropped


def read_cloud(path, name: str) -> np.ndarray:
    """The points of the file ``path`` as register() takes them (any numeric type, converted
    exactly by :func:`gcnet.io.read_points`), rows with NaN or infinite coordinates dropped with
    a warning that says how many."""
    from .io import read_points

    points, dropped = drop_nonfinite(read_points(path))
    if dropped:
        logging.getLogger("gcnet").warning("%s: dropped %d of %d points with NaN or infinite coordinates (the %s)",
                                           path, dropped, dropped + len(points), name)
    return points


def open3d_points(value) -> np.ndarray:
    """The positions of a legacy ``open3d.geometry.PointCloud`` or a tensor
    ``open3d.t.geometry.PointCloud`` (whose ``.point.positions`` is an o3c.Tensor)."""
    point = getattr(value, "point", None)
    if point is not None and not isinstance(value, np.ndarray):
        positions = point["positions"] if "positions" in point else None
        if positions is None:
            raise ValueError("the Open3D tensor point cloud has no 'positions' attribute")
        return np.asarray(positions.cpu().numpy() if hasattr(positions, "cpu") else positions.numpy())
    return np.asarray(value.points)


def as_cloud(value, name: str) -> np.ndarray:
    """(N, 3) float64 C-contiguous points from an array, a nested list / tuple of numbers, an
    Open3D PointCloud (legacy or tensor), a torch tensor (any device, gradients dropped) or a
    path (any format :func:`gcnet.io.read_points` reads). Coordinates are real numbers,
    converted exactly (:func:`gcnet._validation.as_real_array`): float16 / float32 / float64
    and integers of any width are taken, an integer beyond 2**53 in magnitude is refused
    (ValueError), bool, complex, object, string and structured dtypes too (TypeError). An
    array's NaN / inf are refused; a file's points with NaN or inf coordinates are dropped (a
    warning says how many)."""
    if isinstance(value, (str, os.PathLike)):
        value = read_cloud(value, name)
    elif not isinstance(value, np.ndarray) and (hasattr(value, "points") or hasattr(value, "point")):
        value = open3d_points(value)
    return np.ascontiguousarray(as_finite_points(value, name), dtype=np.float64)
