"""ppf against float64 numpy brute force.

The oracles below compute in float64 with formulas of their own (arccos of the normalised dot
product, np.add.at, argmin): nothing here asks gcnet for an expected value.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import oracles
from gcnet import geometry
from strategies import batches, clouds

RADII = (0.3, 0.7, 1.1, 2.9, 6.1)  # r^2 is never within float32 rounding of a multiple of 1/64
AXES = np.array([[1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]], dtype=np.float64)

# --------------------------------------------------------------------------------------------
# oracles


def brute_neighbors(points, radius, k, lengths=None):
    """int64 (N, k): same-cloud points within radius, nearest first, ties by index, padded with N."""
    p = np.asarray(points, dtype=np.float64)
    n = len(p)
    out = np.full((n, k), n, dtype=np.int64)
    if n == 0:
        return out
    dist = np.linalg.norm(p[:, None] - p[None], axis=2)
    ids = oracles.cloud_ids(lengths, n)
    dist[ids[:, None] != ids[None, :]] = np.inf
    for i in range(n):
        within = np.flatnonzero(dist[i] <= radius)
        order = within[np.lexsort((within, dist[i, within]))][:k]
        out[i, : len(order)] = order
    return out


def oracle_angle(a, b):
    """Angle between the rows of a and b by arccos (float64), 0 where either is zero."""
    na, nb = np.linalg.norm(a, axis=-1), np.linalg.norm(b, axis=-1)
    zero = (na == 0) | (nb == 0)
    with np.errstate(invalid="ignore", divide="ignore"):
        cos = np.sum(a * b, axis=-1) / (na * nb)
    return np.where(zero, 0.0, np.arccos(np.clip(np.nan_to_num(cos), -1.0, 1.0)))


def oracle_features(points, normals, neighbors):
    """float64 (N, k, 4) PPF of the given neighbour rows; zero where padded."""
    p = np.asarray(points, dtype=np.float64)
    nrm = np.asarray(normals, dtype=np.float64)
    n, k = neighbors.shape
    valid = neighbors != n
    j = np.where(valid, neighbors, 0)
    feats = np.zeros((n, k, 4))
    if n == 0:
        return feats
    d = p[j] - p[:, None]
    ni = np.broadcast_to(nrm[:, None], d.shape)
    nj = nrm[j]
    feats[..., 0] = oracle_angle(d, ni)
    feats[..., 1] = oracle_angle(d, nj)
    feats[..., 2] = oracle_angle(ni, nj)
    feats[..., 3] = np.linalg.norm(d, axis=-1)
    feats[~valid] = 0
    return feats


def coordinate_error(points, lengths=None) -> float:
    """Bound on the float32 error of a re-centred coordinate (per-cloud bounding-box centre)."""
    scale = 1.0
    for cloud in oracles.split(np.asarray(points, dtype=np.float64), lengths):
        if len(cloud):
            centre = 0.5 * (cloud.min(axis=0) + cloud.max(axis=0))
            scale = max(scale, float(np.abs(cloud - centre).max()))
    return 4 * scale * float(np.finfo(np.float32).eps)


def check_features(points, normals, neighbors, features, lengths=None):
    """Compare kernel features with the oracle's, skipping angles of d where |d| is tiny."""
    assert features.dtype == np.float32 and features.shape == neighbors.shape + (4,)
    expected = oracle_features(points, normals, neighbors)
    n = len(points)
    valid = neighbors != n
    assert (features[~valid] == 0).all(), "padded features must be zero"
    err = coordinate_error(points, lengths)
    got = features.astype(np.float64)
    np.testing.assert_allclose(got[..., 3], expected[..., 3], rtol=1e-6, atol=4 * err)
    np.testing.assert_allclose(got[..., 2][valid], expected[..., 2][valid], rtol=0, atol=2e-5)
    assert ((got[..., :3] >= 0) & (got[..., :3] <= np.pi + 1e-6)).all(), "angles must lie in [0, pi]"
    length = expected[..., 3]
    sure = valid & (length > 100 * err)
    tol = 2e-5 + 4 * err / np.where(sure, length, 1.0)
    for c in (0, 1):
        bad = sure & (np.abs(got[..., c] - expected[..., c]) > tol)
        where = np.argwhere(bad)[:3].tolist()
        assert not bad.any(), f"feature {c} at {where}: got {got[..., c][bad][:3]}, expected {expected[..., c][bad][:3]}"
    # d = 0 exactly (the point itself, duplicates): both angles of d are 0
    zero = valid & (length == 0)
    assert (features[..., 0][zero] == 0).all() and (features[..., 1][zero] == 0).all()


@st.composite
def normals_for(draw, n):
    """(n, 3) unit normals: random, axis-aligned (parallel / antiparallel pairs) or all equal."""
    kind = draw(st.sampled_from(["random", "axes", "constant"]))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    if kind == "axes":
        nrm = AXES[rng.integers(0, 6, n)]
    elif kind == "constant":
        nrm = np.broadcast_to(AXES[rng.integers(0, 6)], (n, 3)).copy()
    else:
        nrm = rng.normal(size=(n, 3))
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-12)
    return nrm.astype(draw(st.sampled_from([np.float32, np.float64])))


