"""estimate_normals(neighborhood="open3d"): Open3D's own neighbourhoods and normals.

Checked against Open3D itself on the 3DMatch pair of the GCNet fixture and on voxelised
synthetic clouds where many points tie at the k-th distance (which tied point enters a
neighbourhood is what nanoflann's tree decides). Neighbourhoods must be Open3D's (index and
order) on >= 99.99 % of rows; normals within 1e-5, sign included, except on degenerate rows:
where the two smallest eigenvalues of the covariance coincide (collinear neighbourhoods) every
unit vector of a plane is an eigenvector and only Open3D's exact arithmetic picks the same one,
so those rows are only checked to be such an eigenvector. (On x86-64 builds every row comes
out bit for bit; this file does not rely on it.)
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from gcnet import _native, geometry


def open3d():
    """Open3D, or a skip for the tests that compare against it."""
    return pytest.importorskip("open3d")


DATA = Path(__file__).resolve().parents[2] / "shared" / "data"
PAIR = DATA / "pairs" / "3dmatch-redkitchen-6-0"
FIXTURE = DATA / "reference-gcnet-3dmatch" / "reference_inputs.npz"

MIN_SAME_ROWS = 0.9999
TOLERANCE = 1e-5
DEGENERATE_GAP = 1e-9  # (lambda_1 - lambda_0) / lambda_2 below this: no unique normal


def open3d_normals(points, k, radius, view):
    o3d = open3d()
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    param = (
        o3d.geometry.KDTreeSearchParamKNN(k) if radius is None else o3d.geometry.KDTreeSearchParamHybrid(radius, k)
    )
    cloud.estimate_normals(param, fast_normal_computation=False)
    if view is not None:
        cloud.orient_normals_towards_camera_location(np.asarray(view, dtype=np.float64))
    return np.asarray(cloud.normals)


def open3d_neighbors(points, k, radius):
    """Each point's neighbourhood from Open3D's KDTreeFlann, in its order."""
    o3d = open3d()
    pts = np.asarray(points, dtype=np.float64)
    tree = o3d.geometry.KDTreeFlann(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))
    if radius is None:
        return [np.asarray(tree.search_knn_vector_3d(p, k)[1]) for p in pts]
    return [np.asarray(tree.search_hybrid_vector_3d(p, radius, k)[1]) for p in pts]


def our_neighbors(points, k, radius, lengths=None, num_threads=0):
    indices, counts = _native.open3d_hybrid_neighbors(
        np.asarray(points, dtype=np.float64), lengths, k, 0.0 if radius is None else radius, num_threads
    )
    return [indices[i, : counts[i]] for i in range(len(indices))], indices, counts


def eigen_gaps(points, rows):
    """(lambda_1 - lambda_0) / lambda_2 of each neighbourhood's covariance (inf below 3 points)."""
    gaps = np.full(len(rows), np.inf)
    for i, row in enumerate(rows):
        if len(row) >= 3:
            w = np.linalg.eigvalsh(np.cov(points[row].T, bias=True))
            gaps[i] = (w[1] - w[0]) / max(w[2], np.finfo(float).tiny)
    return gaps


