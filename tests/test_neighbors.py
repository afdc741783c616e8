"""radius_neighbors and knn against float64 brute force and scipy's cKDTree."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.spatial import cKDTree

import oracles
from gcnet import geometry
from strategies import batches, clouds


def near_radius(queries, supports, radius, eps, query_lengths=None, support_lengths=None) -> bool:
    d = np.linalg.norm(
        np.asarray(queries, np.float64)[:, None] - np.asarray(supports, np.float64)[None], axis=2
    )
    same = oracles.cloud_ids(query_lengths, len(queries))[:, None] == oracles.cloud_ids(support_lengths, len(supports))
    return bool((np.abs(d - radius)[same] <= eps).any())


# --------------------------------------------------------------------------------------------
# radius_neighbors


@given(
    supports=clouds(max_points=40),
    data=st.data(),
    radius=st.floats(0.01, 25.0),
    max_neighbors=st.one_of(st.none(), st.integers(1, 12)),
)
def test_radius_vs_brute_force(supports, data, radius, max_neighbors):
    same_frame = data.draw(st.booleans())
    queries = supports if same_frame else data.draw(clouds(max_points=20, offsets=(0.0,)))
    if not same_frame and len(supports):
        # put the queries in the supports' neighbourhood
        queries = (queries.astype(np.float64) + supports[0].astype(np.float64)).astype(queries.dtype)
    idx, dist = geometry.radius_neighbors(
        queries, supports, radius, max_neighbors, return_distances=True
    )
    oracles.check_neighbor_lists(queries, supports, idx, radius, limit=max_neighbors, distances=dist)


@given(supports=clouds(exact=True, min_points=1, max_points=40), radius=st.sampled_from([0.3, 0.7, 1.1, 2.9, 6.1]))
def test_radius_exact_sets_away_from_boundary(supports, radius):
    """With no point near the radius the neighbour sets are exactly the brute-force ones."""
    eps = oracles.search_eps(supports, supports)
    assume(not near_radius(supports, supports, radius, eps))
    idx = geometry.radius_neighbors(supports, supports, radius)
    s = supports.astype(np.float64)
    d = np.linalg.norm(s[:, None] - s[None], axis=2)
    expected_counts = (d <= radius).sum(axis=1)
    assert idx.shape == (len(s), expected_counts.max())
    for i in range(len(s)):
        got = idx[i][idx[i] != len(s)]
        assert sorted(got.tolist()) == np.flatnonzero(d[i] <= radius).tolist()
        # nearest first, ties (exact duplicates) by index
        order = np.lexsort((got, d[i, got]))
        np.testing.assert_array_equal(got, got[order])


def test_radius_is_inclusive():
    supports = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0]])
    idx, dist = geometry.radius_neighbors(supports[:1], supports, 2.0, return_distances=True)
    np.testing.assert_array_equal(idx, [[0, 1, 2]])
    np.testing.assert_array_equal(dist, [[0.0, 1.0, 2.0]])


def test_padding_and_shape():
    supports = np.array([[0.0, 0, 0], [0.5, 0, 0], [10.0, 0, 0]])
    queries = np.array([[0.1, 0, 0], [10.0, 0, 0], [50.0, 0, 0]])
    idx, dist = geometry.radius_neighbors(queries, supports, 1.0, return_distances=True)
    np.testing.assert_array_equal(idx, [[0, 1], [2, 3], [3, 3]])
    np.testing.assert_allclose(dist, [[0.1, 0.4], [0.0, np.inf], [np.inf, np.inf]], atol=1e-6)
    idx5 = geometry.radius_neighbors(queries, supports, 1.0, max_neighbors=5)
    np.testing.assert_array_equal(idx5, [[0, 1, 3, 3, 3], [2, 3, 3, 3, 3], [3, 3, 3, 3, 3]])
    assert idx5.dtype == np.int32


def test_truncation_keeps_the_nearest():
    rng = np.random.default_rng(0)
    supports = rng.uniform(-1, 1, (500, 3))
    queries = rng.uniform(-0.5, 0.5, (50, 3))
    idx = geometry.radius_neighbors(queries, supports, 0.6, max_neighbors=7)
    d = np.linalg.norm(queries[:, None] - supports[None], axis=2)
    expected = np.argsort(d, axis=1, kind="stable")[:, :7]
    assert (np.take_along_axis(d, expected, 1) <= 0.6).all()  # every row is full
    np.testing.assert_array_equal(idx, expected)


def test_ties_broken_by_index():
    """Integer lattice: many exactly equidistant supports; order must be (distance, index)."""
    g = np.arange(5, dtype=np.float64)
    lattice = np.stack(np.meshgrid(g, g, g, indexing="ij"), axis=-1).reshape(-1, 3)
    perm = np.random.default_rng(5).permutation(len(lattice))
    supports = lattice[perm]
    queries = np.array([[2.0, 2.0, 2.0], [0.0, 0.0, 0.0], [1.0, 3.0, 2.0]])
    d = np.linalg.norm(queries[:, None] - supports[None], axis=2)
    order = np.lexsort((np.broadcast_to(np.arange(len(supports)), d.shape), d), axis=1)
    idx = geometry.radius_neighbors(queries, supports, 1.5, max_neighbors=30)
    counts = (d <= 1.5).sum(axis=1)
    for i in range(len(queries)):
        np.testing.assert_array_equal(idx[i, : counts[i]], order[i, : counts[i]])
    kidx, _ = geometry.knn(queries, supports, 11)
    np.testing.assert_array_equal(kidx, order[:, :11])


@given(batch=batches(max_points=25, max_clouds=4), radius=st.floats(0.05, 20.0), data=st.data())
def test_radius_batch_isolation(batch, radius, data):
    points, lengths = batch
    max_neighbors = data.draw(st.one_of(st.none(), st.integers(1, 10)))
    idx = geometry.radius_neighbors(points, points, radius, max_neighbors, lengths, lengths)
    oracles.check_neighbor_lists(
        points, points, idx, radius, limit=max_neighbors, query_lengths=lengths, support_lengths=lengths
    )
    if max_neighbors is None:
        return
    # stacked == per cloud, shifted by the cloud's offset in the stacked supports
    start = 0
    for cloud in oracles.split(points, lengths):
        if len(cloud):
            alone = geometry.radius_neighbors(cloud, cloud, radius, max_neighbors)
            shifted = np.where(alone == len(cloud), len(points), alone + start)
            np.testing.assert_array_equal(idx[start : start + len(cloud)], shifted)
        start += len(cloud)


def test_queries_search_only_their_own_cloud():
    """Two clouds at the same place: a query never sees the other cloud's (nearer) points."""
    a = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    b = np.array([[0.01, 0, 0], [0.02, 0, 0], [0.03, 0, 0]])
    supports = np.concatenate([a, b])
    queries = np.array([[0.0, 0, 0], [0.0, 0, 0]])
    idx = geometry.radius_neighbors(queries, supports, 2.0, None, [1, 1], [2, 3])
    np.testing.assert_array_equal(idx, [[0, 1, 5], [2, 3, 4]])
    kidx, kdist = geometry.knn(queries, supports, 2, [1, 1], [2, 3])
    np.testing.assert_array_equal(kidx, [[0, 1], [2, 3]])
    np.testing.assert_allclose(kdist, [[0.0, 1.0], [0.01, 0.02]], atol=1e-6)