# --------------------------------------------------------------------------------------------
# ppf


@given(batch=batches(max_clouds=3, exact=True), radius=st.sampled_from(RADII), k=st.integers(1, 12), data=st.data())
def test_exact_clouds_match_brute_force(batch, radius, k, data):
    """Coordinates exact in float32: neighbour rows equal the oracle's, order and ties included."""
    points, lengths = batch
    normals = data.draw(normals_for(len(points)))
    nb, feats = geometry.ppf(points, normals, radius, k=k, lengths=lengths)
    assert nb.dtype == np.int32 and nb.shape == (len(points), k)
    np.testing.assert_array_equal(nb, brute_neighbors(points, radius, k, lengths))
    check_features(points, normals, nb, feats, lengths)


@given(batch=batches(max_clouds=3, max_points=30), radius=st.floats(0.05, 20.0), k=st.integers(1, 16), data=st.data())
def test_random_clouds_vs_oracle(batch, radius, k, data):
    """Any float coordinates (offsets of 1e5 included): valid rows, features to float32 accuracy."""
    points, lengths = batch
    normals = data.draw(normals_for(len(points)))
    nb, feats = geometry.ppf(points, normals, radius, k=k, lengths=lengths)
    oracles.check_neighbor_lists(points, points, nb, radius, limit=k, query_lengths=lengths, support_lengths=lengths)
    check_features(points, normals, nb, feats, lengths)


def test_hand_computed_features():
    points = np.array([[0, 0, 0], [1, 0, 0], [0, 2, 0], [5, 5, 5]], dtype=np.float64)
    normals = np.array([[0, 0, 1], [-1, 0, 0], [0, 0.6, 0.8], [1, 0, 0]], dtype=np.float64)
    nb, f = geometry.ppf(points, normals, radius=2.5, k=4)
    np.testing.assert_array_equal(nb, [[0, 1, 2, 4], [1, 0, 2, 4], [2, 0, 1, 4], [3, 4, 4, 4]])
    half, pi = np.pi / 2, np.pi
    a, b, r5 = np.arccos(0.6), np.arccos(0.8), 5**0.5  # angles of (0, 0.6, 0.8) to +y and +z
    expected = np.zeros((4, 4, 4))  # self pairs and padding: all zero
    expected[0, 1] = [half, pi, half, 1]  # d = +x; n_1 = -x is antiparallel to d
    expected[0, 2] = [half, a, b, 2]  # d = +2y
    expected[1, 1] = [0, half, half, 1]  # d = -x, parallel to n_1 = -x
    expected[1, 2] = [np.arccos(1 / r5), np.arccos(1.2 / r5), half, r5]  # d = (-1, 2, 0)
    expected[2, 1] = [pi - a, half, b, 2]  # d = -2y
    expected[2, 2] = [np.arccos(-1.2 / r5), np.arccos(-1 / r5), half, r5]  # d = (1, -2, 0)
    np.testing.assert_allclose(f, expected, atol=1e-6)