def check_against_open3d(points, k, radius, view):
    """The comparison every test makes; returns the number of degenerate rows."""
    pts = np.asarray(points, dtype=np.float64)
    reference_rows = open3d_neighbors(pts, k, radius)
    ours, _, _ = our_neighbors(pts, k, radius)
    same_order = np.array([np.array_equal(a, b) for a, b in zip(ours, reference_rows)])
    same_set = np.array([len(a) == len(b) and set(a) == set(b) for a, b in zip(ours, reference_rows)])
    assert same_set.mean() >= MIN_SAME_ROWS, f"{(~same_set).sum()} of {len(pts)} neighbourhoods differ"
    assert same_order.mean() >= MIN_SAME_ROWS, f"{(~same_order).sum()} of {len(pts)} neighbourhoods out of order"

    expected = open3d_normals(pts, k, radius, view)
    normals = geometry.estimate_normals(pts, k, radius, view, neighborhood="open3d")
    assert normals.dtype == np.float64 and normals.shape == pts.shape
    gaps = eigen_gaps(pts, reference_rows)
    degenerate = gaps < DEGENERATE_GAP
    close = np.abs(normals - expected).max(axis=1) <= TOLERANCE
    off = np.flatnonzero(~close & ~degenerate & same_set)
    assert off.size == 0, f"{off.size} normals differ from Open3D's, e.g. row {off[:5]}"
    # Degenerate rows: still a unit eigenvector of the smallest eigenvalue.
    for i in np.flatnonzero(degenerate & ~close):
        cov = np.cov(pts[reference_rows[i]].T, bias=True)
        w = np.linalg.eigvalsh(cov)
        n = normals[i]
        assert abs(np.linalg.norm(n) - 1) < 1e-9
        assert n @ cov @ n - w[0] <= DEGENERATE_GAP * w[2] + 1e-15
    return int(degenerate.sum())


def voxelised_cloud(seed, offset=(1.3, -0.7, 2.1), voxel=0.025):
    """Integer-grid points times the voxel: two walls and a floor (jitter-free planes), a line,
    a random blob and a few lonely points, in random order: a great many distance ties."""
    rng = np.random.default_rng(seed)
    g = np.stack(np.meshgrid(np.arange(40), np.arange(40), indexing="ij"), -1).reshape(-1, 2)
    floor = np.c_[g, np.zeros(len(g))]
    wall = np.c_[np.zeros(len(g)), g]
    back = np.c_[g[:, 0], np.full(len(g), 39), g[:, 1]]
    line = np.c_[np.arange(60), np.full(60, 20), np.full(60, 20)]
    blob = rng.integers(0, 40, (3000, 3))
    lonely = np.array([[80, 80, 80], [80, 81, 80], [90, 90, 90], [95, 60, 70]])
    pts = np.unique(np.concatenate([floor, wall, back, line, blob, lonely]), axis=0)
    return pts[rng.permutation(len(pts))] * voxel + np.asarray(offset)


@pytest.mark.parametrize(
    "seed, offset",
    [(0, (1.3, -0.7, 2.1)), (1, (0.0, 0.0, 0.0)), (2, (1000.0, 2000.0, -500.0))],
)
@pytest.mark.parametrize("k, radius", [(30, 0.1), (30, 0.06), (10, None)])
def test_voxelised_clouds_match_open3d(seed, offset, k, radius):
    pts = voxelised_cloud(seed, offset)
    degenerate = check_against_open3d(pts, k, radius, view=(0.5, 0.5, 3.0))
    assert degenerate < 0.01 * len(pts)


def exact_knn_by_index(queries, points, k, radius):
    """The k nearest within the (strict) radius, ties broken by lowest index, in float64."""
    rows = []
    for start in range(0, len(queries), 512):
        q = queries[start : start + 512]
        diff = q[:, None, :] - points[None, :, :]
        d2 = diff[..., 0] ** 2 + diff[..., 1] ** 2 + diff[..., 2] ** 2
        order = np.argsort(d2, axis=1, kind="stable")[:, :k]
        for i, row in enumerate(order):
            rows.append(row[d2[i, row] < radius * radius])
    return rows


def test_voxelised_cloud_ties_decide_the_neighbourhoods():
    """Exact k nearest with ties broken by index differs from Open3D on many rows of these
    clouds: the tests above do exercise nanoflann's tie-breaking."""
    pts = voxelised_cloud(0)
    reference_rows = open3d_neighbors(pts, 30, 0.1)[::5]
    by_index = exact_knn_by_index(pts[::5], pts, 30, 0.1)
    differ = sum(set(a) != set(b) for a, b in zip(reference_rows, by_index))
    assert differ > 0.05 * len(by_index)


