"""kpconv_pyramid against the composition of the public kernels and the numpy/scipy oracles."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy.spatial import cKDTree

import oracles
from gcnet import geometry
from strategies import batches


def assert_rows_equal_where_clear(got, expected, queries, supports, radius, query_lengths, support_lengths):
    """Exact equality except on rows that float32 re-centring may legitimately change."""
    assert got.shape == expected.shape, (got.shape, expected.shape)
    differ = ~(got == expected).all(axis=1)
    if not differ.any():
        return
    amb = oracles.ambiguous_rows(
        queries, supports, expected, radius, query_lengths=query_lengths, support_lengths=support_lengths
    )
    unexplained = np.flatnonzero(differ & ~amb)
    assert unexplained.size == 0, (
        f"{unexplained.size} rows differ from radius_neighbors, e.g. row {unexplained[0]}: "
        f"{got[unexplained[0]]} vs {expected[unexplained[0]]}"
    )


def assert_same_pyramid(p32, p64):
    """A float32 input and its exact float64 copy: only the dtype of the points may differ."""
    assert p32.num_levels == p64.num_levels
    for l in range(p32.num_levels):
        assert p32.points[l].dtype == np.float32
        np.testing.assert_array_equal(p32.points[l], p64.points[l].astype(np.float32))
        np.testing.assert_array_equal(p32.lengths[l], p64.lengths[l])
        np.testing.assert_array_equal(p32.neighbors[l], p64.neighbors[l])
    for l in range(p32.num_levels - 1):
        np.testing.assert_array_equal(p32.parents[l], p64.parents[l])
        np.testing.assert_array_equal(p32.subsampling[l], p64.subsampling[l])
        np.testing.assert_array_equal(p32.upsampling[l], p64.upsampling[l])
    assert p32.voxel_sizes == p64.voxel_sizes and p32.radii == p64.radii


def check_pyramid(points, lengths, first_voxel, num_levels, conv_radius, limits, upsample=1):
    """Check every part of the pyramid; returns the pyramid of ``points`` (in its dtype).

    float32 inputs: the returned float32 points are rounded (8 mm at 1e5 m), so the composition
    is checked exactly on the float64 copy of the same values, and the float32 pyramid must be
    that pyramid with its points rounded.
    """
    pyramid = geometry.kpconv_pyramid(
        points, lengths, first_voxel, num_levels, conv_radius, limits, upsample_neighbors=upsample
    )
    if points.dtype == np.float32:
        p64 = check_pyramid(points.astype(np.float64), lengths, first_voxel, num_levels, conv_radius, limits, upsample)
        assert_same_pyramid(pyramid, p64)
        return pyramid
    L = num_levels
    limits = [None] * L if limits is None else [None if v in (None, 0) else v for v in limits]
    batch = 1 if lengths is None else len(lengths)
    assert pyramid.num_levels == L
    assert len(pyramid.points) == len(pyramid.lengths) == len(pyramid.neighbors) == L
    assert len(pyramid.subsampling) == len(pyramid.upsampling) == L - 1
    np.testing.assert_allclose(pyramid.voxel_sizes, [first_voxel * 2.0**l for l in range(L)], rtol=1e-15)
    np.testing.assert_allclose(pyramid.radii, [first_voxel * conv_radius * 2.0**l for l in range(L)], rtol=1e-15)

    assert len(pyramid.parents) == L - 1
    for l in range(L):
        pts, lens = pyramid.points[l], np.asarray(pyramid.lengths[l])
        assert pts.dtype == points.dtype and pts.shape[1] == 3
        assert lens.shape == (batch,) and lens.sum() == len(pts)
        # level 0 == grid_subsample(input) on the origin grid; level l == grid_subsample(level l - 1)
        # in KPConv's cells
        source, source_lengths = (points, lengths) if l == 0 else (pyramid.points[l - 1], pyramid.lengths[l - 1])
        voxel = first_voxel * 2**l
        cells = "origin" if l == 0 else "kpconv"
        expected = geometry.grid_subsample(source, voxel, lengths=source_lengths, cells=cells)
        np.testing.assert_array_equal(lens, expected.lengths)
        np.testing.assert_array_equal(pts, expected.points)
        # ... and the numpy oracle on the same input
        if l == 0:
            exp_pts, exp_lens, _ = oracles.grid_subsample_batch(source, voxel, source_lengths)
            np.testing.assert_allclose(pts, exp_pts, rtol=0, atol=oracles.value_tolerance(source, points.dtype))
        else:
            # the oracle's float32 steps are the kernel's: the same bits
            exp_pts, exp_lens, _, inverse = oracles.kpconv_grid_subsample_batch(source, voxel, source_lengths)
            np.testing.assert_array_equal(pts, exp_pts.astype(points.dtype))
            # parents: the voxel each finer point was averaged into
            parents = pyramid.parents[l - 1]
            assert parents.dtype == np.int64 and parents.shape == (len(source),)
            np.testing.assert_array_equal(parents, inverse)
        np.testing.assert_array_equal(lens, exp_lens)

    for l in range(L):
        pts, lens, radius, limit = pyramid.points[l], pyramid.lengths[l], pyramid.radii[l], limits[l]
        nb = pyramid.neighbors[l]
        oracles.check_neighbor_lists(pts, pts, nb, radius, limit=limit, query_lengths=lens, support_lengths=lens)
        public = geometry.radius_neighbors(pts, pts, radius, limit, lens, lens)
        if l == 0:
            np.testing.assert_array_equal(nb, public)
        else:
            assert_rows_equal_where_clear(nb, public, pts, pts, radius, lens, lens)
        if l + 1 == L:
            continue
        coarse, coarse_lens = pyramid.points[l + 1], pyramid.lengths[l + 1]
        # pooling: level-l neighbours of each level-(l+1) point within radii[l]
        sub = pyramid.subsampling[l]
        oracles.check_neighbor_lists(
            coarse, pts, sub, radius, limit=limit, query_lengths=coarse_lens, support_lengths=lens
        )
        public = geometry.radius_neighbors(coarse, pts, radius, limit, coarse_lens, lens)
        assert_rows_equal_where_clear(sub, public, coarse, pts, radius, coarse_lens, lens)
        # upsampling: nearest level-(l+1) points of each level-l point within 2 radii[l]
        up = pyramid.upsampling[l]
        assert up.shape == (len(pts), upsample)
        oracles.check_neighbor_lists(
            pts, coarse, up, 2 * radius, limit=upsample, query_lengths=lens, support_lengths=coarse_lens
        )
        index, first, second = oracles.nearest_in_cloud(pts, coarse, lens, coarse_lens)
        if conv_radius >= math.sqrt(3):
            # a level-l point is within sqrt(3) coarse voxels of its own coarse barycentre
            assert (up[:, 0] != len(coarse)).all(), "a point lost its coarse parent"
        has = up[:, 0] != len(coarse)
        eps = oracles.search_eps(pts, coarse, lens, coarse_lens)
        got = np.linalg.norm(
            np.asarray(coarse, np.float64)[up[has, 0]] - np.asarray(pts, np.float64)[has], axis=1
        )
        np.testing.assert_allclose(got, first[has], rtol=0, atol=eps)
        clear = has & (second - first > eps)
        np.testing.assert_array_equal(up[clear, 0], index[clear])
    return pyramid


def synthetic_batch(rng, sizes, offsets):
    clouds = []
    for n, off in zip(sizes, offsets):
        # a wavy floor plus a wall: surfaces like a scan
        m = n // 2
        floor = np.c_[rng.uniform(0, 2, (m, 2)), 0.05 * np.sin(5 * rng.uniform(0, 2, m))]
        wall = np.c_[rng.uniform(0, 2, n - m), np.zeros(n - m), rng.uniform(0, 1, n - m)]
        clouds.append(np.concatenate([floor, wall]) + off)
    return np.concatenate(clouds).reshape(-1, 3), np.array(sizes, dtype=np.int64)


@pytest.mark.parametrize("limits", [[20, 18, 16], None, [None, 12, 0]])
def test_synthetic_batch(limits):
    rng = np.random.default_rng(10)
    points, lengths = synthetic_batch(rng, [6000, 0, 4000], [(0, 0, 0), (0, 0, 0), (1e5, -2e5, 10.0)])
    check_pyramid(points, lengths, 0.05, 3, 2.5, limits)


def test_upsample_neighbors_columns():
    rng = np.random.default_rng(11)
    points, lengths = synthetic_batch(rng, [5000, 3000], [(0, 0, 0), (0.5, 0.5, 0)])
    pyramid = check_pyramid(points, lengths, 0.04, 3, 2.5, [25, 25, 25], upsample=4)
    for up in pyramid.upsampling:
        assert up.shape[1] == 4


def test_single_cloud_float32():
    rng = np.random.default_rng(12)
    points, _ = synthetic_batch(rng, [8000], [(3.0, -4.0, 1.0)])
    check_pyramid(points.astype(np.float32), None, 0.05, 4, 2.5, [30, 30, 30, 30])


def test_level_zero_is_idempotent_on_a_subsampled_cloud():
    rng = np.random.default_rng(13)
    raw = rng.uniform(0, 2, (20000, 3))
    sub = geometry.grid_subsample(raw, 0.1).points
    pyramid = geometry.kpconv_pyramid(sub, None, 0.1, 1, 2.5)
    np.testing.assert_array_equal(pyramid.points[0], sub)


@given(
    batch=batches(max_points=60, max_clouds=3, offsets=(0.0, 1e5)),
    first_voxel=st.sampled_from([0.25, 0.5, 1.0, 2.0]),
    num_levels=st.integers(1, 4),
    conv_radius=st.sampled_from([1.0, 1.5, 2.5, 3.0]),
    data=st.data(),
)
def test_small_pyramids(batch, first_voxel, num_levels, conv_radius, data):
    points, lengths = batch
    limits = data.draw(st.lists(st.one_of(st.none(), st.integers(1, 12)), min_size=num_levels, max_size=num_levels))
    upsample = data.draw(st.integers(1, 3))
    check_pyramid(points, lengths, first_voxel, num_levels, conv_radius, limits, upsample)


def test_a_3dmatch_like_pair(scan_pair):
    """A pair of 2.5 cm fragments (conftest's `scan_pair`: synthetic everywhere, the real 3DMatch
    pair where ../shared/data is) with the 3DMatch configuration's levels and limits."""
    source, target = scan_pair
    points = np.concatenate([source, target])
    lengths = np.array([len(source), len(target)])
    limits = [38, 36, 35, 38]
    assert points.dtype == np.float32
    # (check_pyramid checks the float64 copy exactly and the float32 pyramid against it)
    p32 = check_pyramid(points, lengths, 0.025, 4, 2.5, limits)
    for l in range(4):
        assert p32.neighbors[l].shape == (len(p32.points[l]), limits[l])
    for l in range(3):
        assert p32.subsampling[l].shape == (len(p32.points[l + 1]), limits[l])
        assert p32.upsampling[l].shape == (len(p32.points[l]), 1)
    # level 0 of the float32 input against the public kernel on the float32 input
    level0 = geometry.grid_subsample(points, 0.025, lengths=lengths)
    np.testing.assert_array_equal(p32.points[0], level0.points)
    # sizes shrink level by level, each cloud keeps points at every level
    sizes = [len(p) for p in p32.points]
    assert all(a > b for a, b in zip(sizes, sizes[1:]))
    assert all((np.asarray(lens) > 0).all() for lens in p32.lengths)


