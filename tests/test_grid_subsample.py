"""grid_subsample against a numpy float64 oracle (tests/oracles.py)."""

from __future__ import annotations

import os
import subprocess
import sys

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

import oracles
from gcnet import geometry
from strategies import POW2_VOXELS, batches, clouds


def assert_matches_oracle(result, points, voxel, lengths=None, features=None):
    exp_points, exp_lengths, exp_features = oracles.grid_subsample_batch(points, voxel, lengths, features)
    assert result.points.dtype == points.dtype
    assert result.points.shape == exp_points.shape, (result.points.shape, exp_points.shape)
    assert result.lengths.dtype == np.int64
    np.testing.assert_array_equal(result.lengths, exp_lengths)
    tol = oracles.value_tolerance(points, points.dtype)
    np.testing.assert_allclose(result.points.astype(np.float64), exp_points, rtol=0, atol=tol)
    if features is None:
        assert result.features is None
    else:
        assert result.features.dtype == np.asarray(features).dtype
        expected = exp_features if np.ndim(features) == 2 else exp_features[:, 0]
        assert result.features.shape == expected.shape
        ftol = oracles.value_tolerance(features, np.asarray(features).dtype)
        np.testing.assert_allclose(result.features.astype(np.float64), expected, rtol=0, atol=ftol)


@given(points=clouds(exact=True, max_points=60), voxel=st.sampled_from(POW2_VOXELS))
def test_exact_grid_matches_oracle(points, voxel):
    """Power-of-two voxels on float32-exact coordinates: voxel membership is unambiguous."""
    result = geometry.grid_subsample(points, voxel)
    assert_matches_oracle(result, points, voxel)


@given(points=clouds(max_points=60), voxel=st.floats(0.05, 20.0))
def test_generic_grid_matches_oracle(points, voxel):
    assume(not oracles.near_voxel_boundary(points, voxel).any())
    result = geometry.grid_subsample(points, voxel)
    assert_matches_oracle(result, points, voxel)


def test_voxel_is_defined_by_the_division_not_the_product():
    """1.75 / 0.07 rounds to just under 25 but 1.75 * (1 / 0.07) to exactly 25: the voxel is 24."""
    assert np.floor(1.75 / 0.07) == 24 and np.floor(1.75 * (1 / 0.07)) == 25
    points = np.array([[1.75, 0.0, 0.0], [24.5 * 0.07, 0.0, 0.0]])
    result = geometry.grid_subsample(points, 0.07)
    assert len(result.points) == 1  # both in voxel 24
    np.testing.assert_allclose(result.points[0], points.mean(axis=0), rtol=0, atol=1e-15)


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 400),
    voxel=st.sampled_from([0.07, 0.03, 0.05, 0.3, 0.011]) | st.floats(0.01, 3.0),
    dtype=st.sampled_from([np.float32, np.float64]),
    nudge=st.sampled_from([-1, 0, 1]),
)
def test_points_on_voxel_faces_match_oracle(seed, n, voxel, dtype, nudge):
    """Coordinates at (or one ulp off) multiples of the voxel size, as a TSDF mesh's vertices are."""
    cells = np.random.default_rng(seed).integers(-5000, 5000, (n, 3))
    points = (cells * voxel).astype(dtype)
    if nudge:
        points = np.nextafter(points, dtype(np.inf) * nudge)
    result = geometry.grid_subsample(points, voxel)
    assert_matches_oracle(result, points, voxel)


def test_points_on_voxel_faces_match_oracle_threaded():
    """Enough points for the multi-threaded path, a third of them on voxel faces."""
    rng = np.random.default_rng(5)
    voxel = 0.07
    on_faces = rng.integers(-400, 400, (40_000, 3)) * voxel
    inside = rng.uniform(-28, 28, (80_000, 3))
    points = np.concatenate([on_faces, inside])[rng.permutation(120_000)]
    for threads in (1, 2):
        result = geometry.grid_subsample(points, voxel, num_threads=threads)
        assert_matches_oracle(result, points, voxel)


