"""gcnet.transforms against closed forms, scipy's rotations and numpy oracles; the inline
expressions it replaces, bit for bit; and the errors, each naming the argument."""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st
from scipy import stats
from scipy.spatial.transform import Rotation

from gcnet import transforms as tf
from gcnet.evaluation import metrics
from registration_oracles import scipy_rigid
from strategies import rigid_transforms


def known(seed: int, scale: float = 10.0) -> np.ndarray:
    """A rigid (4, 4) from scipy, not from the module under test."""
    return scipy_rigid(seed, scale)


def same_bits(a: np.ndarray, b: np.ndarray) -> bool:
    return a.dtype == b.dtype and a.shape == b.shape and a.tobytes() == b.tobytes()


# ------------------------------------------------------------------------- closed forms


def test_apply_a_quarter_turn_about_z_and_a_shift():
    T = np.array([[0.0, -1, 0, 1], [1, 0, 0, 2], [0, 0, 1, 3], [0, 0, 0, 1]])  # R_z(90 deg), t = (1, 2, 3)
    points = np.array([[1.0, 0, 0], [0, 1, 0], [0, 0, 1], [2, 3, 4]])
    np.testing.assert_array_equal(tf.apply(T, points), [[1, 3, 3], [0, 2, 3], [1, 2, 4], [-2, 4, 7]])
    np.testing.assert_array_equal(tf.rotate(T, points), [[0, 1, 0], [-1, 0, 0], [0, 0, 1], [-3, 2, 4]])


def test_apply_matches_a_per_point_loop():
    rng = np.random.default_rng(0)
    T, points = known(1), rng.normal(size=(50, 3)) * 5
    want = np.array([T[:3, :3] @ p + T[:3, 3] for p in points])  # p_target = R p_source + t
    np.testing.assert_allclose(tf.apply(T, points), want, rtol=0, atol=1e-12)


def test_apply_keeps_batch_axes_and_single_points():
    T, rng = known(2), np.random.default_rng(2)
    batch = rng.normal(size=(4, 5, 3))
    np.testing.assert_allclose(tf.apply(T, batch).reshape(-1, 3), tf.apply(T, batch.reshape(-1, 3)), atol=1e-12)
    assert tf.apply(T, [1.0, 2.0, 3.0]).shape == (3,)
    assert tf.apply(T, np.zeros((0, 3))).shape == (0, 3)


def test_invert_is_the_transpose_form_and_matches_the_general_inverse():
    T = known(3)
    inverse = tf.invert(T)
    np.testing.assert_array_equal(inverse[:3, :3], T[:3, :3].T)  # exactly R^T
    np.testing.assert_array_equal(inverse[3], [0, 0, 0, 1])
    np.testing.assert_allclose(inverse, np.linalg.inv(T), atol=1e-12)


def test_from_rotation_translation_places_the_blocks():
    R = Rotation.from_euler("x", 30, degrees=True).as_matrix()
    T = tf.from_rotation_translation(R, (1.0, -2.0, 0.5))
    assert T.dtype == np.float64
    want = np.vstack([np.hstack([R, [[1.0], [-2.0], [0.5]]]), [[0.0, 0.0, 0.0, 1.0]]])
    np.testing.assert_array_equal(T, want)


@pytest.mark.parametrize("angles", [(0.3, 0.0, 0.0), (0.0, -0.7, 0.0), (0.0, 0.0, 1.1), (2.0, -0.4, 0.9)])
def test_euler_zyx_is_scipy_intrinsic_zyx(angles):
    want = Rotation.from_euler("ZYX", angles).as_matrix()  # intrinsic: R_z(yaw) R_y(pitch) R_x(roll)
    np.testing.assert_allclose(tf.euler_zyx(*angles), want, atol=1e-15)


