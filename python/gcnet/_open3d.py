"""Open3D glue shared by the modules that hand work to Open3D (its RANSAC, the peer baseline).

Each function takes the imported ``open3d`` module, so importing this file imports nothing.
"""

from __future__ import annotations

import numpy as np

__all__ = ["cloud", "limit_threads", "seed"]


def cloud(o3d, points: np.ndarray):
    """An Open3D PointCloud of (N, 3) points (as float64)."""
    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64))
    return pcd


def limit_threads(o3d, num_threads) -> None:
    """Cap Open3D's threads (process-wide; Open3D's TBB ignores OMP_NUM_THREADS); None: leave it."""
    if num_threads is not None and hasattr(o3d.utility, "set_max_threads"):
        o3d.utility.set_max_threads(int(num_threads))


def seed(o3d, value: int) -> None:
    """Seed Open3D's process-wide generator (its RANSAC draws), where this Open3D has one."""
    if hasattr(o3d.utility, "random"):
        o3d.utility.random.seed(int(value) & 0x7FFFFFFF)
