"""gcnet.estimation: fit_rigid against known transforms and a float64 Kabsch oracle, RANSAC on
synthetic and (where ../shared/data is) real correspondences, point-to-plane ICP on a smooth
analytic surface."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given
from hypothesis import strategies as st
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import registration_oracles as ro
import gcnet
from gcnet.estimation import fit_rigid, icp_point_to_plane, ransac

# --------------------------------------------------------------------------------------------
# fit_rigid


def assert_proper_rotation(T, atol=1e-6):
    R = np.asarray(T)[:3, :3]
    np.testing.assert_allclose(R.T @ R, np.eye(3), atol=atol)
    assert abs(np.linalg.det(R) - 1.0) < atol, f"det = {np.linalg.det(R)}"
    np.testing.assert_array_equal(np.asarray(T)[3], [0, 0, 0, 1])


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(3, 80),
    spread=st.sampled_from([0.1, 1.0, 20.0]),
    offset=st.sampled_from([0.0, 1e3, 1e5, -1e5]),
    t_scale=st.sampled_from([0.0, 1.0, 1e3]),
)
def test_fit_rigid_recovers_known_transform(seed, n, spread, offset, t_scale):
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.uniform(-1, 1, 3) * t_scale
    src = rng.normal(size=(n, 3)) * spread + offset * rng.choice([-1.0, 1.0], 3)
    centred = src - src.mean(axis=0)
    sv = np.linalg.svd(centred, compute_uv=False)
    assume(sv[1] > 0.1 * sv[0])  # well-conditioned: float32 rounding cannot tilt the fit
    tgt = src @ R.T + t
    T = fit_rigid(src, tgt)
    assert T is not None and T.shape == (4, 4) and T.dtype == np.float64
    assert_proper_rotation(T)
    assert ro.rre_deg(T[:3, :3], R) < 1e-3
    # in the clouds' own frame the fit is exact to float32 precision of the re-centred points
    residual = np.abs(ro.apply(T, src) - tgt).max()
    assert residual < 1e-5 * spread * 10, residual
    # and the translation matches up to the (float32) rotation error times the lever arm of
    # the cloud's offset from the origin (t = c_t - R c_s)
    angle = ro.rotation_angle(T[:3, :3], R)
    lever = np.linalg.norm(src.mean(axis=0))
    assert ro.rte(T[:3, 3], t) < 1e-4 * spread + 2 * angle * lever + 1e-9 * abs(offset)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fit_rigid_matches_float64_kabsch_on_noisy_pairs(dtype):
    rng = np.random.default_rng(3)
    src = rng.normal(size=(200, 3)) * [3.0, 2.0, 1.0]
    R = ro.random_rotation(rng)
    tgt = src @ R.T + [1.0, -2.0, 0.5] + rng.normal(scale=0.05, size=src.shape)
    src, tgt = src.astype(dtype), tgt.astype(dtype)
    want, _ = ro.kabsch(src, tgt)
    got = fit_rigid(src, tgt)
    assert_proper_rotation(got)
    np.testing.assert_allclose(got, want, atol=1e-5)


@pytest.mark.parametrize("seed", range(5))
def test_fit_rigid_never_reflects(seed):
    """Mirror-image sets: the best orthogonal fit is a reflection; fit_rigid must return the
    best proper rotation (Kabsch with the sign fix) instead."""
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(60, 3)) * [4.0, 2.0, 1.0]
    mirror = np.diag([1.0, 1.0, -1.0])
    R = ro.random_rotation(rng)
    tgt = src @ mirror @ R.T + rng.uniform(-5, 5, 3)
    want, orth = ro.kabsch(src, tgt)
    assert np.linalg.det(orth[:3, :3]) < 0  # the fixture really prefers a reflection
    got = fit_rigid(src, tgt)
    assert got is not None
    assert_proper_rotation(got)
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_fit_rigid_zero_weight_outliers_ignored():
    rng = np.random.default_rng(4)
    R = ro.random_rotation(rng)
    t = np.array([0.3, -1.0, 2.0])
    src = rng.uniform(-2, 2, (50, 3))
    tgt = src @ R.T + t
    outliers = rng.choice(50, 15, replace=False)
    tgt[outliers] = rng.uniform(-20, 20, (15, 3))
    w = np.ones(50)
    w[outliers] = 0.0
    T = fit_rigid(src, tgt, weights=w)
    assert_proper_rotation(T)
    assert ro.rre_deg(T[:3, :3], R) < 1e-3 and ro.rte(T[:3, 3], t) < 1e-5
    inliers = np.setdiff1d(np.arange(50), outliers)
    np.testing.assert_allclose(T, fit_rigid(src[inliers], tgt[inliers]), atol=1e-5)
    assert ro.rre_deg(fit_rigid(src, tgt)[:3, :3], R) > 1.0  # the outliers do matter unweighted


def test_fit_rigid_weights_match_weighted_kabsch():
    rng = np.random.default_rng(5)
    src = rng.normal(size=(80, 3)) * [2.0, 1.5, 1.0]
    tgt = src @ ro.random_rotation(rng).T + rng.normal(scale=0.2, size=src.shape)
    w = rng.uniform(0.1, 3.0, 80)
    want, _ = ro.kabsch(src, tgt, w)
    np.testing.assert_allclose(fit_rigid(src, tgt, weights=w), want, atol=1e-5)
    # weights are relative
    np.testing.assert_allclose(fit_rigid(src, tgt, weights=7 * w), want, atol=1e-5)


@pytest.mark.parametrize("n", [0, 1, 2])
def test_fit_rigid_too_few_pairs(n):
    pts = np.arange(3 * n, dtype=np.float64).reshape(n, 3) ** 1.5
    assert fit_rigid(pts, pts + 1.0) is None


def test_fit_rigid_too_few_weighted_pairs():
    rng = np.random.default_rng(6)
    src = rng.normal(size=(10, 3))
    w = np.zeros(10)
    w[[2, 7]] = 1.0
    assert fit_rigid(src, src, weights=w) is None


@given(
    seed=st.integers(0, 2**32 - 1),
    n=st.integers(3, 50),
    offset=st.sampled_from([0.0, 10.0, 1e3, 1e5]),
    axis_aligned=st.booleans(),
)
def test_fit_rigid_collinear_is_none(seed, n, offset, axis_aligned):
    rng = np.random.default_rng(seed)
    direction = np.array([0.0, 0.0, 1.0]) if axis_aligned else rng.normal(size=3)
    src = rng.uniform(-5, 5, (n, 1)) * direction + offset * rng.normal(size=3)
    tgt = src @ ro.random_rotation(rng).T + rng.uniform(-1, 1, 3)
    assert fit_rigid(src, tgt) is None


def test_fit_rigid_coincident_points_is_none():
    src = np.tile([[1.0, 2.0, 3.0]], (10, 1))
    assert fit_rigid(src, src) is None


def test_fit_rigid_bad_input():
    src = np.random.default_rng(0).normal(size=(10, 3))
    with pytest.raises(ValueError, match="same number"):
        fit_rigid(src, src[:-1])
    bad = src.copy()
    bad[2, 1] = np.nan
    with pytest.raises(ValueError, match="source"):
        fit_rigid(bad, src)
    with pytest.raises(ValueError, match="target"):
        fit_rigid(src, bad)
    for w in (-np.ones(10), np.ones(9), np.full(10, np.nan)):
        with pytest.raises(ValueError, match="weights"):
            fit_rigid(src, src, weights=w)


# --------------------------------------------------------------------------------------------
# ransac: synthetic


def synthetic_correspondences(rng, inlier_ratio, k=2000, noise=0.003, offset=0.0):
    """Source cloud, permuted target cloud, (K, 2) correspondences, true inlier flags, truth."""
    R = ro.random_rotation(rng)
    t = rng.uniform(-3, 3, 3)
    T = ro.make_T(R, t)
    src = rng.uniform(-2, 2, (k, 3)) + offset * np.array([1.0, -0.5, 0.2])
    inlier = rng.random(k) < inlier_ratio
    tgt = ro.apply(T, src) + rng.normal(scale=noise, size=src.shape)
    lo, hi = tgt.min(axis=0), tgt.max(axis=0)
    tgt[~inlier] = rng.uniform(lo, hi, ((~inlier).sum(), 3))
    perm = rng.permutation(k)  # target rows in another order: correspondences are not (i, i)
    tgt_points = np.empty_like(tgt)
    tgt_points[perm] = tgt
    corr = np.stack([np.arange(k), perm], axis=1)
    order = rng.permutation(k)
    return src, tgt_points, corr[order], inlier[order], T


def pose_errors(E, T, src):
    """(RRE degrees, RTE, largest displacement error over the source points)."""
    moved = np.abs(ro.apply(E, src) - ro.apply(T, src)).max()
    return ro.rre_deg(E[:3, :3], T[:3, :3]), ro.rte(E[:3, 3], T[:3, 3]), moved


@pytest.mark.parametrize("offset", [0.0, 1e4])
@pytest.mark.parametrize("inlier_ratio", [0.1, 0.5])
def test_ransac_recovers_synthetic_transform(inlier_ratio, offset):
    rng = np.random.default_rng(int(inlier_ratio * 100))
    src, tgt, corr, inlier, T = synthetic_correspondences(rng, inlier_ratio, offset=offset)
    threshold = 0.03
    res = ransac(src, tgt, corr, threshold, seed=1)
    assert res.converged
    E = res.transformation
    assert_proper_rotation(E)
    rre, rte, moved = pose_errors(E, T, src)
    assert rre < 1.0
    assert moved < 0.01  # on the data; at a 10 km offset |t - t_gt| is the lever arm's business
    if offset == 0.0:
        assert rte < 0.01
    mask = res.inlier_mask
    assert mask.dtype == bool and mask.shape == (len(corr),)
    np.testing.assert_array_equal(res.correspondences, corr)
    # the mask is the threshold test under the returned transform ...
    residual = np.linalg.norm(ro.apply(E, src[corr[:, 0]]) - tgt[corr[:, 1]], axis=1)
    boundary = np.abs(residual - threshold) < 1e-5
    np.testing.assert_array_equal(mask[~boundary], (residual < threshold)[~boundary])
    # ... and it finds the planted inliers
    assert (mask & inlier).sum() >= 0.99 * inlier.sum()
    assert (mask & ~inlier).sum() <= 0.005 * (~inlier).sum()
    assert res.fitness == pytest.approx(mask.mean())
    assert res.inlier_rmse == pytest.approx(np.sqrt(np.mean(residual[mask] ** 2)), rel=1e-3)
    assert res.num_iterations <= 1_000_000


def test_ransac_stops_early_at_high_inlier_ratio():
    """At 50 % inliers the confidence rule needs ~52 draws: nowhere near max_iterations."""
    rng = np.random.default_rng(50)
    src, tgt, corr, _, _ = synthetic_correspondences(rng, 0.5)
    res = ransac(src, tgt, corr, 0.03, seed=3)
    assert res.converged and res.num_iterations < 100_000


def test_ransac_same_seed_same_result_at_any_thread_count():
    rng = np.random.default_rng(77)
    src, tgt, corr, _, _ = synthetic_correspondences(rng, 0.1)
    a = ransac(src, tgt, corr, 0.03, seed=42, num_threads=1)
    b = ransac(src, tgt, corr, 0.03, seed=42, num_threads=2)
    c = ransac(src, tgt, corr, 0.03, seed=42, num_threads=2)
    for other in (b, c):
        np.testing.assert_array_equal(a.transformation, other.transformation)
        np.testing.assert_array_equal(a.inlier_mask, other.inlier_mask)
        assert a.num_iterations == other.num_iterations
        assert a.inlier_rmse == other.inlier_rmse


@pytest.mark.parametrize("seed", [0, 1, 7, 12345, 2**63 - 1])
def test_ransac_other_seeds_succeed(seed):
    rng = np.random.default_rng(8)
    src, tgt, corr, inlier, T = synthetic_correspondences(rng, 0.1)
    res = ransac(src, tgt, corr, 0.03, seed=seed)
    assert res.converged
    rre, rte, moved = pose_errors(res.transformation, T, src)
    assert rre < 1.0 and rte < 0.01 and moved < 0.01
    assert (res.inlier_mask & inlier).sum() >= 0.99 * inlier.sum()


@pytest.mark.parametrize("seed, error", [(-1, ValueError), (2**63, ValueError), (1.0, TypeError), (True, TypeError)])
def test_ransac_refuses_a_seed_outside_the_one_policy(seed, error):
    """One seed policy everywhere: integers in [0, 2**63), as gcnet.register takes them."""
    rng = np.random.default_rng(8)
    src, tgt, corr, _, _ = synthetic_correspondences(rng, 0.1)
    with pytest.raises(error, match="seed"):
        ransac(src, tgt, corr, 0.03, seed=seed)


# --------------------------------------------------------------------------------------------
# ransac: degenerate input


@pytest.mark.parametrize("k", [0, 1, 2])
def test_ransac_fewer_than_three_correspondences(k):
    pts = np.random.default_rng(0).normal(size=(5, 3))
    corr = np.stack([np.arange(k), np.arange(k)], axis=1).reshape(k, 2)
    res = ransac(pts, pts, corr, 0.1)
    assert not res.converged
    assert res.inlier_mask.shape == (k,) and not res.inlier_mask.any()


@pytest.mark.parametrize("seed", range(10))
def test_ransac_collinear_points_not_converged(seed):
    """Collinear pairs leave the rotation about the line free: no model may be claimed."""
    rng = np.random.default_rng(seed)
    src = rng.uniform(-5, 5, (50, 1)) * rng.normal(size=3) + rng.uniform(-10, 10, 3)
    T = ro.make_T(ro.random_rotation(rng), [1.0, 2.0, 3.0])
    tgt = ro.apply(T, src)
    corr = np.stack([np.arange(50), np.arange(50)], axis=1)
    res = ransac(src, tgt, corr, 0.05, max_iterations=20_000, seed=seed)
    assert not res.converged, (
        f"converged with RRE {ro.rre_deg(res.transformation[:3, :3], T[:3, :3]):.1f} deg on collinear input"
    )


def test_ransac_axis_aligned_collinear_not_converged():
    src = np.c_[np.linspace(-5, 5, 40), np.zeros(40), np.zeros(40)]
    corr = np.stack([np.arange(40), np.arange(40)], axis=1)
    res = ransac(src, src + 1.0, corr, 0.05, max_iterations=5_000)
    assert not res.converged


def test_ransac_coincident_points_not_converged():
    src = np.tile([[1.0, 2.0, 3.0]], (30, 1))
    corr = np.stack([np.arange(30), np.arange(30)], axis=1)
    res = ransac(src, src, corr, 0.05, max_iterations=5_000)
    assert not res.converged


def test_ransac_bad_input():
    rng = np.random.default_rng(0)
    pts = rng.normal(size=(20, 3))
    corr = np.stack([np.arange(20), np.arange(20)], axis=1)
    bad = pts.copy()
    bad[4] = np.nan
    with pytest.raises(ValueError, match="source"):
        ransac(bad, pts, corr, 0.1)
    with pytest.raises(ValueError, match="target"):
        ransac(pts, bad, corr, 0.1)
    with pytest.raises(ValueError, match="correspondences"):
        ransac(pts, pts, corr + 1, 0.1)
    with pytest.raises(ValueError, match="correspondences"):
        ransac(pts, pts, corr[:, :1], 0.1)
    with pytest.raises(ValueError, match="correspondences"):
        ransac(pts, pts, corr.astype(np.float64), 0.1)
    for thr in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="inlier_threshold"):
            ransac(pts, pts, corr, thr)
    with pytest.raises(ValueError, match="max_iterations"):
        ransac(pts, pts, corr, 0.1, max_iterations=0)
    for conf in (0.0, 1.0):
        with pytest.raises(ValueError, match="confidence"):
            ransac(pts, pts, corr, 0.1, confidence=conf)


# --------------------------------------------------------------------------------------------
# ransac: 3DLoMatch-like correspondences (1.3 - 1.5 % inliers)


@pytest.fixture(scope="module")
def lomatch_demo(correspondence_set):
    """The real 3DLoMatch demo set (6,614 correspondences, 85 inliers) where ../shared/data is;
    everywhere a synthetic set in its layout (6,000, 90 inliers on a synthetic room)."""
    folder, truth = correspondence_set
    corr = np.loadtxt(folder / "corr.txt")
    labels = np.loadtxt(folder / "label.txt").astype(bool)
    T_gt = np.loadtxt(folder / "GTmat.txt")
    src, tgt = corr[:, :3], corr[:, 3:6]
    # the README's convention, checked: GTmat maps source to target on the labelled inliers
    residual = np.linalg.norm(ro.apply(T_gt, src) - tgt, axis=1)
    assert residual[labels].max() < 0.1 and np.median(residual[~labels]) > 1.0
    if truth is None:
        assert labels.sum() == 85 and len(labels) == 6614
    else:
        np.testing.assert_array_equal(labels, truth.labels)
    return src, tgt, labels, T_gt


@pytest.mark.slow
def test_ransac_3dlomatch_like_correspondences(lomatch_demo):
    src, tgt, labels, T_gt = lomatch_demo
    corr = np.stack([np.arange(len(src)), np.arange(len(src))], axis=1)
    outcomes = []
    for seed in range(10):
        res = ransac(src, tgt, corr, 0.1, seed=seed)
        E = res.transformation
        outcomes.append((seed, res.converged, ro.rre_deg(E[:3, :3], T_gt[:3, :3]), ro.rte(E[:3, 3], T_gt[:3, 3])))
    successes = [o for o in outcomes if o[1] and o[2] < 5.0 and o[3] < 0.10]
    report = ", ".join(f"seed {s}: {r:.1f} deg / {t:.3f} m" for s, _, r, t in outcomes)
    assert len(successes) >= 9, f"{len(successes)}/10 within 5 deg / 10 cm ({report})"


# --------------------------------------------------------------------------------------------
# point-to-plane ICP


def wavy(x, y):
    return 0.15 * np.sin(2.5 * x) * np.cos(3.0 * y) + 0.1 * np.cos(1.7 * x + 0.5 * y)


def wavy_normals(x, y):
    fx = 0.375 * np.cos(2.5 * x) * np.cos(3.0 * y) - 0.17 * np.sin(1.7 * x + 0.5 * y)
    fy = -0.45 * np.sin(2.5 * x) * np.sin(3.0 * y) - 0.05 * np.sin(1.7 * x + 0.5 * y)
    n = np.stack([-fx, -fy, np.ones_like(x)], axis=1)
    return n / np.linalg.norm(n, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def wavy_surface():
    """Target: a 161 x 161 grid over [-1.2, 1.2]^2 with analytic normals; source: 8000 random
    samples of the same surface over [-1, 1]^2 (a different sampling, inside the target)."""
    g = np.linspace(-1.2, 1.2, 161)
    X, Y = (a.ravel() for a in np.meshgrid(g, g))
    target = np.c_[X, Y, wavy(X, Y)]
    normals = wavy_normals(X, Y)
    rng = np.random.default_rng(0)
    xs, ys = rng.uniform(-1, 1, 8000), rng.uniform(-1, 1, 8000)
    return target, normals, np.c_[xs, ys, wavy(xs, ys)]


def test_wavy_normals_are_the_surface_normals(wavy_surface):
    """Check the fixture: finite differences of the height field agree with the normals."""
    target, normals, _ = wavy_surface
    x, y, h = target[:, 0], target[:, 1], 1e-6
    fx = (wavy(x + h, y) - wavy(x - h, y)) / (2 * h)
    fy = (wavy(x, y + h) - wavy(x, y - h)) / (2 * h)
    n = np.c_[-fx, -fy, np.ones_like(x)]
    n /= np.linalg.norm(n, axis=1, keepdims=True)
    np.testing.assert_allclose(normals, n, atol=1e-6)


@pytest.mark.parametrize("seed", range(4))
@pytest.mark.parametrize("offset", [0.0, 1e4])
def test_icp_converges_from_small_perturbation(wavy_surface, seed, offset):
    target, normals, surface_samples = wavy_surface
    rng = np.random.default_rng(seed)
    T_true = ro.make_T(Rotation.random(random_state=seed).as_matrix(), rng.uniform(-2, 2, 3))
    target = target + offset
    source = ro.apply(np.linalg.inv(T_true), surface_samples + offset)
    axis = rng.normal(size=3)
    shift = rng.normal(size=3)
    # 5 degrees about the surface's centre (not the origin, 10 km away) and 5 cm
    centre = surface_samples.mean(axis=0) + offset
    dR = Rotation.from_rotvec(np.radians(5.0) * axis / np.linalg.norm(axis)).as_matrix()
    dT = ro.make_T(dR, centre - dR @ centre + 0.05 * shift / np.linalg.norm(shift))
    initial = dT @ T_true
    assert ro.rre_deg(initial[:3, :3], T_true[:3, :3]) == pytest.approx(5.0)
    out = icp_point_to_plane(source, target, normals, initial, inlier_threshold=0.3, max_iterations=60)
    E = out.transformation
    assert E.shape == (4, 4)
    assert_proper_rotation(E)
    assert ro.rre_deg(E[:3, :3], T_true[:3, :3]) < 0.1
    # 1 mm: the translation, and every moved source point (what the pose does to the data)
    assert np.abs(ro.apply(E, source) - (surface_samples + offset)).max() < 1e-3
    if offset == 0.0:  # 10 km away, |t - t_true| is dominated by the lever arm of the offset
        assert ro.rte(E[:3, 3], T_true[:3, 3]) < 1e-3
    assert out.fitness > 0.99
    assert 1 <= out.num_iterations <= 60
    # fitness as documented, recomputed with a k-d tree at the returned pose
    d, _ = cKDTree(target).query(ro.apply(E, source), distance_upper_bound=0.3)
    assert out.fitness == pytest.approx(np.mean(d < 0.3), abs=1e-3)


def test_icp_identical_clouds(wavy_surface):
    target, normals, _ = wavy_surface
    out = icp_point_to_plane(target, target, normals, np.eye(4), inlier_threshold=0.05)
    assert out.fitness == pytest.approx(1.0)
    assert out.inlier_rmse < 1e-5
    np.testing.assert_allclose(out.transformation, np.eye(4), atol=1e-6)


def test_icp_fitness_counts_only_points_within_inlier_threshold(wavy_surface):
    """Half of the source lifted 1 m off the surface: fitness is the fraction still near it."""
    target, normals, samples = wavy_surface
    source = samples.copy()
    lifted = source[:, 0] > 0.0
    source[lifted, 2] += 1.0
    out = icp_point_to_plane(source, target, normals, np.eye(4), inlier_threshold=0.05, max_iterations=10)
    d, _ = cKDTree(target).query(ro.apply(out.transformation, source), distance_upper_bound=0.05)
    assert out.fitness == pytest.approx(np.mean(d < 0.05), abs=1e-3)
    assert out.fitness == pytest.approx(np.mean(~lifted), abs=0.02)


def test_icp_bad_input(wavy_surface):
    target, normals, samples = wavy_surface
    with pytest.raises(ValueError, match="target_normals"):
        icp_point_to_plane(samples, target, normals[:-1])
    with pytest.raises(ValueError, match="initial"):
        icp_point_to_plane(samples, target, normals, np.eye(3))
    with pytest.raises(ValueError, match="initial"):
        icp_point_to_plane(samples, target, normals, np.full((4, 4), np.nan))
    with pytest.raises(ValueError, match="inlier_threshold"):
        icp_point_to_plane(samples, target, normals, inlier_threshold=0.0)


def test_icp_returns_a_registration_result_that_says_when_nothing_was_close(wavy_surface):
    target, normals, samples = wavy_surface
    near = icp_point_to_plane(samples, target, normals, np.eye(4), inlier_threshold=0.05)
    assert isinstance(near, gcnet.RegistrationResult) and near.converged and near.num_iterations >= 1
    far = icp_point_to_plane(samples + 100.0, target, normals, np.eye(4), inlier_threshold=0.05)
    assert not far.converged and far.fitness == 0.0 and far.inlier_rmse == float("inf")
    assert "inlier_threshold" in far.info["reason"]
