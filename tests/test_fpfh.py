"""gcnet.features.fpfh: Open3D agreement on a 3DMatch-like fragment, the multi-radius and keypoint
properties, the per-sub-histogram normalisation, rotation invariance and argument checks.

The fragment tests run twice (conftest's `scan_pair`): on a synthetic indoor fragment made here,
and on the real 3DMatch fragment redkitchen 6 where ../shared/data is."""

from __future__ import annotations

import numpy as np
import pytest

import oracles
from gcnet.features import fpfh
from registration_oracles import random_rotation

o3d = pytest.importorskip("open3d")

VOXEL = 0.05


def o3d_cloud(points, normals=None):
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(np.asarray(points, dtype=np.float64)))
    if normals is not None:
        pcd.normals = o3d.utility.Vector3dVector(np.asarray(normals, dtype=np.float64))
    return pcd


def o3d_fpfh(points, normals, radius, max_nn=None) -> np.ndarray:
    """Open3D's FPFH as (N, 33) float64, on exactly the points and normals given."""
    reg = o3d.pipelines.registration
    if max_nn is None:
        param = o3d.geometry.KDTreeSearchParamRadius(radius)
    else:
        param = o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn)
    return np.asarray(reg.compute_fpfh_feature(o3d_cloud(points, normals), param).data).T.copy()


def row_relative_error(a, b) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return np.linalg.norm(a - b, axis=1) / np.maximum(np.linalg.norm(b, axis=1), 1e-12)


def assert_descriptors_close(ours, ref, *, rel_total=1e-3, rel_row=1e-3, row_fraction=0.99):
    """Float32 vs float64 (and points a hair from the radius) can flip a histogram bin now and
    then, which moves a handful of rows; the bulk must agree to float precision."""
    ours = np.asarray(ours, dtype=np.float64)
    ref = np.asarray(ref, dtype=np.float64)
    assert ours.shape == ref.shape
    total = np.linalg.norm(ours - ref) / np.linalg.norm(ref)
    assert total < rel_total, f"relative L2 error {total:.2e}"
    good = row_relative_error(ours, ref) < rel_row
    assert good.mean() > row_fraction, f"only {good.mean():.4%} of rows within {rel_row} relative"


@pytest.fixture(scope="module")
def fragment_f64(scan_pair):
    """A 3DMatch-like fragment (synthetic, or the real one) grid-subsampled at 5 cm (numpy
    oracle) with Open3D normals."""
    points, _, _ = oracles.grid_subsample_cloud(scan_pair[0], VOXEL)
    pcd = o3d_cloud(points)
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=2 * VOXEL, max_nn=30))
    normals = np.asarray(pcd.normals).copy()
    assert len(points) > 1000
    return points, normals


@pytest.fixture(scope="module")
def fragment(fragment_f64):
    """The same, rounded to float32 values (held in float64) so that gcnet, which computes in
    float32, and Open3D, which computes in float64, read identical inputs.

    Why it matters: the Darboux frame sits on the point whose normal makes the smaller angle
    with the joining line, and phi changes sign with the frame. On a voxelised indoor scan many
    pairs have bit-identical normals (flat patches) on parallel surfaces, so |n1.d| == |n2.d|
    and the choice is a tie; rounding the inputs differently breaks those ties differently.
    """
    points, normals = fragment_f64
    return points.astype(np.float32).astype(np.float64), normals.astype(np.float32).astype(np.float64)


# --------------------------------------------------------------------------------------------
# agreement with Open3D


@pytest.mark.parametrize("max_nn", [100, None])
def test_matches_open3d_on_a_fragment(fragment, max_nn):
    points, normals = fragment
    radius = 5 * VOXEL
    ref = o3d_fpfh(points, normals, radius, max_nn)
    (ours,) = fpfh(points, normals, radius, max_neighbors=max_nn)
    assert ours.dtype == np.float32 and ours.shape == (len(points), 33)
    assert_descriptors_close(ours, ref)


def test_matches_open3d_float32_input(fragment):
    points, normals = fragment
    p32, n32 = points.astype(np.float32), normals.astype(np.float32)
    ref = o3d_fpfh(p32, n32, 0.25, 100)
    (ours,) = fpfh(p32, n32, 0.25, max_neighbors=100)
    assert_descriptors_close(ours, ref)