@given(points=clouds(exact=True, min_points=1, max_points=50), voxel=st.sampled_from(POW2_VOXELS))
def test_output_sorted_by_zyx_and_one_row_per_voxel(points, voxel):
    result = geometry.grid_subsample(points, voxel)
    # Each barycentre lies in the convex hull of its voxel's points, so inside the voxel
    # (closed box: it may sit on the face it shares with nothing below it).
    keys = oracles.voxel_keys(points, voxel)
    occupied = {tuple(k) for k in keys}
    assert len(result.points) == len(occupied)
    expected_keys = sorted(occupied, key=lambda k: (k[2], k[1], k[0]))
    lo = np.asarray(expected_keys, dtype=np.float64) * voxel
    tol = oracles.value_tolerance(points, points.dtype)
    got = result.points.astype(np.float64)
    assert (got >= lo - tol).all() and (got <= lo + voxel + tol).all()


def test_known_answer_small():
    points = np.array(
        [
            [0.1, 0.1, 0.1],
            [0.3, 0.3, 0.3],  # same voxel (0, 0, 0) as the first
            [1.5, 0.2, 0.2],  # voxel (1, 0, 0)
            [-0.5, 0.5, 0.5],  # voxel (-1, 0, 0)
            [0.5, 0.5, 1.5],  # voxel (0, 0, 1): highest z, comes last
            [0.5, 1.5, 0.5],  # voxel (0, 1, 0)
        ]
    )
    result = geometry.grid_subsample(points, 1.0, features=np.arange(6.0))
    expected = np.array(
        [
            [-0.5, 0.5, 0.5],
            [0.2, 0.2, 0.2],
            [1.5, 0.2, 0.2],
            [0.5, 1.5, 0.5],
            [0.5, 0.5, 1.5],
        ]
    )
    np.testing.assert_allclose(result.points, expected, atol=1e-12)
    np.testing.assert_allclose(result.features, [3.0, 0.5, 2.0, 5.0, 4.0])
    np.testing.assert_array_equal(result.lengths, [5])


def test_grid_is_anchored_at_origin():
    """The same point lands in the same voxel whatever else is in the cloud."""
    a = np.array([[0.9, 0.9, 0.9], [1.1, 1.1, 1.1]])
    alone = geometry.grid_subsample(a, 1.0)
    assert len(alone.points) == 2  # 0.9 and 1.1 straddle the face at 1.0
    shifted = geometry.grid_subsample(a + 0.2, 1.0)
    assert len(shifted.points) == 1  # 1.1 and 1.3 share voxel 1


@given(points=clouds(exact=True, min_points=1, max_points=50), voxel=st.sampled_from(POW2_VOXELS), data=st.data())
def test_features_are_voxel_means(points, voxel, data):
    n = len(points)
    fdtype = data.draw(st.sampled_from([np.float32, np.float64]))
    ndim = data.draw(st.sampled_from([1, 2]))
    shape = (n,) if ndim == 1 else (n, data.draw(st.integers(1, 5)))
    feats = data.draw(hnp.arrays(fdtype, shape, elements=st.floats(-100, 100, width=32)))
    result = geometry.grid_subsample(points, voxel, features=feats)
    assert_matches_oracle(result, points, voxel, features=feats)


@given(batch=batches(exact=True, max_points=30), voxel=st.sampled_from(POW2_VOXELS))
def test_batch_equals_per_cloud_results(batch, voxel):
    points, lengths = batch
    # (features on a wholly empty batch are covered by test_empty_cloud_with_features)
    feats = np.arange(len(points) * 2, dtype=np.float64).reshape(-1, 2) if len(points) else None
    stacked = geometry.grid_subsample(points, voxel, lengths=lengths, features=feats)
    assert_matches_oracle(stacked, points, voxel, lengths=lengths, features=feats)
    assert stacked.lengths.shape == lengths.shape
    assert stacked.lengths.sum() == len(stacked.points)
    pieces = oracles.split(points, lengths)
    fpieces = oracles.split(feats, lengths) if feats is not None else [None] * len(pieces)
    parts = [geometry.grid_subsample(p, voxel, features=f) if len(p) else None for p, f in zip(pieces, fpieces)]
    np.testing.assert_array_equal(stacked.lengths, [0 if r is None else len(r.points) for r in parts])
    done = [r for r in parts if r is not None]
    if done:
        np.testing.assert_array_equal(stacked.points, np.concatenate([r.points for r in done]))
        if feats is not None:
            np.testing.assert_array_equal(stacked.features, np.concatenate([r.features for r in done]))


