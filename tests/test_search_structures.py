"""The two search structures behind the neighbour kernels, each driven where it is used.

Dense clouds are searched on a uniform cell grid that grows shell by shell; clouds too sparse
for a dense cell table fall back to a k-d tree. Both must give the brute-force answer.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

from gcnet import geometry


def _sparse_clusters(rng, n_per_cluster=300):
    # Three tight clusters a kilometre apart along all axes: a cell table at centimetre cells
    # would need ~1e15 entries, so this cloud takes the k-d tree path.
    centres = np.array([[0.0, 0.0, 0.0], [1000.0, 1000.0, 1000.0], [-800.0, 900.0, -1000.0]])
    return np.concatenate([c + rng.normal(scale=0.05, size=(n_per_cluster, 3)) for c in centres])


def test_sparse_cloud_radius_and_knn_match_brute_force():
    rng = np.random.default_rng(1)
    pts = _sparse_clusters(rng)
    tree = cKDTree(pts)
    # Re-centred float32 coordinates a kilometre from the cloud's centre carry ~6e-5 m error.
    atol = 2e-4
    radius = 0.03
    idx, dist = geometry.radius_neighbors(pts, pts, radius, 10, return_distances=True)
    ref_d, _ = tree.query(pts, 10, distance_upper_bound=radius)
    clear = ~(np.abs(ref_d - radius) < atol).any(axis=1) & ~(np.abs(dist - radius) < atol).any(axis=1)
    assert clear.mean() > 0.5
    np.testing.assert_array_equal(np.isinf(dist[clear]), np.isinf(ref_d[clear]))
    finite = clear[:, None] & np.isfinite(ref_d)
    np.testing.assert_allclose(dist[finite], ref_d[finite], atol=atol)
    true_d = np.linalg.norm(pts[np.minimum(idx, len(pts) - 1)] - pts[:, None], axis=2)
    np.testing.assert_allclose(true_d[np.isfinite(dist)], dist[np.isfinite(dist)], atol=atol)
    kidx, kdist = geometry.knn(pts, pts, 7)
    ref_d, _ = tree.query(pts, 7)
    np.testing.assert_allclose(kdist, ref_d, atol=atol)
    # every neighbour is from the query's own cluster
    assert (np.abs(pts[kidx] - pts[:, None]).max(axis=2) < 10).all()


def test_sparse_cloud_normals_match_dense_result():
    # A plane patch inside a sparse cloud gets the same normals on both search paths.
    rng = np.random.default_rng(2)
    patch = np.c_[rng.random((500, 2)), np.zeros(500)]
    far = np.array([[5000.0, -5000.0, 5000.0]])
    normals_dense = geometry.estimate_normals(patch, k=12)
    normals_sparse = geometry.estimate_normals(np.concatenate([patch, far]), k=12)[:500]
    assert (np.abs(np.sum(normals_dense * normals_sparse, axis=1)) > 0.999).all()
    assert (np.abs(normals_dense[:, 2]) > 0.999).all()


def test_queries_far_outside_the_supports_grid():
    # The grid search starts at the first shell that reaches the cloud and grows from there.
    rng = np.random.default_rng(3)
    supports = rng.random((2000, 3))
    queries = np.concatenate([
        rng.random((50, 3)) + [40.0, 0.0, 0.0],
        rng.random((50, 3)) - [0.0, 30.0, 0.0],
        rng.random((50, 3)) * [1, 1, 0] + [0.2, 0.3, -25.0],
        rng.random((50, 3)) * 3 - 1,
    ])
    idx, dist = geometry.knn(queries, supports, 5)
    ref_d, _ = cKDTree(supports).query(queries, 5)
    np.testing.assert_allclose(dist, ref_d, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(np.linalg.norm(supports[idx] - queries[:, None], axis=2), ref_d, rtol=1e-5, atol=1e-5)


def test_knn_in_clouds_of_very_uneven_density():
    # A dense blob beside a sparse spray: the cell size suits neither, the answer must not care.
    rng = np.random.default_rng(4)
    pts = np.concatenate([rng.normal(scale=0.01, size=(5000, 3)), rng.uniform(-20, 20, size=(300, 3))])
    _, dist = geometry.knn(pts, pts, 16)
    ref_d, _ = cKDTree(pts).query(pts, 16)
    np.testing.assert_allclose(dist, ref_d, rtol=1e-5, atol=1e-6)