def test_self_first_and_padding():
    rng = np.random.default_rng(3)
    points = rng.uniform(-1, 1, (200, 3))
    points[0] = [50, 50, 50]  # isolated: only itself
    normals = rng.normal(size=(200, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    nb, f = geometry.ppf(points, normals, radius=0.3, k=64)
    assert nb.shape == (200, 64) and f.shape == (200, 64, 4)
    np.testing.assert_array_equal(nb[:, 0], np.arange(200))  # no duplicates: the point itself first
    assert (f[:, 0] == 0).all()  # self pair: d = 0 and angle(n_i, n_i) = 0
    np.testing.assert_array_equal(nb[0, 1:], 200)
    pad = nb == 200
    assert pad.any() and (f[pad] == 0).all()
    assert not (pad[:, :-1] & ~pad[:, 1:]).any(), "padding only after the neighbours"


def test_exact_k_columns_even_when_every_row_is_short():
    points = np.array([[0, 0, 0], [10, 0, 0]], dtype=np.float32)
    nb, f = geometry.ppf(points, np.tile([0, 0, 1.0], (2, 1)), radius=1.0, k=5)
    np.testing.assert_array_equal(nb, [[0, 2, 2, 2, 2], [1, 2, 2, 2, 2]])
    assert f.shape == (2, 5, 4) and not f.any()


@given(batch=batches(max_clouds=4, max_points=30), radius=st.floats(0.1, 10.0), k=st.integers(1, 10), data=st.data())
def test_batch_isolation(batch, radius, k, data):
    """The stacked result is exactly the per-cloud results with shifted indices."""
    points, lengths = batch
    normals = data.draw(normals_for(len(points)))
    nb, feats = geometry.ppf(points, normals, radius, k=k, lengths=lengths)
    start = 0
    for cloud, nrm in zip(oracles.split(points, lengths), oracles.split(normals, lengths)):
        rows = slice(start, start + len(cloud))
        one_nb, one_f = geometry.ppf(cloud, nrm, radius, k=k)
        expected = np.where(one_nb == len(cloud), len(points), one_nb + start)
        np.testing.assert_array_equal(nb[rows], expected)
        np.testing.assert_array_equal(feats[rows], one_f)
        start += len(cloud)


@given(points=clouds(exact=True, max_points=30, offsets=(0.0,)), data=st.data())
def test_translation_by_large_offset(points, data):
    """Re-centring: a cloud moved by 1e5 (exactly representable) gives identical results."""
    normals = data.draw(normals_for(len(points)))
    base = geometry.ppf(points.astype(np.float64), normals, 1.1, k=8)
    moved = geometry.ppf(points.astype(np.float64) + [1e5, -1e5, 3e4], normals, 1.1, k=8)
    np.testing.assert_array_equal(base.neighbors, moved.neighbors)
    np.testing.assert_array_equal(base.features, moved.features)


def test_thread_count_determinism():
    rng = np.random.default_rng(7)
    lengths = np.array([6000, 0, 4000])
    points = np.concatenate([rng.uniform(0, 4, (6000, 3)), rng.uniform(0, 2, (4000, 3)) + 1e5])
    normals = rng.normal(size=(10000, 3))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    ref = geometry.ppf(points, normals, 0.4, k=32, lengths=lengths, num_threads=1)
    for threads in (2, 3, 8):
        out = geometry.ppf(points, normals, 0.4, k=32, lengths=lengths, num_threads=threads)
        np.testing.assert_array_equal(out.neighbors, ref.neighbors)
        np.testing.assert_array_equal(out.features, ref.features)


@pytest.mark.parametrize("lengths", [None, [0], [0, 0]])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_empty_input(lengths, dtype):
    nb, f = geometry.ppf(np.zeros((0, 3), dtype), np.zeros((0, 3), dtype), 1.0, k=7, lengths=lengths)
    assert nb.shape == (0, 7) and nb.dtype == np.int32
    assert f.shape == (0, 7, 4) and f.dtype == np.float32


def test_normals_not_renormalised():
    points = np.array([[0, 0, 0], [1, 0, 0]], dtype=np.float64)
    normals = np.array([[0, 0, 3.0], [0, 0, 0.5]])  # angles do not depend on the length
    _, f = geometry.ppf(points, normals, 2.0, k=2)
    np.testing.assert_allclose(f[0, 1], [np.pi / 2, np.pi / 2, 0, 1], atol=1e-6)


GOOD_POINTS = np.random.default_rng(0).uniform(-1, 1, (10, 3))
GOOD_NORMALS = np.tile([0.0, 0.0, 1.0], (10, 1))


def _with(array, row, value):
    out = array.copy()
    out[row] = value
    return out


@pytest.mark.parametrize(
    "kwargs, error, name",
    [
        ({"points": _with(GOOD_POINTS, 3, np.nan)}, ValueError, "points"),
        ({"points": _with(GOOD_POINTS, 3, np.inf)}, ValueError, "points"),
        ({"points": GOOD_POINTS[:, :2]}, ValueError, "points"),
        ({"points": GOOD_POINTS > 0}, TypeError, "points"),  # bool: integers are converted, not refused
        ({"normals": _with(GOOD_NORMALS, 2, np.nan)}, ValueError, "normals"),
        ({"normals": GOOD_NORMALS[:9]}, ValueError, "normals"),
        ({"normals": GOOD_NORMALS[:, :2]}, ValueError, "normals"),
        ({"normals": GOOD_NORMALS.astype(np.complex128)}, TypeError, "normals"),
        ({"radius": 0.0}, ValueError, "radius"),
        ({"radius": -1.0}, ValueError, "radius"),
        ({"radius": float("nan")}, ValueError, "radius"),
        ({"radius": float("inf")}, ValueError, "radius"),
        ({"radius": "1"}, TypeError, "radius"),
        ({"k": 0}, ValueError, "k"),
        ({"k": 2.5}, TypeError, "k"),
        ({"k": True}, TypeError, "k"),
        ({"lengths": [4, 5]}, ValueError, "lengths"),
        ({"lengths": [[10]]}, ValueError, "lengths"),
        ({"lengths": [12, -2]}, ValueError, "lengths"),
        ({"num_threads": 0}, ValueError, "num_threads"),
    ],
)
def test_bad_input(kwargs, error, name):
    args = {"points": GOOD_POINTS, "normals": GOOD_NORMALS, "radius": 0.5, "k": 4, "lengths": None, **kwargs}
    with pytest.raises(error, match=name):
        geometry.ppf(**args)


def test_integer_points_and_normals_are_their_float64_values():
    """Integer arrays are converted exactly (issue 26): the oracle is the float64 call."""
    grid = np.round(GOOD_POINTS * 3)
    exact = geometry.ppf(grid, GOOD_NORMALS, 1.5, k=4)
    given = geometry.ppf(grid.astype(np.int16), GOOD_NORMALS.astype(np.int8).tolist(), 1.5, k=4)
    np.testing.assert_array_equal(given.neighbors, exact.neighbors)
    np.testing.assert_array_equal(given.features, exact.features)
    assert (exact.neighbors < len(grid)).sum() > len(grid)  # neighbours were found: the check bites