def test_roughly_matches_open3d_on_float64_input(fragment_f64):
    """float64 inputs are rounded to float32 inside gcnet but not inside Open3D, which breaks
    the frame ties described in ``fragment`` differently for some pairs (a sign flip of phi,
    i.e. mass moving between mirror bins of the third sub-histogram). The bulk still agrees."""
    points, normals = fragment_f64
    ref = o3d_fpfh(points, normals, 0.25, 100)
    (ours,) = fpfh(points, normals, 0.25, max_neighbors=100)
    assert_descriptors_close(ours, ref, rel_total=1e-2, rel_row=1e-2, row_fraction=0.97)
    # the first two sub-histograms (theta, alpha) do not depend on the sign of phi
    assert_descriptors_close(ours[:, :22], ref[:, :22])


def test_subhistograms_sum_to_200(fragment):
    """Each 11-bin sub-histogram of a point with neighbours sums to 200: the neighbours' SPFH
    weighted by 1 / d^2 are rescaled to sum 100 per sub-histogram, then the point's own SPFH
    (also 100 per sub-histogram: 100 / k per neighbour pair) is added. Checked on Open3D's
    output too, so the property itself is not our invention."""
    points, normals = fragment
    ref = o3d_fpfh(points, normals, 0.25, 100)
    np.testing.assert_allclose(ref.reshape(-1, 3, 11).sum(axis=2), 200.0, atol=1e-6)
    for max_nn in (100, None, 5):
        for desc in fpfh(points, normals, [0.25, 0.1], max_neighbors=max_nn):
            sums = desc.astype(np.float64).reshape(-1, 3, 11).sum(axis=2)
            assert (desc >= 0).all()
            np.testing.assert_allclose(sums, 200.0, atol=1e-3)


def test_isolated_point_has_zero_descriptor(fragment):
    points, normals = fragment
    far = points.max(axis=0) + 10.0
    pts = np.vstack([points, far])
    nrm = np.vstack([normals, [[0.0, 0.0, 1.0]]])
    (desc,) = fpfh(pts, nrm, 0.25, max_neighbors=100)
    assert not desc[-1].any(), "a point with no neighbour within the radius must get all zeros"
    # the far point moves the float32 re-centring, so compare like two float32 computations
    (alone,) = fpfh(points, normals, 0.25, max_neighbors=100)
    assert_descriptors_close(desc[:-1], alone)


# --------------------------------------------------------------------------------------------
# one search serves all radii; keypoints


@pytest.mark.parametrize("max_neighbors", [None, 100, 20])
def test_multi_radius_equals_single_radius_calls(fragment, max_neighbors):
    points, normals = fragment
    radii = [0.1, 0.25, 0.15]  # deliberately not sorted: results follow the order given
    multi = fpfh(points, normals, radii, max_neighbors=max_neighbors)
    assert len(multi) == len(radii)
    for radius, desc in zip(radii, multi):
        (single,) = fpfh(points, normals, radius, max_neighbors=max_neighbors)
        assert desc.shape == single.shape == (len(points), 33)
        np.testing.assert_allclose(desc, single, rtol=0, atol=1e-4, err_msg=f"radius {radius}")
    # and the levels really differ (the radius is used at all)
    assert np.abs(multi[0] - multi[1]).max() > 1.0


@pytest.mark.parametrize("max_neighbors", [None, 100])
def test_keypoints_rows_equal_full_result(fragment, max_neighbors):
    points, normals = fragment
    rng = np.random.default_rng(7)
    keys = rng.choice(len(points), 300, replace=False)
    keys = np.concatenate([keys, keys[:5], [0, len(points) - 1]])  # repeats and both ends
    radii = [0.25, 0.1]
    full = fpfh(points, normals, radii, max_neighbors=max_neighbors)
    sub = fpfh(points, normals, radii, keypoints=keys, max_neighbors=max_neighbors)
    for f, s in zip(full, sub):
        assert s.shape == (len(keys), 33) and s.dtype == np.float32
        np.testing.assert_allclose(s, f[keys], rtol=0, atol=1e-5)


