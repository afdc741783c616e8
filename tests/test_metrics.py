"""gcnet.evaluation.metrics against independent computations: scipy rotations, the mean squared
displacement of known points, the 3DMatch ground truth files (the official ones where
../shared/data is, synthetic ones in their layout everywhere), and closed-form answers."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation

from conftest import REAL_BENCHMARK
from gcnet import io
from gcnet.evaluation import metrics as m

seeds = st.integers(0, 2**32 - 1)


def pose(rotation: Rotation, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = rotation.as_matrix(), t
    return T


def random_poses(n, seed, scale=2.0):
    rng = np.random.default_rng(seed)
    return np.stack([pose(Rotation.random(random_state=rng), rng.uniform(-scale, scale, 3)) for _ in range(n)])


def perturbation(angle_deg, translation, seed):
    """A pose that rotates by angle_deg about a random axis and translates by |translation|."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    direction = rng.normal(size=3)
    rotation = Rotation.from_rotvec(np.radians(angle_deg) * axis / np.linalg.norm(axis))
    return pose(rotation, translation * direction / np.linalg.norm(direction))


def skew(p):
    x, y, z = p
    return np.array([[0, -z, y], [z, 0, -x], [-y, x, 0]])


def information_matrix(points):
    """The 3DMatch Sigma: sum over points of J^T J, J = [I, -2 [p]_x] for xi = (t, q_xyz)."""
    sigma = np.zeros((6, 6))
    for p in points:
        J = np.hstack([np.eye(3), -2 * skew(p)])
        sigma += J.T @ J
    return sigma


# ------------------------------------------------------------------------------ RRE, RTE


def test_rre_matches_the_scipy_relative_rotation_angle():
    rng = np.random.default_rng(0)
    R_gt = Rotation.random(300, random_state=rng)
    # Angles spread over [0, 180] degrees, including exactly 0 and 180.
    angles = np.concatenate([[0.0, 180.0, 1e-3], rng.uniform(0, 180, 297)])
    axes = rng.normal(size=(300, 3))
    delta = Rotation.from_rotvec(np.radians(angles)[:, None] * axes / np.linalg.norm(axes, axis=1, keepdims=True))
    R_est = R_gt * delta
    expected = np.degrees(np.linalg.norm((R_gt.inv() * R_est).as_rotvec(), axis=1))
    got = m.relative_rotation_error(R_est.as_matrix(), R_gt.as_matrix())
    assert got.shape == (300,)
    # arccos near 0 and 180 degrees keeps only about sqrt(eps) of the angle.
    np.testing.assert_allclose(got, expected, atol=2e-5)
    np.testing.assert_allclose(got, angles, atol=2e-5)


def test_rre_single_pair_is_a_float_and_batches_broadcast():
    R = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    assert m.relative_rotation_error(R, np.eye(3)) == pytest.approx(30.0)
    assert isinstance(m.relative_rotation_error(R, np.eye(3)), float)
    np.testing.assert_allclose(m.relative_rotation_error(np.stack([R, np.eye(3)]), np.eye(3)), [30.0, 0.0], atol=1e-6)


rotations = seeds.map(lambda s: Rotation.random(random_state=s).as_matrix())


@given(a=rotations, b=rotations)
def test_rre_is_symmetric_and_in_range(a, b):
    forward, backward = m.relative_rotation_error(a, b), m.relative_rotation_error(b, a)
    assert forward == pytest.approx(backward, abs=1e-9)
    assert 0.0 <= forward <= 180.0


@given(a=rotations)
def test_rre_of_a_rotation_with_itself_is_zero(a):
    assert m.relative_rotation_error(a, a) == pytest.approx(0.0, abs=1e-5)


@given(matrix=hnp.arrays(np.float64, (3, 3), elements=st.floats(-10, 10)))
def test_rre_stays_in_range_for_any_matrix(matrix):
    assert 0.0 <= m.relative_rotation_error(matrix, np.eye(3)) <= 180.0  # clipped, never NaN