def test_pose_errors_closed_form():
    T_gt = known(4)
    turn = np.eye(4)
    turn[:3, :3] = Rotation.from_rotvec(np.radians(25.0) * np.array([0.6, 0.0, 0.8])).as_matrix()
    T_est = T_gt @ turn
    T_est[:3, 3] = T_gt[:3, 3] + [3.0, 0.0, 4.0]
    rre, rte = tf.transformation_errors(T_est, T_gt)
    assert rre == pytest.approx(25.0, abs=1e-9) and rte == pytest.approx(5.0, abs=1e-12)
    batch = tf.transformation_errors(np.stack([T_est, T_gt, np.full((4, 4), np.nan)]), np.stack([T_gt] * 3))
    np.testing.assert_allclose(batch[0][:2], [25.0, 0.0], atol=1e-6)
    assert np.isnan(batch[0][2]) and np.isnan(batch[1][2])  # a method that gave up: NaN, not an error


def test_metrics_re_exports_the_same_pose_errors():
    assert metrics.transformation_errors is tf.transformation_errors
    assert metrics.relative_rotation_error is tf.relative_rotation_error
    assert metrics.relative_translation_error is tf.relative_translation_error


# ------------------------------------------------------------------------- properties


@given(T=rigid_transforms())
def test_invert_times_T_is_the_identity(T):
    np.testing.assert_allclose(tf.compose(tf.invert(T), T), np.eye(4), atol=1e-12)
    np.testing.assert_allclose(tf.compose(T, tf.invert(T)), np.eye(4), atol=1e-12)


@given(A=rigid_transforms(), B=rigid_transforms(), C=rigid_transforms())
def test_compose_is_associative(A, B, C):
    left = tf.compose(tf.compose(A, B), C)
    right = tf.compose(A, tf.compose(B, C))
    np.testing.assert_allclose(left, right, rtol=0, atol=1e-10)
    np.testing.assert_array_equal(tf.compose(A, B, C), left)  # left to right, as A @ B @ C


@given(A=rigid_transforms(), B=rigid_transforms(), seed=st.integers(0, 2**32 - 1))
def test_applying_a_composition_applies_the_right_factor_first(A, B, seed):
    points = np.random.default_rng(seed).uniform(-50, 50, (20, 3))
    np.testing.assert_allclose(tf.apply(tf.compose(A, B), points), tf.apply(A, tf.apply(B, points)), atol=1e-9)
    np.testing.assert_allclose(tf.invert(tf.compose(A, B)), tf.compose(tf.invert(B), tf.invert(A)), atol=1e-10)


@given(T=rigid_transforms())
def test_drawn_transforms_are_rigid_and_errors_vanish_against_themselves(T):
    assert tf.rigidity_problem(T) is None
    np.testing.assert_array_equal(tf.as_transform(T), T)
    rre, rte = tf.transformation_errors(T, T)
    assert rre < 1e-5 and rte == 0.0  # arccos near 1 loses digits: ~1e-6 deg at worst


# ----------------------------------------------------------- the inline forms, bit for bit


def _layouts(points: np.ndarray):
    """The same values as C-contiguous, Fortran-ordered, strided and gathered arrays."""
    yield points
    yield np.asfortranarray(points)
    yield np.repeat(points, 2, axis=0)[::2]
    yield points[np.random.default_rng(0).permutation(len(points))]


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("n", [1, 3, 7, 100, 5000, 70000])
def test_apply_and_rotate_give_the_bits_of_the_inline_expressions(dtype, n):
    rng = np.random.default_rng(n)
    T = known(n, scale=1e3)
    R = T[:3, :3].copy()
    for points in _layouts((rng.normal(size=(n, 3)) * 300).astype(dtype)):
        got = tf.apply(T, points)
        assert got.dtype == np.float64
        assert same_bits(got, points @ T[:3, :3].T + T[:3, 3])
        assert same_bits(tf.rotate(T, points), points @ T[:3, :3].T)  # directions under a transform
        assert same_bits(tf.rotate(R, points), points @ R.T)  # a (3, 3) rotation
        assert same_bits(tf.rotate(R.tolist(), points), points @ np.asarray(R.tolist(), dtype=np.float64).T)


def test_apply_of_a_difference_of_poses_gives_the_inline_bits():
    # evaluation/records: the point error x @ (T - T_gt)[:3, :3].T + (T - T_gt)[:3, 3]
    x = np.random.default_rng(5).normal(size=(1000, 3)).astype(np.float32)
    T, T_gt = known(5), known(6)
    want = np.asarray(x, dtype=np.float64) @ (T - T_gt)[:3, :3].T + (T - T_gt)[:3, 3]
    assert same_bits(tf.apply(T - T_gt, np.asarray(x, dtype=np.float64)), want)