def test_batch_clouds_never_merge():
    """Two clouds with points in the very same voxel keep one barycentre each."""
    points = np.array([[0.1, 0.1, 0.1], [0.2, 0.2, 0.2], [0.3, 0.3, 0.3]])
    result = geometry.grid_subsample(points, 1.0, lengths=[1, 2])
    np.testing.assert_array_equal(result.lengths, [1, 1])
    np.testing.assert_allclose(result.points, [[0.1, 0.1, 0.1], [0.25, 0.25, 0.25]], atol=1e-12)


def test_empty_batch_members():
    rng = np.random.default_rng(1)
    cloud = rng.uniform(-1, 1, (50, 3))
    result = geometry.grid_subsample(cloud, 0.5, lengths=[0, 50, 0, 0])
    expected_points, _, _ = oracles.grid_subsample_cloud(cloud, 0.5)
    np.testing.assert_array_equal(result.lengths, [0, len(expected_points), 0, 0])
    np.testing.assert_allclose(result.points, expected_points, atol=1e-12)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_empty_cloud(dtype):
    result = geometry.grid_subsample(np.zeros((0, 3), dtype=dtype), 0.1)
    assert result.points.shape == (0, 3) and result.points.dtype == dtype
    np.testing.assert_array_equal(result.lengths, [0])
    assert result.features is None


@pytest.mark.parametrize("feature_shape", [(0,), (0, 4)])
def test_empty_cloud_with_features(feature_shape):
    result = geometry.grid_subsample(np.zeros((0, 3)), 0.1, features=np.zeros(feature_shape, dtype=np.float32))
    assert result.points.shape == (0, 3)
    assert result.features.shape == feature_shape and result.features.dtype == np.float32


def test_empty_batch_of_no_clouds():
    """lengths=[] describes a batch of zero clouds: lengths comes back with shape (0,)."""
    result = geometry.grid_subsample(np.zeros((0, 3)), 0.1, lengths=np.zeros(0, dtype=np.int64))
    assert result.points.shape == (0, 3)
    assert result.lengths.shape == (0,)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_dtype_preserved_and_offsets(dtype):
    rng = np.random.default_rng(7)
    points = (rng.uniform(-3, 3, (5000, 3)) + 1e5).astype(dtype)
    voxel = 0.3
    boundary = oracles.near_voxel_boundary(points, voxel)
    points = points[~boundary]
    result = geometry.grid_subsample(points, voxel)
    assert result.points.dtype == dtype
    assert_matches_oracle(result, points, voxel)


def test_threads_bitwise_identical():
    rng = np.random.default_rng(3)
    # The first cloud is large enough for every stage to split across threads (radix sort
    # included); the last one stays on the single-threaded path.
    points = rng.normal(size=(175_000, 3)) * [5, 3, 1] + [1e5, -2e5, 30]
    lengths = [140_000, 0, 35_000]
    feats = rng.normal(size=(175_000, 3)).astype(np.float32)
    one = geometry.grid_subsample(points, 0.05, lengths=lengths, features=feats, num_threads=1)
    two = geometry.grid_subsample(points, 0.05, lengths=lengths, features=feats, num_threads=2)
    assert one.points.tobytes() == two.points.tobytes()
    assert one.features.tobytes() == two.features.tobytes()
    np.testing.assert_array_equal(one.lengths, two.lengths)
    # and it is the right answer, not just a reproducible one
    assert_matches_oracle(one, points, 0.05, lengths=lengths, features=feats)


def test_runtime_granting_fewer_threads_than_asked(tmp_path):
    """OpenMP may give a parallel region fewer threads than requested (OMP_THREAD_LIMIT, nested
    regions): every stage must still cover all the work, with the same bits."""
    rng = np.random.default_rng(6)
    points = rng.uniform(-5, 5, (300_000, 3)).astype(np.float32)
    np.save(tmp_path / "points.npy", points)
    script = (
        "import numpy as np, sys; from gcnet import geometry; d = sys.argv[1]; "
        "r = geometry.grid_subsample(np.load(d + '/points.npy'), 0.02, num_threads=2); "
        "np.save(d + '/limited.npy', r.points)"
    )
    env = {**os.environ, "OMP_THREAD_LIMIT": "1"}
    subprocess.run([sys.executable, "-c", script, str(tmp_path)], env=env, check=True, timeout=120)
    expected = geometry.grid_subsample(points, 0.02, num_threads=2).points
    assert np.load(tmp_path / "limited.npy").tobytes() == expected.tobytes()