def test_rte_and_transformation_errors():
    assert m.relative_translation_error([3.0, 4.0, 0.0], [0.0, 0.0, 0.0]) == 5.0
    T_gt = random_poses(4, 1)
    T_est = T_gt @ perturbation(10.0, 0.0, 2)  # rotate about the source origin only
    T_est[:, :3, 3] = T_gt[:, :3, 3] + [0.0, 0.3, 0.4]
    rre, rte = m.transformation_errors(T_est, T_gt)
    np.testing.assert_allclose(rre, 10.0, atol=1e-6)
    np.testing.assert_allclose(rte, 0.5, atol=1e-12)


def test_shape_errors_name_the_argument():
    with pytest.raises(ValueError, match="R_est"):
        m.relative_rotation_error(np.eye(4), np.eye(3))
    with pytest.raises(ValueError, match="t_gt"):
        m.relative_translation_error(np.zeros(3), np.zeros(2))
    with pytest.raises(ValueError, match="T_est"):
        m.registration_recall_rre_rte(np.eye(4), np.eye(4)[None])


# ------------------------------------------------------------------------------ IR, FMR


def test_inlier_ratio_with_known_residuals():
    rng = np.random.default_rng(3)
    T = random_poses(1, 4)[0]
    src = rng.uniform(-1, 1, (100, 3))
    # residual lengths 0.001, 0.003, ..., 0.199 (none on a threshold): 50 below 0.10 m, 25 below 0.05
    lengths = (np.arange(100) + 0.5) * 0.002
    directions = rng.normal(size=(100, 3))
    offsets = lengths[:, None] * directions / np.linalg.norm(directions, axis=1, keepdims=True)
    tgt = src @ T[:3, :3].T + T[:3, 3] + offsets
    assert m.inlier_ratio(src, tgt, T) == pytest.approx(0.50)
    assert m.inlier_ratio(src, tgt, T, threshold=0.05) == pytest.approx(0.25)
    assert m.inlier_ratio(np.zeros((0, 3)), np.zeros((0, 3)), T) == 0.0


def test_inlier_ratio_on_correspondences_matches_their_labels(correspondence_set):
    """Correspondences with known inlier labels (conftest's `correspondence_set`: the real
    3DLoMatch demo set with its 85 labelled inliers, or a synthetic set with inliers by
    construction): the inlier ratio under the ground truth is the labels' mean."""
    folder, truth = correspondence_set
    corr = np.loadtxt(folder / "corr.txt")
    labels = np.loadtxt(folder / "label.txt")
    T = io.read_pose(folder / "GTmat.txt")
    assert m.inlier_ratio(corr[:, :3], corr[:, 3:], T) == pytest.approx(labels.mean())
    expected = 85 if truth is None else int(truth.labels.sum())  # data/README.md: 85 inliers
    assert int(round(m.inlier_ratio(corr[:, :3], corr[:, 3:], T) * len(corr))) == expected


def test_feature_matching_recall_pair_and_scene_averages():
    ratios = [0.10, 0.01, 0.20, 0.30, 0.05]  # 0.05 is not above 5 %
    scenes = ["a", "a", "b", "b", "b"]
    assert m.feature_matching_recall(ratios) == pytest.approx(3 / 5)
    assert m.feature_matching_recall(ratios, scenes) == pytest.approx((1 / 2 + 2 / 3) / 2)
    assert m.feature_matching_recall(ratios, threshold=0.15) == pytest.approx(2 / 5)


# ------------------------------------------------------------------------ 3DMatch RMSE


@pytest.mark.parametrize("seed", range(6))
def test_rmse_sq_approximates_the_mean_squared_displacement_of_the_points(seed):
    # Points away from the origin, so that translation and rotation terms couple and a wrong
    # sign of q or of [p]_x would show.
    rng = np.random.default_rng(seed)
    points = rng.uniform(-1.0, 1.0, (400, 3)) + rng.uniform(-2.0, 2.0, 3)
    sigma = information_matrix(points)
    T_gt = random_poses(1, seed + 100)[0]
    D = perturbation(1.5, 0.03, seed + 200)  # a small error, in the source frame
    T_est = T_gt @ D
    moved = points @ T_est[:3, :3].T + T_est[:3, 3]
    truth = points @ T_gt[:3, :3].T + T_gt[:3, 3]
    msd = np.mean(np.sum((moved - truth) ** 2, axis=1))
    assert m.registration_rmse_sq(T_est, T_gt, sigma) == pytest.approx(msd, rel=0.03)


