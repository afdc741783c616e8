"""radius_neighbors(search="kpconv"): the lists of KPConv's cpp_neighbors.batch_query, checked
against a float32 brute force (the same strict test, on the caller's coordinates, with
nanoflann's float32 sum), against nanoflann's own search over the same tree (the library the
release's extension was built with: the order of ties), and against the GCNet release's batch."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import oracles
from gcnet import _native, geometry
from strategies import batches

# Rows with a point this close (relatively) to the radius are left to the nanoflann comparison:
# there the release's pruning, not the brute force, decides (float32 bounds, a few ulps).
NEAR_RADIUS = 1e-5


def float32_sq_distances(queries, supports) -> np.ndarray:
    """(Nq, Ns) float32 squared distances summed as nanoflann's L2_Simple_Adaptor sums them."""
    q, s = np.asarray(queries, np.float32), np.asarray(supports, np.float32)
    dx, dy, dz = (q[:, None, d] - s[None, :, d] for d in range(3))
    return (dx * dx + dy * dy) + dz * dz


def check_release_lists(queries, supports, radius, limit, query_lengths=None, support_lengths=None):
    """Each row lists exactly the supports of its cloud strictly within the radius (float32), all
    of them or its `limit` nearest, nearest first; returns the lists."""
    idx, dist = geometry.radius_neighbors(queries, supports, radius, limit, query_lengths, support_lengths,
                                          return_distances=True, search="kpconv")
    n_s = len(supports)
    assert idx.dtype == np.int32 and dist.dtype == np.float32 and idx.shape == dist.shape
    r2 = np.float32(radius) * np.float32(radius)
    d2 = float32_sq_distances(queries, supports)
    same = oracles.cloud_ids(query_lengths, len(queries))[:, None] == oracles.cloud_ids(support_lengths, n_s)[None]
    inside = same & (d2 < r2)
    counts = inside.sum(axis=1)
    width = (int(counts.max()) if len(counts) else 0) if limit is None else limit
    assert idx.shape == (len(queries), width)
    for i in range(len(queries)):
        real = idx[i] < n_s
        got = idx[i][real]
        assert real.sum() == min(counts[i], width)
        assert not real[int(real.sum()):].any()  # padding only at the end
        assert np.isinf(dist[i][~real]).all()
        np.testing.assert_array_equal(dist[i][real], np.sqrt(d2[i, got]))
        assert (np.diff(d2[i, got]) >= 0).all()  # nearest first
        if (np.abs(d2[i][same[i]] - r2) <= NEAR_RADIUS * r2).any():
            continue
        assert inside[i, got].all()
        if counts[i] <= width:
            assert sorted(got.tolist()) == np.flatnonzero(inside[i]).tolist()
        else:  # cut: the `width` smallest distances of the row, whichever points carry them
            np.testing.assert_array_equal(d2[i, got], np.sort(d2[i][inside[i]])[:width])
    return idx


@given(
    batch=batches(max_points=40, max_clouds=3, offsets=(0.0,)),
    radius=st.floats(0.05, 8.0),
    limit=st.one_of(st.none(), st.integers(1, 12)),
    data=st.data(),
)
def test_lists_are_the_float32_brute_force(batch, radius, limit, data):
    supports, lengths = batch
    if data.draw(st.booleans()) or lengths is None:
        queries, query_lengths = supports, lengths
    else:  # other queries, in the supports' neighbourhood, cloud by cloud
        query_lengths = data.draw(st.lists(st.integers(0, 6), min_size=len(lengths), max_size=len(lengths)))
        queries = np.concatenate([np.zeros((0, 3))] + [
            (supports[:1].astype(np.float64) if len(supports) else 0.0)
            + np.random.default_rng(len(supports) + b).uniform(-radius, radius, (n, 3))
            for b, n in enumerate(query_lengths)]).astype(supports.dtype)
    check_release_lists(queries, supports, radius, limit, query_lengths, lengths)


def lattice(rng, n, span_mm=60):
    """Points on a millimetre lattice: distances tie all the time, as on a 3DMatch fragment."""
    return (rng.integers(0, span_mm, (n, 3)) / 1000.0).astype(np.float32)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("limit", [1, 2, 5, 17, 38, 0])
def test_ties_come_in_nanoflanns_order(seed, limit):
    """Ordered lists, ties included, equal those of nanoflann's own findNeighbors over the same
    tree followed by the release's std::sort (the reference our traversal is built to follow)."""
    rng = np.random.default_rng(seed)
    supports = lattice(rng, 6000)
    queries = np.concatenate([supports[rng.permutation(len(supports))[:1500]], lattice(rng, 500) + 0.0005])
    lengths = np.array([3500, 2500]), np.array([1200, 800])
    for radius in (0.004, 0.0105):
        ours = _native.kpconv_radius_neighbors(queries, supports, radius, limit, lengths[1], lengths[0], True, 2)
        theirs = _native.kpconv_radius_neighbors(queries, supports, radius, limit, lengths[1], lengths[0], True, 2,
                                                 nanoflann_traversal=True)
        np.testing.assert_array_equal(ours[0], theirs[0])
        np.testing.assert_array_equal(ours[1], theirs[1])
    check_release_lists(queries, supports, 0.0105, limit or None, lengths[1], lengths[0])