def test_fewer_than_three_neighbours_get_open3ds_fallback():
    # Open3D gives such points the identity covariance, whose first eigenvector is (1, 0, 0).
    pts = np.array([[0.0, 0, 0], [1e-3, 0, 0], [5, 5, 5], [9, 9, 9], [-3, 1, 2]])
    normals = geometry.estimate_normals(pts, 30, 0.01, neighborhood="open3d")
    np.testing.assert_array_equal(normals, np.tile([1.0, 0, 0], (5, 1)))
    oriented = geometry.estimate_normals(pts, 30, 0.01, orient_towards=(0, 0, 0), neighborhood="open3d")
    np.testing.assert_array_equal(oriented, open3d_normals(pts, 30, 0.01, (0, 0, 0)))
    np.testing.assert_array_equal(oriented[:, 0], [1, -1, -1, -1, 1])


def test_radius_is_strict():
    # Points exactly `radius` apart are not neighbours in Open3D's hybrid search.
    pts = np.c_[np.arange(10) * 0.25, np.zeros(10), np.zeros(10)]
    rows, _, counts = our_neighbors(pts, 5, 0.25)
    np.testing.assert_array_equal(counts, np.ones(10))
    assert [list(r) for r in rows] == [[i] for i in range(10)]


def test_batch_is_per_cloud():
    a = voxelised_cloud(3)
    b = voxelised_cloud(4, offset=(0.2, 0.1, 0.0))  # overlapping the first
    stacked = np.concatenate([a, b])
    lengths = [len(a), 0, len(b)]
    def normals_of(points, lengths=None):
        return geometry.estimate_normals(points, 30, 0.1, (0, 0, 1.0), lengths, neighborhood="open3d")

    normals = normals_of(stacked, lengths)
    np.testing.assert_array_equal(normals[: len(a)], normals_of(a))
    np.testing.assert_array_equal(normals[len(a) :], normals_of(b))
    _, indices, counts = our_neighbors(stacked, 30, 0.1, np.asarray(lengths, dtype=np.int64))
    _, indices_b, counts_b = our_neighbors(b, 30, 0.1)
    np.testing.assert_array_equal(counts[len(a) :], counts_b)
    np.testing.assert_array_equal(
        np.where(indices[len(a) :] < len(stacked), indices[len(a) :] - len(a), len(b)), indices_b
    )


def test_same_at_any_thread_count():
    pts = voxelised_cloud(5)
    lengths = np.array([3000, len(pts) - 3000])
    one = geometry.estimate_normals(pts, 30, 0.1, (0, 0, 0), lengths, neighborhood="open3d", num_threads=1)
    two = geometry.estimate_normals(pts, 30, 0.1, (0, 0, 0), lengths, neighborhood="open3d", num_threads=2)
    np.testing.assert_array_equal(one, two)
    _, i1, c1 = our_neighbors(pts, 30, 0.1, lengths, 1)
    _, i2, c2 = our_neighbors(pts, 30, 0.1, lengths, 2)
    np.testing.assert_array_equal(i1, i2)
    np.testing.assert_array_equal(c1, c2)


def test_float32_points_are_widened():
    pts = voxelised_cloud(6).astype(np.float32)
    normals = geometry.estimate_normals(pts, 30, 0.1, (0, 0, 0), neighborhood="open3d")
    assert normals.dtype == np.float32
    wide = geometry.estimate_normals(pts.astype(np.float64), 30, 0.1, (0, 0, 0), neighborhood="open3d")
    np.testing.assert_array_equal(normals, wide.astype(np.float32))
    # a non-contiguous view is accepted too
    strided = np.asfortranarray(pts.astype(np.float64))
    np.testing.assert_array_equal(geometry.estimate_normals(strided, 30, 0.1, (0, 0, 0), neighborhood="open3d"), wide)