@pytest.mark.parametrize(
    "points, voxel",
    [
        (np.array([[0.0, 0.0, 0.0], [1e6, 1e6, 1e6]]), 1e-12),
        (np.array([[-1e6, 0.0, 0.0], [1e6, 0.0, 0.0]]), 1e-13),
        (np.array([[1e9, 1e9, 1e9], [1e9 + 1.0, 1e9 + 1.0, 1e9 + 1.0]]), 1e-10),
    ],
)
def test_grid_overflow_is_value_error(points, voxel):
    with pytest.raises(ValueError, match="voxel_size"):
        geometry.grid_subsample(points, voxel)


def test_large_but_valid_grid():
    """A fine grid on a small cloud far from the origin does not overflow."""
    points = np.array([[1e3, 1e3, 1e3], [1e3 + 1e-3, 1e3, 1e3]])
    result = geometry.grid_subsample(points, 1e-4)
    assert_matches_oracle(result, points, 1e-4)


def test_zero_width_features():
    """(N, 0) features are a valid (N, F) array: the result has (M, 0) features."""
    points = np.random.default_rng(2).uniform(0, 1, (5, 3))
    result = geometry.grid_subsample(points, 0.5, features=np.zeros((5, 0)))
    assert result.features.shape == (len(result.points), 0)


def test_fine_grid_uses_high_key_bits():
    """A 2e6^3-cell grid (63-bit keys) on a cloud big enough for the parallel radix sort."""
    rng = np.random.default_rng(4)
    points = rng.uniform(0, 2, (5000, 3))
    points = np.concatenate([points, points[:100]])  # some voxels with two points
    points = points[~oracles.near_voxel_boundary(points, 1e-6, tol=1e-3)]
    for threads in (1, 2):
        result = geometry.grid_subsample(points, 1e-6, num_threads=threads)
        assert_matches_oracle(result, points, 1e-6)


# ------------------------------------------------------------------------------ KPConv's cells


def assert_matches_kpconv_oracle(result, points, voxel, lengths=None, features=None):
    """KPConv's cells: the oracle takes the same float32 steps, so points match bit for bit."""
    exp_points, exp_lengths, exp_features, _ = oracles.kpconv_grid_subsample_batch(points, voxel, lengths, features)
    assert result.points.dtype == points.dtype
    np.testing.assert_array_equal(result.lengths, exp_lengths)
    np.testing.assert_array_equal(result.points, exp_points.astype(points.dtype))
    if features is not None:
        ftol = oracles.value_tolerance(features, np.asarray(features).dtype)
        np.testing.assert_allclose(result.features.reshape(len(exp_features), -1), exp_features, rtol=0, atol=ftol)


@given(batch=batches(max_points=60), voxel=st.sampled_from([0.05, 0.1, 0.07, 0.3]) | st.floats(0.01, 5.0))
def test_kpconv_cells_match_oracle(batch, voxel):
    points, lengths = batch
    feats = np.arange(len(points) * 2, dtype=np.float64).reshape(-1, 2) if len(points) else None
    result = geometry.grid_subsample(points, voxel, lengths, features=feats, cells="kpconv")
    assert_matches_kpconv_oracle(result, points, voxel, lengths, feats)


# Millimetre lattices (seed, point count, voxel, dtype), as lattice_points draws them.
LATTICES = dict(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(1, 400),
    voxel=st.sampled_from([0.025, 0.05, 0.1, 0.2]),
    dtype=st.sampled_from([np.float32, np.float64]),
)


def lattice_points(seed, n, dtype):
    return (np.random.default_rng(seed).integers(-3000, 3000, (n, 3)) / 1000.0).astype(dtype)


@given(**LATTICES)
def test_kpconv_cells_on_a_millimetre_lattice(seed, n, voxel, dtype):
    """Scans quantised to millimetres (3DMatch fragments) put many points on voxel faces, where
    only the float32 steps decide the cell."""
    points = lattice_points(seed, n, dtype)
    result = geometry.grid_subsample(points, voxel, cells="kpconv")
    assert_matches_kpconv_oracle(result, points, voxel)


def test_kpconv_cells_known_answer():
    """0.35 in float32 lies just below 7 x 0.05: the origin grid puts it in voxel 6 with 0.33,
    KPConv's float32 quotient rounds up to 7, a voxel of its own."""
    points = np.array([[0.0, 0.0, 0.0], [0.33, 0.0, 0.0], [0.35, 0.0, 0.0]], dtype=np.float32)
    assert len(geometry.grid_subsample(points, 0.05).points) == 2
    kpconv = geometry.grid_subsample(points, 0.05, cells="kpconv")
    np.testing.assert_array_equal(kpconv.points, points)