def test_lengths_none_is_one_cloud():
    rng = np.random.default_rng(14)
    points, _ = synthetic_batch(rng, [3000], [(0, 0, 0)])
    a = geometry.kpconv_pyramid(points, None, 0.05, 3, 2.5, [20, 20, 20])
    b = geometry.kpconv_pyramid(points, [len(points)], 0.05, 3, 2.5, [20, 20, 20])
    for x, y in zip(a.points + a.neighbors + a.subsampling + a.upsampling, b.points + b.neighbors + b.subsampling + b.upsampling):
        np.testing.assert_array_equal(x, y)
    np.testing.assert_array_equal(a.lengths[1], [len(a.points[1])])


def test_empty_batch_of_no_clouds():
    """lengths=[] on an empty cloud is a batch of zero clouds: every level's lengths is (0,)."""
    pyramid = geometry.kpconv_pyramid(np.zeros((0, 3)), np.zeros(0, dtype=np.int64), 0.1, 2, 2.5)
    assert [np.asarray(lens).shape for lens in pyramid.lengths] == [(0,), (0,)]


# ------------------------------------------------------------------------------ the releases' pyramid


def check_release_pyramid(points, lengths, first_voxel, num_levels, conv_radius, limits, upsample=1, threads=None):
    """row_order="kpconv", search="kpconv": the composition of the public kernels in those modes
    (grid_subsample(order="first") at level 0, grid_subsample(cells="kpconv", order="kpconv")
    level by level, radius_neighbors(search="kpconv") for every list), bit for bit; the same
    voxels as the default pyramid; parents naming the voxel of each finer point."""
    pyramid = geometry.kpconv_pyramid(points, lengths, first_voxel, num_levels, conv_radius, limits,
                                      upsample_neighbors=upsample, row_order="kpconv", search="kpconv",
                                      num_threads=threads)
    plain = geometry.kpconv_pyramid(points, lengths, first_voxel, num_levels, conv_radius, limits,
                                    upsample_neighbors=upsample)
    limits = [None] * num_levels if limits is None else [None if v in (None, 0) else v for v in limits]
    for l in range(num_levels):
        pts, lens = pyramid.points[l], np.asarray(pyramid.lengths[l])
        np.testing.assert_array_equal(lens, plain.lengths[l])
        if l == 0:
            expected = geometry.grid_subsample(points, first_voxel, lengths, order="first")
        else:
            expected = geometry.grid_subsample(pyramid.points[l - 1], first_voxel * 2**l, pyramid.lengths[l - 1],
                                               cells="kpconv", order="kpconv")
        np.testing.assert_array_equal(pts, expected.points)
        np.testing.assert_array_equal(lens, expected.lengths)
        # the default pyramid's voxels (barycentres summed in another order: float rounding)
        tol = 1e-6 * max(1.0, float(np.abs(points).max(initial=0.0)))
        for a, b in zip(np.split(pts, np.cumsum(lens)[:-1]), np.split(plain.points[l], np.cumsum(lens)[:-1])):
            if len(a) == 0:
                continue
            distance, match = cKDTree(np.asarray(b, np.float64)).query(np.asarray(a, np.float64))
            assert distance.max() <= tol and len(np.unique(match)) == len(match)
        r = pyramid.radii[l]
        np.testing.assert_array_equal(
            pyramid.neighbors[l], geometry.radius_neighbors(pts, pts, r, limits[l], lens, lens, search="kpconv"))
        if l + 1 == num_levels:
            continue
        coarse, coarse_lens = pyramid.points[l + 1], pyramid.lengths[l + 1]
        np.testing.assert_array_equal(
            pyramid.subsampling[l],
            geometry.radius_neighbors(coarse, pts, r, limits[l], coarse_lens, lens, search="kpconv"))
        columns = upsample if limits[l] is None else min(upsample, limits[l])
        np.testing.assert_array_equal(
            pyramid.upsampling[l],
            geometry.radius_neighbors(pts, coarse, 2 * r, columns, lens, coarse_lens, search="kpconv"))
        # parents: each coarse row is the barycentre of the finer points sent to it
        parents = pyramid.parents[l]
        assert parents.dtype == np.int64 and parents.shape == (len(pts),)
        counts = np.bincount(parents, minlength=len(coarse))
        assert (counts > 0).all()
        means = np.stack([np.bincount(parents, weights=np.asarray(pts, np.float64)[:, d], minlength=len(coarse))
                          for d in range(3)], axis=1) / counts[:, None]
        np.testing.assert_allclose(means, coarse, rtol=0, atol=tol)
    return pyramid