def test_default_path_is_unchanged():
    pts = voxelised_cloud(7)
    np.testing.assert_array_equal(
        geometry.estimate_normals(pts, 30, 0.1, (0, 0, 0)),
        geometry.estimate_normals(pts, 30, 0.1, (0, 0, 0), neighborhood="fast"),
    )


def test_empty_inputs():
    assert geometry.estimate_normals(np.zeros((0, 3)), 30, 0.1, neighborhood="open3d").shape == (0, 3)
    normals = geometry.estimate_normals(np.zeros((0, 3)), 30, 0.1, lengths=[0, 0], neighborhood="open3d")
    assert normals.shape == (0, 3)


@pytest.mark.parametrize(
    "kwargs, message",
    [
        ({"neighborhood": "nanoflann"}, "neighborhood"),
        ({"neighborhood": None}, "neighborhood"),
        ({"k": 0}, "k"),
        ({"radius": -0.1}, "radius"),
        ({"radius": float("nan")}, "radius"),
        ({"orient_towards": (0, 0)}, "orient_towards"),
        ({"orient_towards": (0, np.inf, 0)}, "orient_towards"),
        ({"lengths": [10, 10]}, "lengths"),
        ({"lengths": [-1, 101]}, "lengths"),
        ({"num_threads": 0}, "num_threads"),
    ],
)
def test_bad_arguments(kwargs, message):
    pts = voxelised_cloud(8)[:100]
    args = {"k": 30, "radius": 0.1, "neighborhood": "open3d", **kwargs}
    with pytest.raises(ValueError, match=message):
        geometry.estimate_normals(pts, **args)


def test_non_finite_points():
    pts = voxelised_cloud(8)[:100]
    pts[17, 1] = np.nan
    with pytest.raises(ValueError, match="points"):
        geometry.estimate_normals(pts, 30, 0.1, neighborhood="open3d")
    with pytest.raises(ValueError, match="k"):
        _native.estimate_normals_open3d(pts, None, 0, 0.1, None, 1)
    with pytest.raises(ValueError, match="k"):
        _native.open3d_hybrid_neighbors(pts, None, 0, 0.1, 1)
    with pytest.raises(ValueError, match="radius"):
        _native.estimate_normals_open3d(np.nan_to_num(pts), None, 30, -1.0, None, 1)


@pytest.fixture(scope="module")
def fixture_pair():
    if not (PAIR / "source.npy").is_file() or not FIXTURE.is_file():
        pytest.skip(f"the 3DMatch fixture pair is not under {DATA}")
    clouds = [np.load(PAIR / f"{name}.npy").astype(np.float64) for name in ("source", "target")]
    normals_l0 = np.load(FIXTURE)["normals_l0"]
    return clouds, np.split(normals_l0, [len(clouds[0])])


@pytest.mark.parametrize("which", [0, 1], ids=["source", "target"])
def test_fixture_pair_matches_open3d(fixture_pair, which):
    clouds, _ = fixture_pair
    check_against_open3d(clouds[which], 30, 0.1, view=(0.0, 0.0, 0.0))


@pytest.mark.parametrize("which", [0, 1], ids=["source", "target"])
def test_fixture_normals_l0(fixture_pair, which):
    """The fixture's level-0 normals (Open3D 0.20, stored as float32) come back on every row."""
    clouds, normals_l0 = fixture_pair
    normals = geometry.estimate_normals(clouds[which], 30, 0.1, (0, 0, 0), neighborhood="open3d")
    reference = normals_l0[which].astype(np.float64)
    cos = np.clip(np.sum(normals * reference, axis=1) / np.linalg.norm(reference, axis=1), -1, 1)
    degrees = np.degrees(np.arccos(cos))
    assert (degrees > 1e-3).sum() == 0, f"{(degrees > 1e-3).sum()} rows more than 1e-3 degrees off"
    np.testing.assert_allclose(normals, reference, atol=TOLERANCE)