@pytest.mark.parametrize("points", ["lattice", "random"])
def test_one_column_is_the_first_column_of_the_full_lists(points):
    """max_neighbors=1 takes a two-nearest search with a fall back to the full sort for near
    ties: it must give the first entry of the sorted lists, ties included."""
    rng = np.random.default_rng(3)
    supports = lattice(rng, 5000, 40) if points == "lattice" else rng.uniform(0, 0.04, (5000, 3)).astype(np.float32)
    queries = np.concatenate([supports[:2000], supports[:2000] + np.float32(0.0005)])
    for radius in (0.002, 0.006):
        first = geometry.radius_neighbors(queries, supports, radius, 1, search="kpconv")
        full = geometry.radius_neighbors(queries, supports, radius, 8, search="kpconv")
        np.testing.assert_array_equal(first[:, 0], full[:, 0])


def test_any_thread_count_gives_the_same_lists():
    rng = np.random.default_rng(9)
    supports = lattice(rng, 40_000, 120)
    lengths = np.array([25_000, 15_000])
    for limit in (1, 38, None):
        one = geometry.radius_neighbors(supports, supports, 0.006, limit, lengths, lengths, search="kpconv",
                                        num_threads=1)
        two = geometry.radius_neighbors(supports, supports, 0.006, limit, lengths, lengths, search="kpconv",
                                        num_threads=2)
        np.testing.assert_array_equal(one, two)


def test_radius_is_strict_in_float32():
    """The release keeps points strictly closer than the radius (the default search keeps
    those at the radius too)."""
    supports = np.array([[0.0, 0, 0], [1.0, 0, 0], [0, 2.0, 0], [0, 0, 3.0]])
    idx, dist = geometry.radius_neighbors(supports[:1], supports, 2.0, return_distances=True, search="kpconv")
    np.testing.assert_array_equal(idx, [[0, 1]])
    np.testing.assert_array_equal(dist, [[0.0, 1.0]])
    np.testing.assert_array_equal(geometry.radius_neighbors(supports[:1], supports, 2.0), [[0, 1, 2]])


def test_queries_search_only_their_own_cloud_and_empty_clouds_pad():
    supports = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.0, 0, 0]])
    queries = np.array([[0.0, 0, 0], [0.0, 0, 0], [0.0, 0, 0]])
    idx = geometry.radius_neighbors(queries, supports, 1.0, 3, [1, 1, 1], [2, 0, 1], search="kpconv")
    np.testing.assert_array_equal(idx, [[0, 1, 3], [3, 3, 3], [2, 3, 3]])


def test_a_far_cloud_keeps_its_lists():
    """A cloud 1e5 radii from the origin is searched moved by whole radii: its neighbour sets
    are those of exact arithmetic wherever no point lies near the radius."""
    rng = np.random.default_rng(2)
    near = rng.uniform(-1, 1, (3000, 3))
    radius = 0.2
    far = near + np.array([1e5, -2e5, 5e4]) * radius
    d = np.linalg.norm(near[:, None] - near[None], axis=2)
    clear = ~(np.abs(d - radius) < 1e-5).any(axis=1)
    idx = geometry.radius_neighbors(far, far, radius, search="kpconv")
    for i in np.flatnonzero(clear):
        got = idx[i][idx[i] < len(far)]
        assert sorted(got.tolist()) == np.flatnonzero(d[i] < radius).tolist()


def test_bad_arguments_are_value_errors():
    points = np.zeros((4, 3))
    with pytest.raises(ValueError, match="search"):
        geometry.radius_neighbors(points, points, 0.1, search="nanoflann")
    bad = points.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="queries"):
        geometry.radius_neighbors(bad, points, 0.1, search="kpconv")
    with pytest.raises(ValueError, match="supports"):
        geometry.radius_neighbors(points, bad, 0.1, search="kpconv")
    with pytest.raises(ValueError, match="radius"):
        geometry.radius_neighbors(points, points, 0.0, search="kpconv")


def test_the_releases_lists_from_its_own_points():
    """batch_query on the GCNet release's own levels gives its stored lists entry for entry:
    conv neighbours, pooling and all the columns of the upsampling lists."""
    reference_fixture = pytest.importorskip("reference_fixture")
    inputs = reference_fixture.inputs()
    limits = inputs["neighborhood_limits"].tolist()
    points = [inputs[f"points_l{l}"] for l in range(reference_fixture.NUM_LEVELS)]
    lengths = [inputs[f"stacked_lengths_l{l}"].astype(np.int64) for l in range(reference_fixture.NUM_LEVELS)]
    for l in range(reference_fixture.NUM_LEVELS):
        r = 0.025 * 2.5 * 2**l
        conv = geometry.radius_neighbors(points[l], points[l], r, limits[l], lengths[l], lengths[l], search="kpconv")
        np.testing.assert_array_equal(conv, inputs[f"neighbors_l{l}"])
        if l + 1 < reference_fixture.NUM_LEVELS:
            pool = geometry.radius_neighbors(points[l + 1], points[l], r, limits[l], lengths[l + 1], lengths[l],
                                             search="kpconv")
            np.testing.assert_array_equal(pool, inputs[f"pools_l{l}"])
            up = geometry.radius_neighbors(points[l], points[l + 1], 2 * r, limits[l], lengths[l], lengths[l + 1],
                                           search="kpconv")
            np.testing.assert_array_equal(up, inputs[f"upsamples_l{l}"])
