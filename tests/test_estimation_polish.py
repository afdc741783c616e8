"""gcnet.estimation.ransac(polish=...): the GNC polish after the least-squares refit is a switch.

Oracles: the known transform the pairs were made with, and a float64 Kabsch (numpy SVD) on the
inliers the result reports (polish=False returns that least-squares refit as it is).
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import registration_oracles as ro
from gcnet.estimation import ransac

THRESHOLD = 0.06


def known_pairs(seed, n=600, outlier_fraction=0.5, noise="gauss"):
    """(src, tgt, correspondences, R, t, true inlier mask): tgt = R src + t + noise for the inliers,
    uniform in a box around the cloud for the outliers."""
    rng = np.random.default_rng(seed)
    R = Rotation.random(random_state=rng).as_matrix()
    t = rng.uniform(-2, 2, 3)
    src = rng.uniform(-1, 1, (n, 3)) * [2.0, 1.5, 0.5]
    if noise == "gauss":
        offsets = rng.normal(scale=0.01, size=(n, 3))
    else:  # heavy tails: Student-t with 2 degrees of freedom
        offsets = 0.01 * rng.standard_t(2, size=(n, 3))
    tgt = src @ R.T + t + offsets
    outliers = rng.random(n) < outlier_fraction
    tgt[outliers] = rng.uniform(-3, 3, (int(outliers.sum()), 3)) + t
    correspondences = np.stack([np.arange(n), np.arange(n)], axis=1)
    return src, tgt, correspondences, R, t, ~outliers


def kabsch64(src, tgt):
    """The float64 least-squares rigid fit of tgt ~ R src + t (reflection-safe)."""
    cs, ct = src.mean(axis=0), tgt.mean(axis=0)
    U, _, Vt = np.linalg.svd((tgt - ct).T @ (src - cs))
    fix = np.diag([1.0, 1.0, np.sign(np.linalg.det(U @ Vt))])
    R = U @ fix @ Vt
    return R, ct - R @ cs


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_without_polish_a_valid_pose_on_a_known_transform(seed):
    src, tgt, corr, R, t, truly_in = known_pairs(seed)
    result = ransac(src, tgt, corr, THRESHOLD, seed=seed, polish=False)
    assert result.converged
    T = result.transformation
    np.testing.assert_allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9)
    assert abs(np.linalg.det(T[:3, :3]) - 1.0) < 1e-9
    np.testing.assert_array_equal(T[3], [0, 0, 0, 1])
    assert ro.rre_deg(T[:3, :3], R) < 0.5
    assert ro.rte(T[:3, 3], t) < 0.02
    # The mask is the pose's own inliers (float32 residuals: ignore pairs on the threshold).
    residual = np.linalg.norm(ro.apply(T, src) - tgt, axis=1)
    clear = np.abs(residual - THRESHOLD) > 1e-5
    np.testing.assert_array_equal(result.inlier_mask[clear], residual[clear] < THRESHOLD)
    # Nearly every true inlier (Gaussian noise of 0.01 per axis against 0.06) and few others.
    assert result.inlier_mask[truly_in].mean() > 0.97
    assert result.inlier_mask[~truly_in].mean() < 0.02
    assert result.inlier_rmse == pytest.approx(np.sqrt(np.mean(residual[result.inlier_mask] ** 2)), rel=1e-4)
    # Unpolished, the pose is the least-squares fit of its inliers (float32 arithmetic inside).
    R_ls, t_ls = kabsch64(src[result.inlier_mask], tgt[result.inlier_mask])
    assert ro.rre_deg(T[:3, :3], R_ls) < 1e-3
    assert ro.rte(T[:3, 3], t_ls) < 1e-4


@pytest.mark.parametrize("seed", [0, 3])
@pytest.mark.parametrize("noise", ["gauss", "student-t"])
def test_default_is_polish_true_exactly(seed, noise):
    src, tgt, corr, *_ = known_pairs(seed, noise=noise)
    default = ransac(src, tgt, corr, THRESHOLD, seed=seed)
    polished = ransac(src, tgt, corr, THRESHOLD, seed=seed, polish=True)
    np.testing.assert_array_equal(default.transformation, polished.transformation)
    np.testing.assert_array_equal(default.inlier_mask, polished.inlier_mask)
    assert default.inlier_rmse == polished.inlier_rmse
    assert default.num_iterations == polished.num_iterations
    assert default.fitness == polished.fitness


def test_the_switch_changes_only_the_final_fit():
    # The hypothesis search is the same either way (same draws); on heavy-tailed noise the
    # polish moves the pose.
    src, tgt, corr, *_ = known_pairs(4, noise="student-t")
    on = ransac(src, tgt, corr, THRESHOLD, seed=4, polish=True)
    off = ransac(src, tgt, corr, THRESHOLD, seed=4, polish=False)
    assert on.num_iterations == off.num_iterations
    assert not np.array_equal(on.transformation, off.transformation)


def test_polish_helps_on_heavy_tailed_noise():
    # What the default is for: the median translation error over a few pairs with Student-t
    # noise is several times lower polished (measured 4.4x over 40 pairs; 2x asked here).
    errors_on, errors_off = [], []
    for seed in range(10):
        src, tgt, corr, R, t, _ = known_pairs(seed, noise="student-t")
        on = ransac(src, tgt, corr, THRESHOLD, seed=seed)
        off = ransac(src, tgt, corr, THRESHOLD, seed=seed, polish=False)
        errors_on.append(ro.rte(on.transformation[:3, 3], t))
        errors_off.append(ro.rte(off.transformation[:3, 3], t))
    assert 2 * np.median(errors_on) < np.median(errors_off), (errors_on, errors_off)