def test_kpconv_cells_of_a_far_cloud_keep_their_precision():
    """4e5 voxels from the origin float32 holds 4 mm: the kernel moves such a cloud by whole
    voxels first, so its cells are those of the same cloud near the origin and its
    barycentres keep micrometres."""
    rng = np.random.default_rng(4)
    voxel = 0.25
    near = rng.uniform(-3, 3, (5000, 3))
    assert not oracles.near_voxel_boundary(near, voxel, tol=1e-5).any()
    offset = np.array([4e5, -8e5, 1e5]) * voxel  # whole voxels
    far = geometry.grid_subsample(near + offset, voxel, cells="kpconv")
    here = geometry.grid_subsample(near, voxel, cells="kpconv")
    np.testing.assert_array_equal(far.lengths, here.lengths)
    exact, _, _ = oracles.grid_subsample_cloud(near, voxel)
    np.testing.assert_allclose(far.points - offset, exact, rtol=0, atol=2e-6)
    np.testing.assert_allclose(here.points, exact, rtol=0, atol=2e-6)


def test_kpconv_cells_threads_bitwise_identical():
    rng = np.random.default_rng(6)
    points = (rng.integers(-4000, 4000, (150_000, 3)) / 1000.0).astype(np.float32)
    one = geometry.grid_subsample(points, 0.05, [100_000, 50_000], cells="kpconv", num_threads=1)
    two = geometry.grid_subsample(points, 0.05, [100_000, 50_000], cells="kpconv", num_threads=2)
    assert one.points.tobytes() == two.points.tobytes()
    assert_matches_kpconv_oracle(one, points, 0.05, [100_000, 50_000])


def test_unknown_cells_is_value_error():
    with pytest.raises(ValueError, match="cells"):
        geometry.grid_subsample(np.zeros((3, 3)), 0.1, cells="corner")


# ------------------------------------------------------------------------------ row orders


def first_point_order(inverse, m) -> np.ndarray:
    """The rows of a sorted result put in the order of their voxels' first input points: the
    oracle of order="first" (``inverse`` = the sorted row of each input point)."""
    first = np.full(m, np.iinfo(np.int64).max)
    np.minimum.at(first, inverse, np.arange(len(inverse)))
    return np.argsort(first, kind="stable")  # within a cloud; clouds keep their block


def assert_permutation_of_sorted(result, sorted_result):
    """Same voxels, bit for bit (barycentre with its features), only in another order within
    each cloud."""
    np.testing.assert_array_equal(result.lengths, sorted_result.lengths)
    assert result.points.dtype == sorted_result.points.dtype
    start = 0
    for n in np.asarray(result.lengths).tolist():
        rows = [np.asarray(r.points[start:start + n], dtype=np.float64) for r in (result, sorted_result)]
        if sorted_result.features is not None:
            rows = [np.c_[p, r.features[start:start + n]] for p, r in zip(rows, (result, sorted_result))]
        got, want = (r[np.lexsort(r.T[::-1])] for r in rows)
        assert got.tobytes() == want.tobytes()
        start += n


@given(batch=batches(max_points=60, offsets=(0.0,)), voxel=st.sampled_from([0.05, 0.3, 1.0, 2.5]))
def test_first_point_order_matches_oracle(batch, voxel):
    """order="first", both cells: the sorted voxels, in the order of each voxel's first point."""
    points, lengths = batch
    feats = np.arange(len(points) * 2, dtype=np.float64).reshape(-1, 2) if len(points) else None
    cells_to_check = ["kpconv"] + ([] if oracles.near_voxel_boundary(points, voxel).any() else ["origin"])
    for cells in cells_to_check:
        ordered = geometry.grid_subsample(points, voxel, lengths, features=feats, cells=cells, order="first")
        plain = geometry.grid_subsample(points, voxel, lengths, features=feats, cells=cells)
        if cells == "kpconv":
            inverse = oracles.kpconv_grid_subsample_batch(points, voxel, lengths)[3]
        else:
            starts = np.concatenate([[0], np.cumsum(plain.lengths)[:-1]]).astype(np.int64)
            inverse = np.concatenate([np.zeros(0, dtype=np.int64)] + [
                start + np.unique(oracles.voxel_keys(rows, voxel)[:, ::-1], axis=0, return_inverse=True)[1].reshape(-1)
                for rows, start in zip(oracles.split(points, lengths), starts) if len(rows)
            ])
        order = first_point_order(inverse, len(plain.points))
        np.testing.assert_array_equal(ordered.lengths, plain.lengths)
        np.testing.assert_array_equal(ordered.points, plain.points[order])
        if feats is not None:
            np.testing.assert_array_equal(ordered.features, plain.features[order])