def test_compose_and_invert_give_the_bits_of_the_inline_forms():
    A, B, C = known(7), known(8), known(9)
    assert same_bits(tf.compose(A, B), A @ B)
    assert same_bits(tf.compose(A, B, C), A @ B @ C)
    R, t = A[:3, :3], A[:3, 3]
    want = np.eye(4)
    want[:3, :3], want[:3, 3] = R.T, -R.T @ t
    assert same_bits(tf.invert(A), want)


def test_compose_of_one_transform_is_a_copy():
    T = known(10)
    out = tf.compose(T)
    out[0, 0] = 7.0
    assert T[0, 0] != 7.0


# ------------------------------------------------------------------------ random rotations


def test_random_rotation_is_the_rotation_of_a_normalised_gaussian_quaternion():
    for seed in range(50):
        q = np.random.default_rng(seed).normal(size=4)  # (w, x, y, z)
        want = Rotation.from_quat([q[1], q[2], q[3], q[0]]).as_matrix()  # scipy: (x, y, z, w)
        np.testing.assert_allclose(tf.random_rotation(np.random.default_rng(seed)), want, atol=1e-15)


def test_random_rotation_draws_exactly_four_normals():
    rng, reference = np.random.default_rng(11), np.random.default_rng(11)
    tf.random_rotation(rng)
    reference.normal(size=4)
    assert rng.normal() == reference.normal()  # the synthetic data depend on the draw order


def _haar_statistics(Rs: np.ndarray) -> tuple[float, float]:
    """(max |mean entry|, KS p-value of the rotation angles) of (K, 3, 3) rotations. Under the
    Haar measure E[R] = 0 (each entry has standard deviation 1/sqrt(3), so 0.004 over 20000
    draws) and the angle a has the density (1 - cos a) / pi on [0, pi]."""
    angles = np.arccos(np.clip((np.trace(Rs, axis1=1, axis2=2) - 1) / 2, -1, 1))
    return float(np.abs(Rs.mean(axis=0)).max()), stats.kstest(angles, lambda a: (a - np.sin(a)) / math.pi).pvalue


def test_random_rotations_are_proper_and_uniform():
    rng = np.random.default_rng(12)
    Rs = np.stack([tf.random_rotation(rng) for _ in range(20000)])
    np.testing.assert_allclose(Rs @ Rs.transpose(0, 2, 1), np.broadcast_to(np.eye(3), Rs.shape), atol=1e-14)
    np.testing.assert_allclose(np.linalg.det(Rs), 1.0, atol=1e-14)
    mean, pvalue = _haar_statistics(Rs)
    assert mean < 0.02 and pvalue > 1e-3


def test_the_uniformity_statistics_catch_biased_draws():
    rng = np.random.default_rng(13)
    about_z = Rotation.from_euler("z", rng.uniform(0, 2 * np.pi, (20000, 1))).as_matrix()
    assert _haar_statistics(about_z)[0] > 0.5  # E[R_zz] = 1
    euler = Rotation.from_euler("ZYX", rng.uniform(0, 2 * np.pi, (20000, 3))).as_matrix()
    assert _haar_statistics(euler)[1] < 1e-6  # uniform Euler angles are not uniform rotations


# --------------------------------------------------------------------------- rigidity


def test_rigidity_problem_names_what_is_wrong():
    T = known(14)
    assert tf.rigidity_problem(T) is None
    scaled = T.copy()
    scaled[:3, :3] *= 1.01
    assert "R^T R" in tf.rigidity_problem(scaled)
    reflected = T.copy()
    reflected[:3, 0] *= -1
    assert "det R" in tf.rigidity_problem(reflected)
    assert "last row" in tf.rigidity_problem(np.vstack([T[:3], [0, 0, 1, 1]]))
    assert "NaN" in tf.rigidity_problem(np.full((4, 4), np.nan))
    assert "shape" in tf.rigidity_problem(np.eye(3))