@pytest.mark.parametrize("limits", [[20, 18, 16], None, [None, 12, 0]])
def test_release_pyramid_of_a_synthetic_batch(limits):
    rng = np.random.default_rng(20)
    points, lengths = synthetic_batch(rng, [6000, 0, 4000], [(0, 0, 0), (0, 0, 0), (3.0, -2.0, 1.0)])
    check_release_pyramid(points, lengths, 0.05, 3, 2.5, limits, upsample=2)


@given(
    batch=batches(max_points=60, max_clouds=3, offsets=(0.0,)),
    first_voxel=st.sampled_from([0.25, 0.5, 1.0]),
    num_levels=st.integers(1, 4),
    data=st.data(),
)
def test_small_release_pyramids(batch, first_voxel, num_levels, data):
    points, lengths = batch
    limits = data.draw(st.lists(st.one_of(st.none(), st.integers(1, 12)), min_size=num_levels, max_size=num_levels))
    check_release_pyramid(points, lengths, first_voxel, num_levels, 2.5, limits, data.draw(st.integers(1, 3)))


def test_release_pyramid_of_a_3dmatch_like_pair_at_any_thread_count(scan_pair):
    source, target = scan_pair
    points = np.concatenate([source, target])
    lengths = np.array([len(source), len(target)])
    one = check_release_pyramid(points, lengths, 0.025, 4, 2.5, [38, 36, 35, 38], threads=1)
    two = geometry.kpconv_pyramid(points, lengths, 0.025, 4, 2.5, [38, 36, 35, 38], row_order="kpconv",
                                  search="kpconv", num_threads=2)
    for a, b in zip(one.points + one.neighbors + one.subsampling + one.upsampling + one.parents,
                    two.points + two.neighbors + two.subsampling + two.upsampling + two.parents):
        assert a.tobytes() == b.tobytes()
    # A voxelised fragment keeps its file order: level 0 is the input, except that points sharing
    # a 2.5 cm cell (numpy: floor(p / voxel)) become their barycentre, in the row of the first.
    # The real fragments have no such points; the synthetic source has one pair, a voxel
    # centroid of its generator lying on a cell face once rounded to float32.
    expected = []
    for cloud in (source, target):
        cloud = np.asarray(cloud, dtype=np.float64)
        _, first, inverse = np.unique(oracles.voxel_keys(cloud, 0.025), axis=0, return_index=True,
                                      return_inverse=True)
        inverse = inverse.reshape(-1)
        sums = np.stack([np.bincount(inverse, weights=cloud[:, d]) for d in range(3)], axis=1)
        expected.append((sums / np.bincount(inverse)[:, None])[np.argsort(first)])
    expected = np.concatenate(expected)
    assert len(one.points[0]) == len(expected) >= len(points) - 5
    np.testing.assert_allclose(one.points[0], expected, rtol=0, atol=1e-6)
    if len(expected) == len(points):  # the real pair: exactly the file's rows
        np.testing.assert_array_equal(one.points[0], points)