def test_first_point_order_keeps_a_voxelised_cloud_as_it_is():
    """A cloud with one point per voxel (a voxelised fragment) comes back in its own order."""
    rng = np.random.default_rng(11)
    cells = rng.permutation(np.stack(np.meshgrid(*[np.arange(30)] * 3, indexing="ij"), -1).reshape(-1, 3))[:5000]
    points = ((cells + rng.uniform(0.1, 0.9, cells.shape)) * 0.025).astype(np.float32)
    result = geometry.grid_subsample(points, 0.025, [3000, 2000], order="first")
    np.testing.assert_array_equal(result.points, points)
    assert not np.array_equal(geometry.grid_subsample(points, 0.025, [3000, 2000]).points, points)


@given(**LATTICES)
def test_kpconv_order_is_a_permutation_of_the_sorted_voxels(seed, n, voxel, dtype):
    """order="kpconv" (libstdc++'s hash-map order, which has no independent oracle here: the
    release's own rows in tests/test_reference_pipeline.py are its check) gives the very voxels,
    barycentres and features of the sorted order, bit for bit, only permuted within each cloud."""
    points = lattice_points(seed, n, dtype)
    lengths = [n // 3, n - n // 3]
    feats = np.random.default_rng(seed).normal(size=(n, 3))
    ordered = geometry.grid_subsample(points, voxel, lengths, features=feats, cells="kpconv", order="kpconv")
    assert_permutation_of_sorted(ordered, geometry.grid_subsample(points, voxel, lengths, features=feats,
                                                                  cells="kpconv"))
    if n > 50:  # not the sorted order itself
        plain = geometry.grid_subsample(points, voxel, lengths, cells="kpconv")
        assert not np.array_equal(ordered.points, plain.points)


def test_kpconv_order_is_the_releases_on_the_fixture():
    """Each coarser level of the GCNet release's batch is grid_subsample(order="kpconv") of the
    level below it, row for row (source and target clouds), with the release's barycentres."""
    reference_fixture = pytest.importorskip("reference_fixture")
    inputs = reference_fixture.inputs()
    for l in range(1, reference_fixture.NUM_LEVELS):
        finer = inputs[f"points_l{l - 1}"]
        lengths = inputs[f"stacked_lengths_l{l - 1}"].astype(np.int64)
        result = geometry.grid_subsample(finer, 0.025 * 2**l, lengths, cells="kpconv", order="kpconv")
        np.testing.assert_array_equal(result.lengths, inputs[f"stacked_lengths_l{l}"])
        np.testing.assert_array_equal(result.points, inputs[f"points_l{l}"])


@pytest.mark.parametrize("cells, order", [("origin", "first"), ("kpconv", "first"), ("kpconv", "kpconv")])
def test_row_orders_threads_bitwise_identical(cells, order):
    rng = np.random.default_rng(8)
    points = (rng.integers(-4000, 4000, (150_000, 3)) / 1000.0).astype(np.float32)
    feats = rng.normal(size=(150_000, 2))
    one = geometry.grid_subsample(points, 0.05, [100_000, 50_000], feats, cells=cells, order=order, num_threads=1)
    two = geometry.grid_subsample(points, 0.05, [100_000, 50_000], feats, cells=cells, order=order, num_threads=2)
    assert one.points.tobytes() == two.points.tobytes()
    assert one.features.tobytes() == two.features.tobytes()
    assert_permutation_of_sorted(one, geometry.grid_subsample(points, 0.05, [100_000, 50_000], feats, cells=cells))


def test_bad_orders_are_value_errors():
    with pytest.raises(ValueError, match="order"):
        geometry.grid_subsample(np.zeros((3, 3)), 0.1, order="hash")
    with pytest.raises(ValueError, match='cells="kpconv"'):
        geometry.grid_subsample(np.zeros((3, 3)), 0.1, order="kpconv")