def test_cloud_without_supports_gets_padding():
    supports = np.array([[0.0, 0, 0], [1.0, 0, 0]])
    queries = np.array([[0.0, 0, 0], [0.5, 0, 0]])
    idx = geometry.radius_neighbors(queries, supports, 5.0, 3, [1, 1], [2, 0])
    np.testing.assert_array_equal(idx, [[0, 1, 2], [2, 2, 2]])


@pytest.mark.parametrize("qdtype", [np.float32, np.float64])
@pytest.mark.parametrize("sdtype", [np.float32, np.float64])
def test_mixed_dtypes_and_offsets(qdtype, sdtype):
    rng = np.random.default_rng(11)
    offset = np.array([1e5, -1e5, 2e5])
    supports = (rng.uniform(-2, 2, (3000, 3)) + offset).astype(sdtype)
    queries = (rng.uniform(-2, 2, (400, 3)) + offset).astype(qdtype)
    idx, dist = geometry.radius_neighbors(queries, supports, 0.35, 20, return_distances=True)
    # eps: float32 inputs at 1e5 are exact values; the kernel is accurate relative to the cloud
    oracles.check_neighbor_lists(queries, supports, idx, 0.35, limit=20, distances=dist)
    kidx, kdist = geometry.knn(queries, supports, 8)
    oracles.check_neighbor_lists(queries, supports, kidx, None, limit=8, distances=kdist)


def test_millimetres_survive_large_offsets():
    """Points 1 mm apart at 1e5 m: float64 input, neighbours resolved at sub-millimetre scale."""
    base = np.array([123456.0, -654321.0, 100000.0])
    supports = base + np.array([[0, 0, 0], [0.001, 0, 0], [0.003, 0, 0], [0.0, 0.0025, 0]])
    idx, dist = geometry.radius_neighbors(supports[:1], supports, 0.0028, return_distances=True)
    np.testing.assert_array_equal(idx, [[0, 1, 3]])
    np.testing.assert_allclose(dist, [[0.0, 0.001, 0.0025]], atol=1e-7)


# --------------------------------------------------------------------------------------------
# knn


@given(supports=clouds(min_points=1, max_points=40), data=st.data())
def test_knn_vs_brute_force(supports, data):
    k = data.draw(st.integers(1, len(supports)))
    queries = data.draw(st.one_of(st.just(supports), clouds(max_points=20, offsets=(0.0,))))
    if queries is not supports:
        queries = (queries.astype(np.float64) + supports[0]).astype(queries.dtype)
    idx, dist = geometry.knn(queries, supports, k)
    assert idx.shape == dist.shape == (len(queries), k)
    d = oracles.check_neighbor_lists(queries, supports, idx, None, limit=k, distances=dist)
    _, exp_d = oracles.brute_knn(queries, supports, k)
    np.testing.assert_allclose(d, exp_d, rtol=0, atol=oracles.search_eps(queries, supports))


