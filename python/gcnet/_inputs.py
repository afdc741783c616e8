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


def refuse_integer_npy(path, name: str) -> None:
    """An integer .npy is refused as an integer array is (gcnet.io would read it as float64:
    integer coordinates are almost always a unit or quantisation mistake the user should see).
    A file that is no readable .npy is left to gcnet.io to report."""
    if not str(path).lower().endswith(".npy"):
        return
    try:
        dtype = np.load(path, mmap_mode="r", allow_pickle=False).dtype
    except Exception:  # noqa: BLE001 - io.read_points says what is wrong with the file
        return
    if dtype.kind in "biu":
        raise ValueError(f"{path}: the {name} holds {dtype.name} coordinates; gcnet registers float32 or float64 "
                         f"points only, as register() refuses integer arrays: save them as floats "
                         f"(np.save(path, points.astype(np.float64))), in a unit you know")


def drop_nonfinite(points: np.ndarray) -> tuple[np.ndarray, int]:
    """(the rows of the (N, 3) ``points`` whose coordinates are all finite, how many were dropped).

    Files keep invalid points as NaN: an organised PCD (what depth cameras write) has one per
    pixel without a return. Open3D's reader drops them; so do gcnet's doors for files."""
    keep = np.isfinite(points).all(axis=1)
    dropped = int(len(points) - keep.sum())
    return (points[keep] if dropped else points), dropped


def read_cloud(path, name: str) -> np.ndarray:
    """The points of the file ``path`` as register() takes them: integer .npy refused, rows with
    NaN or infinite coordinates dropped with a warning that says how many."""
    from .io import read_points

    refuse_integer_npy(path, name)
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
    """(N, 3) float64 C-contiguous points from an array (float32 / float64), an Open3D
    PointCloud (legacy or tensor), a torch tensor (any device, gradients dropped) or a path
    (any format :func:`gcnet.io.read_points` reads). NaN / inf, integer arrays and integer
    .npy files are refused; a file's points with NaN or inf coordinates are dropped (a warning
    says how many), an array's are refused."""
    if isinstance(value, (str, os.PathLike)):
        value = read_cloud(value, name)
    elif not isinstance(value, np.ndarray) and (hasattr(value, "points") or hasattr(value, "point")):
        value = open3d_points(value)
    return np.ascontiguousarray(as_finite_points(value, name), dtype=np.float64)