def test_rmse_sq_of_a_pure_translation_is_its_squared_length():
    points = np.random.default_rng(1).uniform(-1, 1, (50, 3))
    sigma = information_matrix(points)
    T_gt = random_poses(1, 5)[0]
    shift = np.eye(4)
    shift[:3, 3] = [0.1, -0.2, 0.2]
    assert m.registration_rmse_sq(T_gt @ shift, T_gt, sigma) == pytest.approx(0.09, rel=1e-12)


@given(seed=seeds)
def test_rmse_sq_depends_only_on_the_relative_error(seed):
    sigma = information_matrix(np.random.default_rng(seed).uniform(-2, 2, (20, 3)))
    T_a, T_b = random_poses(2, seed)
    D = perturbation(20.0, 0.5, seed)
    assert m.registration_rmse_sq(T_a @ D, T_a, sigma) == pytest.approx(m.registration_rmse_sq(T_b @ D, T_b, sigma), rel=1e-9)
    assert m.registration_rmse_sq(T_a, T_a, sigma) == pytest.approx(0.0, abs=1e-20)


def test_quaternion_matches_scipy_including_half_turns():
    rng = np.random.default_rng(0)
    rotations = Rotation.concatenate(
        [Rotation.random(200, random_state=rng), Rotation.from_rotvec(np.pi * np.eye(3)), Rotation.from_rotvec([[0, 0, 1e-9]])]
    )
    expected = rotations.as_quat()[:, [3, 0, 1, 2]]  # scipy: (x, y, z, w)
    expected *= np.where(expected[:, :1] < 0, -1, 1)
    got = m._quaternion_wxyz(rotations.as_matrix())
    # A half turn has w = 0, where q and -q are both "real part >= 0": compare up to sign there.
    flip = np.sign(np.sum(got * expected, axis=1))[:, None]
    np.testing.assert_allclose(got * flip, expected, atol=1e-12)
    assert (got[:, 0] >= 0).all()


# -------------------------------------------------------------------------- recalls


def test_3dmatch_recall_pair_and_scene_averages_and_the_consecutive_rule():
    points = np.random.default_rng(2).uniform(-1, 1, (30, 3))
    sigma = np.broadcast_to(information_matrix(points), (5, 6, 6))
    T_gt = random_poses(5, 3)
    offsets = [0.0, 0.1, 0.3, 0.0, 0.3]  # rmse 0, 0.1, 0.3 m: the 0.3 m pairs fail
    T_est = T_gt.copy()
    T_est[:, :3, 3] += np.array(offsets)[:, None] * [1.0, 0.0, 0.0]
    pairs = [(0, 2), (0, 5), (3, 9), (4, 5), (1, 8)]  # (4, 5) is consecutive: not evaluated
    scenes = ["a", "a", "a", "b", "b"]
    result = m.registration_recall_3dmatch(T_est, T_gt, sigma, pairs=pairs, scenes=scenes)
    np.testing.assert_array_equal(result.evaluated, [True, True, True, False, True])
    np.testing.assert_array_equal(result.success, [True, True, False, False, False])
    assert result.recall == pytest.approx(2 / 4)
    assert result.per_scene == pytest.approx({"a": 2 / 3, "b": 0.0})
    assert result.scene_recall == pytest.approx(1 / 3)
    np.testing.assert_allclose(result.rmse_sq, np.square(offsets), atol=1e-12)


def test_nan_estimate_counts_as_a_failure():
    T_gt = random_poses(3, 4)
    T_est = T_gt.copy()
    T_est[1] = np.nan
    sigma = np.broadcast_to(information_matrix(np.eye(3)), (3, 6, 6))
    assert m.registration_recall_3dmatch(T_est, T_gt, sigma).recall == pytest.approx(2 / 3)
    assert m.registration_recall_rre_rte(T_est, T_gt).recall == pytest.approx(2 / 3)
    with pytest.raises(ValueError, match="T_gt contains NaN"):
        m.registration_recall_rre_rte(T_gt, T_est)