def test_keypoints_use_neighbours_from_whole_cloud(fragment):
    """Describing a keypoint must not restrict its neighbourhood to the other keypoints."""
    points, normals = fragment
    keys = np.arange(0, len(points), 10)
    (sub,) = fpfh(points, normals, 0.25, keypoints=keys, max_neighbors=100)
    (only_keys,) = fpfh(points[keys], normals[keys], 0.25, max_neighbors=100)
    ref = o3d_fpfh(points, normals, 0.25, 100)[keys]
    assert_descriptors_close(sub, ref)
    assert np.linalg.norm(only_keys - ref) / np.linalg.norm(ref) > 0.05


@pytest.mark.parametrize("max_neighbors", [None, 100])
def test_sparse_cloud_matches_open3d(fragment, max_neighbors):
    """Two copies of the fragment 350 m apart leave the dense search grid too large, so the
    search falls back to a k-d tree (and the kernel keeps the caller's point order, having no
    grid to sort by): the copies never meet, and each keypoint's descriptor is its copy's
    Open3D descriptor."""
    points, normals = fragment
    shifted = points + 200.0
    cloud = np.concatenate([points, shifted])
    both = np.concatenate([normals, normals])
    rng = np.random.default_rng(3)
    keys = rng.choice(len(cloud), 800, replace=False)
    (ours,) = fpfh(cloud, both, 0.25, keypoints=keys, max_neighbors=max_neighbors)
    ref = o3d_fpfh(points, normals, 0.25, max_neighbors)
    # Re-centred, the coordinates sit ~170 m from the origin, where float32 steps are 15 um:
    # more rounding than on the fragment alone, hence the looser bounds.
    assert_descriptors_close(ours, ref[keys % len(points)], rel_total=3e-3, rel_row=1e-2, row_fraction=0.98)


def tied_frames_grid():
    """A 12 x 12 grid in z = 0 whose columns alternate normals (0.6, 0, 0.8) and (0.6, 0, -0.8):
    for every pair from neighbouring columns both normals make the same angle with the line
    joining them (|n_i . d| == |n_j . d| = 0.6 |dx|, exactly in float32 and float64), the tie
    where Open3D keeps the Darboux frame on the point being described, so the pair's feature
    differs between its two points."""
    ix, iy = np.meshgrid(np.arange(12), np.arange(12), indexing="ij")
    points = np.stack([ix.ravel() * 0.05, iy.ravel() * 0.05, np.zeros(ix.size)], axis=1) + [1.0, 2.0, 3.0]
    normals = np.where((ix.ravel() % 2 == 0)[:, None], [0.6, 0.0, 0.8], [0.6, 0.0, -0.8])
    return points, normals


def test_tied_frames_match_open3d():
    """With every point described (the kernel then describes each pair once for both of its
    points) the ties must still be described from each point's own frame."""
    points, normals = tied_frames_grid()
    radii = [0.12, 0.08]
    ours = fpfh(points, normals, radii)
    for radius, desc in zip(radii, ours):
        assert_descriptors_close(desc, o3d_fpfh(points, normals, radius))
    # and bit for bit what the point-by-point pass (a few keypoints) gives
    keys = np.arange(0, len(points), 5)
    for full, sub in zip(ours, fpfh(points, normals, radii, keypoints=keys)):
        np.testing.assert_array_equal(sub, full[keys])


@pytest.mark.parametrize("max_neighbors", [None, 30])
@pytest.mark.parametrize("every_point", [True, False])
def test_same_bits_at_any_thread_count(fragment, max_neighbors, every_point):
    points, normals = fragment
    keys = None if every_point else np.arange(0, len(points), 7)
    radii = [0.25, 0.15, 0.1]
    one = fpfh(points, normals, radii, keypoints=keys, max_neighbors=max_neighbors, num_threads=1)
    for threads in (2, 3):
        many = fpfh(points, normals, radii, keypoints=keys, max_neighbors=max_neighbors, num_threads=threads)
        for a, b in zip(one, many):
            np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize("keypoints", [[], np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int32)])
def test_empty_keypoints(fragment, keypoints):
    points, normals = fragment
    out = fpfh(points, normals, [0.25, 0.1, 0.05], keypoints=keypoints)
    assert len(out) == 3
    for desc in out:
        assert desc.shape == (0, 33) and desc.dtype == np.float32


