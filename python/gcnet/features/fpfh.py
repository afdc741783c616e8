"""Fast Point Feature Histograms at several radii, computed natively."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from .. import _native
from .._validation import as_array, as_normals, as_points, count_limit, radius, thread_count


def fpfh(
    points,
    normals,
    radii: Sequence[float] | float,
    keypoints=None,
    max_neighbors: int | None = None,
    *,
    num_threads=None,
) -> list[np.ndarray]:
    """33-bin FPFH descriptors (Rusu et al. 2009, as Open3D defines them) at each radius.

    One neighbour search at the largest radius serves all radii. With ``keypoints`` only those
    points get descriptors, still computed from neighbours in the whole cloud.

    Args:
        points: (N, 3) float32/float64, one cloud.
        normals: (N, 3) unit normals (e.g. from :func:`gcnet.geometry.estimate_normals`).
        radii: one radius or a sequence of radii, each > 0 (and at most 1e12), in the points' unit.
        keypoints: optional (K,) integer indices of the points to describe (default: all).
        max_neighbors: keep only the nearest ``max_neighbors`` (the point itself included)
            within each radius, like Open3D's ``KDTreeSearchParamHybrid``; None (or a cap at
            least the cloud's size) keeps all.

    Returns:
        One float32 (K, 33) array per radius, in the order of ``radii``.
    """
    pts = as_points(points)
    nrm = as_normals(normals, len(pts))
    radii = as_array(radii) if hasattr(radii, "detach") else radii
    single = np.ndim(radii) == 0
    radius_list = [radius(r, "radii") for r in ([radii] if single else list(radii))]
    if not radius_list:
        raise ValueError("radii must hold at least one radius")
    keys = [] if keypoints is None else as_array(keypoints)
    if keypoints is not None:
        if keys.ndim != 1 or (keys.size and not np.issubdtype(keys.dtype, np.integer)):
            raise TypeError("keypoints must be a 1-D array of integer indices")
        if keys.size and (keys.min() < 0 or keys.max() >= len(pts)):
            raise ValueError(f"keypoints must index the cloud (0 <= index < {len(pts)})")
        keys = keys.astype(np.int64).tolist()
    limit = 0 if max_neighbors is None else count_limit(max_neighbors, "max_neighbors", len(pts))
    if keypoints is not None and len(keys) == 0:  # the native call reads [] as "all points"
        return [np.zeros((0, 33), np.float32) for _ in radius_list]
    return list(_native.fpfh(pts, nrm, keys, radius_list, limit, thread_count(num_threads)))