def test_no_evaluated_pair_is_an_error():
    T = random_poses(2, 0)
    with pytest.raises(ValueError, match="no pair to evaluate"):
        m.registration_recall_rre_rte(T, T, pairs=[(0, 1), (3, 2)])


def test_rre_rte_recall_thresholds_are_strict():
    T_gt = random_poses(4, 6)
    errors = [(14.9, 0.0), (15.1, 0.0), (0.0, 0.299), (0.0, 0.301)]
    T_est = np.stack([T @ perturbation(a, 0.0, k) for k, (T, (a, _)) in enumerate(zip(T_gt, errors))])
    T_est[:, :3, 3] = T_gt[:, :3, 3] + np.array([t for _, t in errors])[:, None] * [0.0, 0.0, 1.0]
    result = m.registration_recall_rre_rte(T_est, T_gt)
    np.testing.assert_array_equal(result.success, [True, False, True, False])
    np.testing.assert_allclose(result.rre, [14.9, 15.1, 0.0, 0.0], atol=1e-5)


def test_kitti_recall_averages_errors_over_successes():
    T_gt = random_poses(4, 7, scale=30.0)
    specs = [(1.0, 0.5), (2.0, 1.5), (10.0, 0.1), (1.0, 3.0)]  # the last two fail (RRE, RTE)
    T_est = np.stack([T @ perturbation(a, 0.0, k) for k, (T, (a, _)) in enumerate(zip(T_gt, specs))])
    T_est[:, :3, 3] = T_gt[:, :3, 3] + np.array([t for _, t in specs])[:, None] * [0.6, 0.8, 0.0]
    result = m.kitti_recall(T_est, T_gt)
    assert result.recall == pytest.approx(0.5)
    assert result.successful_rre == pytest.approx(1.5, abs=1e-6)
    assert result.successful_rte == pytest.approx(1.0)


# ------------------------------------------------------------------- 3DMatch ground truth files
# `benchmark_gt` (conftest): the official gt.log / gt.info where ../shared/data is, and everywhere
# synthetic files in their layout whose information matrices hold known points.


def read_suite(root, suite):
    T, info, pairs, scenes = [], [], [], []
    for folder in sorted(p for p in (root / suite).iterdir() if p.is_dir()):
        for log, inf in zip(io.read_gt_log(folder / "gt.log"), io.read_gt_info(folder / "gt.info")):
            T.append(log.T)
            info.append(inf.info)
            pairs.append((log.i, log.j))
            scenes.append(folder.name)
    return np.stack(T), np.stack(info), np.array(pairs), scenes


@pytest.mark.parametrize("suite", ["3DMatch", "3DLoMatch"])
def test_ground_truth_passes_and_a_30cm_offset_fails(benchmark_gt, suite):
    root, truth = benchmark_gt
    T_gt, info, pairs, scenes = read_suite(root, suite)
    if truth is None:
        expected_scenes, evaluated = REAL_BENCHMARK[suite]["scenes"], REAL_BENCHMARK[suite]["evaluated"]
    else:  # counted on the pairs written
        expected_scenes = len(truth[suite])
        evaluated = sum(abs(i - j) > 1 for scene in truth[suite].values() for i, j, _ in scene.log)
    exact = m.registration_recall_3dmatch(T_gt, T_gt, info, pairs=pairs, scenes=scenes)
    assert exact.recall == 1.0 and exact.scene_recall == 1.0 and len(exact.per_scene) == expected_scenes
    assert int(exact.evaluated.sum()) == evaluated  # pairs with |i - j| > 1
    assert np.abs(exact.rmse_sq).max() < 1e-12

    def shifted(distance):  # the same translation error for every pair, in the target frame
        T = T_gt.copy()
        T[:, :3, 3] += distance * np.array([0.0, 0.6, 0.8])
        return m.registration_recall_3dmatch(T, T_gt, info, pairs=pairs, scenes=scenes)

    far, near = shifted(0.3), shifted(0.15)
    assert far.recall == 0.0
    # Sigma's translation block is N I, so the error is |R_gt^-1 d|^2 = 0.09 up to the files'
    # ~7e-4 departure from orthonormal rotations.
    np.testing.assert_allclose(far.rmse_sq, 0.09, rtol=2e-3)
    assert near.recall == 1.0