def test_row_order_and_search_are_independent_options():
    rng = np.random.default_rng(21)
    points, lengths = synthetic_batch(rng, [3000, 2000], [(0, 0, 0), (1, 1, 0)])
    rows = geometry.kpconv_pyramid(points, lengths, 0.05, 3, 2.5, [20, 20, 20], row_order="kpconv")
    search = geometry.kpconv_pyramid(points, lengths, 0.05, 3, 2.5, [20, 20, 20], search="kpconv")
    both = geometry.kpconv_pyramid(points, lengths, 0.05, 3, 2.5, [20, 20, 20], row_order="kpconv", search="kpconv")
    plain = geometry.kpconv_pyramid(points, lengths, 0.05, 3, 2.5, [20, 20, 20])
    for l in range(3):
        np.testing.assert_array_equal(rows.points[l], both.points[l])
        np.testing.assert_array_equal(search.points[l], plain.points[l])
        np.testing.assert_array_equal(
            search.neighbors[l],
            geometry.radius_neighbors(plain.points[l], plain.points[l], plain.radii[l], 20, plain.lengths[l],
                                      plain.lengths[l], search="kpconv"))
        np.testing.assert_array_equal(
            rows.neighbors[l],
            geometry.radius_neighbors(rows.points[l], rows.points[l], rows.radii[l], 20, rows.lengths[l],
                                      rows.lengths[l]))


def test_bad_row_order_or_search_is_value_error():
    points = np.zeros((4, 3))
    with pytest.raises(ValueError, match="row_order"):
        geometry.kpconv_pyramid(points, None, 0.1, 2, 2.5, row_order="hash")
    with pytest.raises(ValueError, match="search"):
        geometry.kpconv_pyramid(points, None, 0.1, 2, 2.5, search="nanoflann")