@given(batch=batches(min_points=3, max_points=25, max_clouds=4), data=st.data())
def test_knn_batch_isolation(batch, data):
    points, lengths = batch
    k = data.draw(st.integers(1, 3))
    idx, dist = geometry.knn(points, points, k, lengths, lengths)
    oracles.check_neighbor_lists(
        points, points, idx, None, limit=k, query_lengths=lengths, support_lengths=lengths, distances=dist
    )
    start = 0
    for cloud in oracles.split(points, lengths):
        alone, alone_d = geometry.knn(cloud, cloud, k)
        np.testing.assert_array_equal(idx[start : start + len(cloud)], alone + start)
        np.testing.assert_array_equal(dist[start : start + len(cloud)], alone_d)
        start += len(cloud)


def test_knn_clouds_with_queries_need_k_supports_only():
    """A cloud without queries may have fewer than k supports."""
    supports = np.array([[0.0, 0, 0], [1.0, 0, 0], [2.0, 0, 0], [5.0, 0, 0]])
    queries = np.array([[0.1, 0, 0]])
    idx, _ = geometry.knn(queries, supports, 3, [1, 0], [3, 1])
    np.testing.assert_array_equal(idx, [[0, 1, 2]])


def test_knn_vs_ckdtree_large():
    rng = np.random.default_rng(2024)
    n = 50_000
    # a mix of a surface and a volume, off the origin
    surface = np.c_[rng.uniform(0, 10, (n // 2, 2)), 0.05 * np.sin(rng.uniform(0, 10, n // 2))]
    volume = rng.uniform(0, 10, (n // 2, 3))
    supports = (np.concatenate([surface, volume]) + [500.0, -300.0, 20.0]).astype(np.float32)
    queries = supports[rng.choice(n, 5000, replace=False)] + rng.normal(scale=0.05, size=(5000, 3)).astype(np.float32)
    k = 16
    idx, dist = geometry.knn(queries, supports, k)
    tree = cKDTree(supports.astype(np.float64))
    exp_d, exp_i = tree.query(queries.astype(np.float64), k=k + 1)
    eps = oracles.search_eps(queries, supports)
    np.testing.assert_allclose(dist, exp_d[:, :k], rtol=0, atol=eps)
    clear = oracles.unambiguous_columns(exp_d[:, :k], eps, next_dists=exp_d[:, k])
    assert clear.mean() > 0.95
    np.testing.assert_array_equal(idx[clear], exp_i[:, :k][clear])
    # and the radius search on the same data, against the tree
    ridx, rdist = geometry.radius_neighbors(queries, supports, 0.3, 40, return_distances=True)
    oracles.check_neighbor_lists(queries, supports, ridx, 0.3, limit=40, distances=rdist, eps=eps)


@given(points=clouds(exact=True, min_points=2, max_points=30))
def test_knn_first_neighbour_of_a_support_is_itself_or_a_duplicate(points):
    idx, dist = geometry.knn(points, points, 1)
    own = points.astype(np.float64)
    np.testing.assert_array_equal(own[idx[:, 0]], own)
    np.testing.assert_array_equal(dist[:, 0], 0.0)
    # ties at distance 0 are broken by index: the first copy of each point wins
    first_copy = np.array([np.flatnonzero((own == p).all(axis=1))[0] for p in own])
    np.testing.assert_array_equal(idx[:, 0], first_copy)


@pytest.mark.parametrize("k", [1, 8, 30, 120])
def test_knn_and_capped_radius_exact_with_dense_and_sparse_parts(k):
    """Queries of one grid cell share one candidate block; a sparse point's k-th neighbour lies
    far outside its block (the cells are sized for the dense part), so it must take the full
    search. Integer coordinates make the distances exact, so ties are true ties and must go to
    the lower index. Short candidate lists are ranked by counting, long ones (k = 120) by
    nth_element: both must break ties the same way."""
    rng = np.random.default_rng(k)
    dense = rng.integers(0, 12, size=(3000, 3))           # a dense cube with many duplicates
    plane = np.c_[rng.integers(0, 60, size=(1500, 2)), np.full(1500, 20)]
    sparse = rng.integers(0, 200, size=(300, 3))          # spread thinly over the whole box
    points = np.concatenate([dense, plane, sparse]).astype(np.float32)
    d2 = ((points[:, None, :].astype(np.float64) - points[None]) ** 2).sum(-1)
    order = np.lexsort((np.broadcast_to(np.arange(len(points)), d2.shape), d2), axis=1)[:, :k]
    idx, dist = geometry.knn(points, points, k)
    np.testing.assert_array_equal(idx, order)
    np.testing.assert_allclose(dist, np.sqrt(np.take_along_axis(d2, order, 1)), rtol=1e-6)
    radius = 6.0
    ridx = geometry.radius_neighbors(points, points, radius, max_neighbors=k)
    within = np.take_along_axis(d2, order, 1) <= radius**2
    np.testing.assert_array_equal(ridx, np.where(within, order, len(points)))