def test_ground_truth_small_rotation_error_matches_the_points_it_moves(benchmark_gt):
    # The gt.info of a pair encodes that pair's point cloud: a rotation error about the source
    # origin costs much more than the same rotation about the points' centroid.
    root, truth = benchmark_gt
    T_gt, info, pairs, scenes = read_suite(root, "3DMatch")
    # With J = [I, -2 [p]_x] every pair's points lie in front of the depth camera (z > 0);
    # the opposite sign convention would put them all behind it.
    assert (info[:, 0, 4] > 0).all()
    sigma = info[0]
    n = sigma[0, 0]
    # Sigma's (t, q) block is -2 sum [p]_x = -2 n [c]_x: it holds the centroid c of the points.
    centroid = np.array([sigma[1, 5], sigma[2, 3], sigma[0, 4]]) / (2 * n)
    R = Rotation.from_rotvec([0.0, 0.0, np.radians(2.0)])
    about_origin = pose(R, np.zeros(3))
    about_centroid = pose(R, centroid - R.apply(centroid))
    e_origin = m.registration_rmse_sq(T_gt[0] @ about_origin, T_gt[0], sigma)
    e_centroid = m.registration_rmse_sq(T_gt[0] @ about_centroid, T_gt[0], sigma)
    # Mean squared displacement about the origin = about the centroid + the centroid's own.
    moved = R.apply(centroid) - centroid
    assert e_origin == pytest.approx(e_centroid + moved @ moved, rel=0.02)
    assert e_centroid < e_origin
    if truth is not None:  # the points behind the synthetic Sigma are known: move them
        points = truth["3DMatch"][scenes[0]].points[tuple(pairs[0])]
        for error, delta in ((e_origin, about_origin), (e_centroid, about_centroid)):
            msd = np.mean(np.sum((points @ delta[:3, :3].T + delta[:3, 3] - points) ** 2, axis=1))
            assert error == pytest.approx(msd, rel=0.01)


# ------------------------------------------------------------------------------ MVP-RG


def test_mvp_losses_closed_form():
    T_gt = random_poses(2, 8)
    # A rotation about z by theta moves a point at radius r from the z axis by 2 r sin(theta / 2).
    theta, radius = np.radians(30.0), 0.5
    ring = radius * np.stack([np.cos(np.arange(8)), np.sin(np.arange(8)), np.linspace(-1, 1, 8)], axis=1)
    T_est = np.stack([T_gt[0] @ pose(Rotation.from_rotvec([0, 0, theta]), np.zeros(3)), T_gt[1].copy()])
    T_est[1, :3, 3] += [0.0, 0.0, 0.2]
    losses = m.mvp_losses(T_est, T_gt, [ring, ring[:3]])
    assert losses.L_R == pytest.approx(15.0)
    assert losses.L_t == pytest.approx(np.linalg.norm(T_est[0, :3, 3] - T_gt[0, :3, 3]) / 2 + 0.1)
    assert losses.L_RMSE == pytest.approx((2 * radius * np.sin(theta / 2) + 0.2) / 2)


def test_mvp_losses_against_a_per_point_loop():
    rng = np.random.default_rng(9)
    T_gt = random_poses(3, 10)
    T_est = np.stack([T @ perturbation(5.0, 0.1, k) for k, T in enumerate(T_gt)])
    clouds = rng.uniform(-1, 1, (3, 64, 3))
    homogeneous = np.concatenate([clouds, np.ones((3, 64, 1))], axis=2)
    per_pair = [np.mean([np.linalg.norm(Te @ x - Tg @ x) for x in c]) for Te, Tg, c in zip(T_est, T_gt, homogeneous)]
    losses = m.mvp_losses(T_est, T_gt, clouds)
    assert losses.L_RMSE == pytest.approx(np.mean(per_pair), rel=1e-12)
    assert losses.L_R == pytest.approx(5.0, abs=1e-5)
