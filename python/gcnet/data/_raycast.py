"""Closest-hit ray casting against a triangle mesh: a validated wrapper over the native caster
(csrc/gcnet/raycast), which replaces Open3D's ``RaycastingScene`` for the synthetic scans.

The mesh is held in float64; the hierarchy is built once, when the scene is made. A ray through
an edge or vertex shared by two triangles hits one of them (the test is watertight), both faces
of a triangle are hit, zero-area triangles never are, and only hits at t > 0 count. Results do
not depend on the thread count; equal distances go to the lowest triangle index.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from .. import _native
from .._validation import FLOAT_DTYPES, thread_count


class RayHits(NamedTuple):
    t_hit: np.ndarray  # (N,) float64: hit distance in units of the ray direction's length; +inf on a miss
    triangle: np.ndarray  # (N,) int64: index of the hit triangle; -1 on a miss
    normal: np.ndarray  # (N, 3) float64: unit normal (v1 - v0) x (v2 - v0) of the hit triangle; 0 on a miss


class RaycastScene:
    """A triangle mesh ready for ray casting.

    Args:
        vertices: (V, 3) float32 or float64, finite, in the world frame.
        triangles: (F, 3) integer indices into ``vertices``, F >= 1. Winding only orients the
            returned normals.
    """

    def __init__(self, vertices, triangles):
        vertices = _float_rows(vertices, 3, "vertices")
        triangles = np.asarray(triangles)
        if triangles.ndim != 2 or triangles.shape[1] != 3:
            raise ValueError(f"triangles must have shape (F, 3), got {triangles.shape}")
        if not np.issubdtype(triangles.dtype, np.integer):
            raise TypeError(f"triangles must hold integers, got dtype {triangles.dtype}")
        if len(triangles) == 0:
            raise ValueError("triangles must not be empty")
        # Finite vertices and indices in range are checked natively (the errors name the row).
        self._scene = _native.RaycastScene(np.ascontiguousarray(vertices, dtype=np.float64),
                                           np.ascontiguousarray(triangles, dtype=np.int64))

    @property
    def num_triangles(self) -> int:
        return self._scene.num_triangles

    def cast(self, rays, num_threads=None) -> RayHits:
        """The closest hit of every ray.

        Args:
            rays: (N, 6) float32 or float64 rows (origin x, y, z, direction x, y, z), finite, with
                non-zero directions; C-contiguous rows are read in place.
            num_threads: OpenMP threads; None uses :func:`gcnet.set_num_threads`'s default.
        """
        rays = np.ascontiguousarray(_float_rows(rays, 6, "rays"))
        return RayHits(*self._scene.cast(rays, thread_count(num_threads)))


def _float_rows(value, columns: int, name: str) -> np.ndarray:
    array = np.asarray(value)
    if array.dtype not in FLOAT_DTYPES:
        raise TypeError(f"{name} must be a float32 or float64 array, got dtype {array.dtype}")
    if array.ndim != 2 or array.shape[1] != columns:
        raise ValueError(f"{name} must have shape (N, {columns}), got {array.shape}")
    return array