# --------------------------------------------------------------------------------------------
# invariance


def test_rotation_invariance(fragment):
    points, normals = fragment
    rng = np.random.default_rng(3)
    # 1 mm jitter breaks any lattice of the fragment (the real one's coordinates sit on 6 mm
    # steps), whose exact-radius distances would otherwise fall either side of the radius after
    # a rotation.
    pts = points + rng.normal(scale=1e-3, size=points.shape)
    R = random_rotation(rng)
    t = np.array([3.0, -2.0, 5.0])
    radii = [0.25, 0.1]
    before = fpfh(pts, normals, radii, max_neighbors=100)
    after = fpfh(pts @ R.T + t, normals @ R.T, radii, max_neighbors=100)
    for a, b in zip(after, before):
        assert_descriptors_close(a, b)


def test_perturbed_normals_change_descriptors(fragment):
    """A negative control for the invariance test: the descriptor depends on the normals."""
    points, normals = fragment
    rng = np.random.default_rng(4)
    (a,) = fpfh(points, normals, 0.25, max_neighbors=100)
    noisy = normals + rng.normal(scale=0.5, size=normals.shape)
    noisy /= np.linalg.norm(noisy, axis=1, keepdims=True)
    (b,) = fpfh(points, noisy, 0.25, max_neighbors=100)
    assert np.linalg.norm(a - b) / np.linalg.norm(a) > 0.05


# --------------------------------------------------------------------------------------------
# argument checks


@pytest.fixture
def small_cloud():
    rng = np.random.default_rng(0)
    pts = rng.uniform(-1, 1, (50, 3))
    nrm = rng.normal(size=(50, 3))
    return pts, nrm / np.linalg.norm(nrm, axis=1, keepdims=True)


def test_single_radius_returns_one_level(small_cloud):
    pts, nrm = small_cloud
    out = fpfh(pts, nrm, 0.5)
    assert isinstance(out, list) and len(out) == 1 and out[0].shape == (50, 33)


@pytest.mark.parametrize("bad", ["fewer", "more", "two_columns"])
def test_normals_shape_mismatch(small_cloud, bad):
    pts, nrm = small_cloud
    wrong = {"fewer": nrm[:-1], "more": np.vstack([nrm, nrm[:1]]), "two_columns": nrm[:, :2]}[bad]
    with pytest.raises(ValueError, match="normals"):
        fpfh(pts, wrong, 0.5)


@pytest.mark.parametrize("value", [np.nan, np.inf])
def test_non_finite_normals(small_cloud, value):
    pts, nrm = small_cloud
    nrm = nrm.copy()
    nrm[7, 1] = value
    with pytest.raises(ValueError, match="normals"):
        fpfh(pts, nrm, 0.5)


@pytest.mark.parametrize("radii", [0.0, -0.1, [0.5, 0.0], [0.5, -1.0], float("nan"), float("inf"), []])
def test_bad_radius(small_cloud, radii):
    pts, nrm = small_cloud
    with pytest.raises(ValueError, match="radii"):
        fpfh(pts, nrm, radii)


@pytest.mark.parametrize("keys", [[50], [0, 3, 50], [-1], [0, -5]])
def test_keypoints_out_of_range(small_cloud, keys):
    pts, nrm = small_cloud
    with pytest.raises(ValueError, match="keypoints"):
        fpfh(pts, nrm, 0.5, keypoints=np.array(keys))


@pytest.mark.parametrize("keys", [np.array([0.0, 1.0]), np.array([0.5]), np.array([[0, 1]]), np.array([True, False])])
def test_keypoints_not_integer_indices(small_cloud, keys):
    pts, nrm = small_cloud
    with pytest.raises(TypeError, match="keypoints"):
        fpfh(pts, nrm, 0.5, keypoints=keys)


@pytest.mark.parametrize("value", [0, -3])
def test_bad_max_neighbors(small_cloud, value):
    pts, nrm = small_cloud
    with pytest.raises(ValueError, match="max_neighbors"):
        fpfh(pts, nrm, 0.5, max_neighbors=value)