@pytest.mark.parametrize("shear, rigid_enough", [(5e-4, True), (2e-3, False)])
def test_rigid_tolerance_is_1e3(shear, rigid_enough):
    # R (I + shear E01) keeps det R = 1 and puts exactly `shear` off the diagonal of R^T R.
    T = known(15)
    T[:3, :3] = T[:3, :3] @ (np.eye(3) + shear * np.eye(3, k=1) * [[1], [0], [0]])
    assert (tf.rigidity_problem(T) is None) == rigid_enough
    assert tf.rigidity_problem(T, atol=1e-2) is None


def test_as_transform_refuses_a_scaled_matrix_and_a_reflection():
    with pytest.raises(ValueError, match=r"pose is not a rigid transform: max \|R\^T R - I\| .* tolerance 0.001"):
        tf.as_transform(np.diag([2.0, 2.0, 2.0, 1.0]), "pose")
    with pytest.raises(ValueError, match=r"pose is not a rigid transform: det R = -1"):
        tf.as_transform(np.diag([1.0, 1.0, -1.0, 1.0]), "pose")
    assert tf.as_transform(np.diag([1.0, 1.0, 1.0004, 1.0]), atol=1e-3).shape == (4, 4)


def test_as_transform_returns_a_new_float64_array():
    T = known(16).astype(np.float32)
    out = tf.as_transform(T)
    assert out.dtype == np.float64 and out is not T
    same = known(16)
    assert tf.as_transform(same) is not same


# ----------------------------------------------------------------------------- bad inputs


@pytest.mark.parametrize(
    "call, error, message",
    [
        (lambda: tf.apply(np.eye(4), np.zeros((5, 2))), ValueError, r"points must have shape \(\.\.\., 3\)"),
        (lambda: tf.apply(np.eye(3), np.zeros((5, 3))), ValueError, r"T must have shape \(4, 4\)"),
        (lambda: tf.apply(np.full((4, 4), np.nan), np.zeros((5, 3))), ValueError, "T contains NaN"),
        (lambda: tf.apply(np.eye(4), "points"), TypeError, "points must be a numeric array"),
        (lambda: tf.rotate(np.eye(2), np.zeros((5, 3))), ValueError, r"rotation must have shape \(3, 3\)"),
        (lambda: tf.rotate(np.eye(3), np.zeros(4)), ValueError, "vectors must have shape"),
        (lambda: tf.invert(np.diag([2.0, 1.0, 1.0, 1.0])), ValueError, "T is not a rigid transform"),
        (lambda: tf.invert(np.eye(4)[:3]), ValueError, r"T must have shape \(4, 4\)"),
        (lambda: tf.compose(), ValueError, "at least one transform"),
        (lambda: tf.compose(np.eye(4), np.full((4, 4), np.inf)), ValueError, r"transforms\[1\] contains NaN"),
        (lambda: tf.compose(np.eye(4), np.eye(3)), ValueError, r"transforms\[1\] must have shape"),
        (lambda: tf.from_rotation_translation(2 * np.eye(3), np.zeros(3)), ValueError, "rotation is not a rotation"),
        (lambda: tf.from_rotation_translation(np.eye(3), np.zeros(2)), ValueError, "translation must have shape"),
        (lambda: tf.from_rotation_translation(np.eye(3), [0.0, np.nan, 0.0]), ValueError, "translation contains NaN"),
        (lambda: tf.as_transform(np.eye(3), "T_target_source"), ValueError, r"T_target_source must have shape \(4, 4\)"),
        (lambda: tf.as_transform([[np.nan] * 4] * 4, "T_gt"), ValueError, "T_gt contains NaN"),
        (lambda: tf.as_transform("eye", "T_gt"), TypeError, "T_gt must be a numeric array"),
        (lambda: tf.random_rotation(np.random.RandomState(0)), TypeError, "rng must be a numpy.random.Generator"),
        (lambda: tf.random_rotation(0), TypeError, "rng must be a numpy.random.Generator"),
        (lambda: tf.transformation_errors(np.eye(3), np.eye(4)), ValueError, "T_est must have shape"),
        (lambda: tf.relative_translation_error(np.zeros(3), np.zeros(2)), ValueError, "t_gt must have shape"),
    ],
    ids=lambda value: None if callable(value) or isinstance(value, type) else value[:40],
)
def test_bad_inputs_name_the_argument(call, error, message):
    with pytest.raises(error, match=message):
        call()
