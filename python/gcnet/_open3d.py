"""Open3D glue shared by the modules that hand work to Open3D (its RANSAC, the peer baseline).

Each function takes the imported ``open3d`` module, so importing this file imports nothing.
"""

from __future__ import annotations

import contextlib
import os
import sys

import numpy as np

__all__ = ["cloud", "limit_threads", "messages_to_stderr", "seed"]


@contextlib.contextmanager
def messages_to_stderr():
    """Open3D's logger writes its warnings to the process's stdout (file descriptor 1), where
    they would land inside a command's table or JSON; for the duration, descriptor 1 is stderr.
    Usable as a decorator."""
    sys.stdout.flush()
    saved = os.dup(1)
    try:
        os.dup2(2, 1)
        yield
    finally:
        sys.stdout.flush()
        os.dup2(saved, 1)
        os.close(saved)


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
