"""Rigid transforms as 4x4 float64 matrices: apply, invert, compose, build, check, draw, compare.

Frames: a transform named ``T_a_b`` maps points of frame ``b`` into frame ``a``,
``p_a = R @ p_b + t`` with ``R = T_a_b[:3, :3]`` and ``t = T_a_b[:3, 3]``; the registration
result is ``T_target_source``. Points are (N, 3) row vectors, so a whole cloud maps as
``points @ R.T + t``.

Every function computes in float64 and returns float64: float32 points are widened exactly
before the product (as ``points @ R.T`` with a float64 ``R`` does in numpy, bit for bit), so a
call here gives the very bits of the inline expression it replaces. numpy only; errors name
the argument at fault.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = [
    "RIGID_ATOL",
    "axis_angle",
    "apply",
    "rotate",
    "invert",
    "compose",
    "from_rotation_translation",
    "as_transform",
    "rigidity_problem",
    "random_rotation",
    "euler_zyx",
    "relative_rotation_error",
    "relative_translation_error",
    "transformation_errors",
]

# Orthonormality tolerance on R^T R and det R: the official 3DMatch gt.log matrices are
# orthonormal only to ~7e-4 (they come from a reconstruction), so 1e-3 admits them.
RIGID_ATOL = 1e-3


def _float64(value, name: str) -> np.ndarray:
    """``value`` as a float64 array, without a copy when it already is one."""
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a numeric array, got {type(value).__name__} ({exc})") from None


def _array(value, trailing: tuple, name: str, finite: bool = False) -> np.ndarray:
    """``value`` as float64 whose last axes are ``trailing`` (any leading batch axes)."""
    array = _float64(value, name)
    if array.ndim < len(trailing) or array.shape[array.ndim - len(trailing) :] != trailing:
        expected = ", ".join(["..."] + [str(d) for d in trailing])
        raise ValueError(f"{name} must have shape ({expected}), got {array.shape}")
    if finite and not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return array


def _matrix(value, shape: tuple, name: str) -> np.ndarray:
    """``value`` as a finite float64 array of exactly ``shape`` (no batch axes)."""
    array = _float64(value, name)
    if array.shape != shape:
        raise ValueError(f"{name} must have shape {shape}, got {array.shape}")
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return array


# ------------------------------------------------------------------------------- checks


def rigidity_problem(T, atol: float = RIGID_ATOL) -> str | None:
    """Why ``T`` is not a (4, 4) rigid transform within ``atol``, or None when it is.

    Rigid: shape (4, 4), finite, last row (0, 0, 0, 1), ``max |R^T R - I| <= atol`` and
    ``|det R - 1| <= atol`` (a reflection has det -1). The reason is worded to follow
    "... is not a rigid transform: ", so that file readers can prefix their file and line.
    """
    T = _float64(T, "T")
    if T.shape != (4, 4):
        return f"its shape is {T.shape}, not (4, 4)"
    if not np.isfinite(T).all():
        return "it holds NaN or infinite values"
    if np.abs(T[3] - (0, 0, 0, 1)).max() > atol:
        return f"its last row is {T[3].tolist()}, not [0, 0, 0, 1]"
    R = T[:3, :3]
    orthogonality = float(np.abs(R.T @ R - np.eye(3)).max())
    if orthogonality > atol:
        return f"max |R^T R - I| = {orthogonality:.2g} exceeds the tolerance {atol:g}"
    det = float(np.linalg.det(R))
    if abs(det - 1) > atol:
        return f"det R = {det:.6g} differs from 1 by more than the tolerance {atol:g}"
    return None


def as_transform(value, name: str = "T", atol: float = RIGID_ATOL) -> np.ndarray:
    """``value`` as a new (4, 4) float64 rigid transform, checked within ``atol``.

    The default tolerance (1e-3) admits poses stored as text with ~7 digits, the rule the pose
    file readers of :mod:`gcnet.io` apply.

    Raises:
        TypeError: not numeric.
        ValueError: not (4, 4), NaN or infinite, last row not (0, 0, 0, 1), or the 3x3 block is
            not a rotation (scaled, sheared or a reflection); the message names ``name``.
    """
    T = _matrix(value, (4, 4), name).copy()
    problem = rigidity_problem(T, atol)
    if problem:
        raise ValueError(f"{name} is not a rigid transform: {problem}")
    return T


# ------------------------------------------------------------------------ build, combine


def from_rotation_translation(rotation, translation) -> np.ndarray:
    """The (4, 4) float64 transform ``[[R, t], [0, 1]]`` of a (3, 3) rotation and a (3,) translation.

    Raises ValueError when either is misshapen or non-finite, or ``rotation`` is not a rotation
    within :data:`RIGID_ATOL`.
    """
    R = _matrix(rotation, (3, 3), "rotation")
    t = _matrix(translation, (3,), "translation")
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = t
    problem = rigidity_problem(T)
    if problem:
        raise ValueError(f"rotation is not a rotation matrix: {problem}")
    return T


def invert(T) -> np.ndarray:
    """The exact inverse ``T_b_a`` of a rigid (4, 4) ``T_a_b``: ``[[R^T, -R^T t], [0, 1]]``.

    The transpose, not a general matrix inverse: exact for a rotation, hence the rigidity check
    (within :data:`RIGID_ATOL`); a matrix outside it raises ValueError naming ``T``.
    """
    T = _matrix(T, (4, 4), "T")
    problem = rigidity_problem(T)
    if problem:
        raise ValueError(f"T is not a rigid transform, so its transpose is no inverse: {problem}")
    R, t = T[:3, :3], T[:3, 3]
    inverse = np.eye(4)
    inverse[:3, :3] = R.T
    inverse[:3, 3] = -R.T @ t
    return inverse


def compose(*transforms) -> np.ndarray:
    """The product of (4, 4) transforms, left to right: ``compose(T_a_b, T_b_c) = T_a_c``.

    ``compose(A, B, C)`` is ``(A @ B) @ C`` (as Python's ``A @ B @ C``): applying it equals
    applying C, then B, then A. Not checked for rigidity (any homogeneous 4x4 composes).
    """
    if not transforms:
        raise ValueError("compose needs at least one transform")
    result = _matrix(transforms[0], (4, 4), "transforms[0]").copy()  # never the caller's array
    for k, T in enumerate(transforms[1:], start=1):
        result = result @ _matrix(T, (4, 4), f"transforms[{k}]")
    return result


# ------------------------------------------------------------------------------- apply


def apply(T, points) -> np.ndarray:
    """``points`` (..., 3) of frame b mapped into frame a by ``T`` = ``T_a_b``: ``points @ R.T + t``.

    Args:
        T: (4, 4) finite; only its top three rows are read, so an affine map or a difference of
            transforms maps too (rigidity is not checked).
        points: (..., 3) numeric; NaN points map to NaN (not checked, it would cost a pass).

    Returns:
        (..., 3) float64, a new array (float32 points are widened exactly first).
    """
    T = _matrix(T, (4, 4), "T")
    return _array(points, (3,), "points") @ T[:3, :3].T + T[:3, 3]


def rotate(rotation, vectors) -> np.ndarray:
    """``vectors`` (..., 3) rotated, ``vectors @ R.T``, with no translation (directions, normals).

    Args:
        rotation: (3, 3) rotation, or a (4, 4) transform whose rotation block is used.
        vectors: (..., 3) numeric.

    Rigidity is not checked (as in :func:`apply`).

    Returns:
        (..., 3) float64. Not ``apply`` with a zero translation: adding 0.0 turns -0.0 into 0.0.
    """
    R = _matrix(rotation, (4, 4) if np.shape(rotation) == (4, 4) else (3, 3), "rotation")
    return _array(vectors, (3,), "vectors") @ R[:3, :3].T


# ------------------------------------------------------------------------------ rotations


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A (3, 3) float64 rotation drawn uniformly from SO(3): a normalised Gaussian quaternion.

    Draws exactly four normals from ``rng`` (the synthetic data depend on this order).
    """
    if not isinstance(rng, np.random.Generator):
        raise TypeError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
    w, x, y, z = (q := rng.normal(size=4)) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def axis_angle(axis, angle: float) -> np.ndarray:
    """(3, 3) float64 rotation by ``angle`` radians about ``axis`` ((3,), any non-zero length;
    Rodrigues' formula)."""
    x, y, z = np.asarray(axis, np.float64) / np.linalg.norm(axis)
    K = np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])
    return np.eye(3) + math.sin(angle) * K + (1.0 - math.cos(angle)) * (K @ K)


def euler_zyx(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """(3, 3) float64 rotation ``R_z(yaw) @ R_y(pitch) @ R_x(roll)``, angles in radians (z up)."""
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Rz @ Ry @ Rx


# ------------------------------------------------------------------------- pose errors


def _scalar_or_array(x: np.ndarray):
    return float(x) if x.ndim == 0 else x


def relative_rotation_error(R_est, R_gt):
    """RRE in degrees: ``arccos(clip((tr(R_gt^T R_est) - 1) / 2, -1, 1))``, the angle of the
    rotation taking one to the other; in [0, 180], symmetric in its arguments.

    Args:
        R_est, R_gt: (..., 3, 3) rotation matrices (leading axes broadcast).

    Returns:
        float for one pair, else (...,) float64. NaN where an input holds NaN (a method that
        gave up), not an error.
    """
    R_est = _array(R_est, (3, 3), "R_est")
    R_gt = _array(R_gt, (3, 3), "R_gt")
    cosine = (np.einsum("...ij,...ij->...", R_gt, R_est) - 1.0) / 2.0  # tr(A^T B) = sum(A * B)
    return _scalar_or_array(np.degrees(np.arccos(np.clip(cosine, -1.0, 1.0))))


def relative_translation_error(t_est, t_gt):
    """RTE: the Euclidean distance ``|t_est - t_gt|`` between (..., 3) translations (float or (...,))."""
    t_est = _array(t_est, (3,), "t_est")
    t_gt = _array(t_gt, (3,), "t_gt")
    return _scalar_or_array(np.linalg.norm(t_est - t_gt, axis=-1))


def transformation_errors(T_est, T_gt):
    """``(RRE degrees, RTE)`` between (..., 4, 4) poses of the same frames (both ``T_target_source``),
    each a float for one pair or (...,) float64; NaN estimates give NaN errors."""
    T_est = _array(T_est, (4, 4), "T_est")
    T_gt = _array(T_gt, (4, 4), "T_gt")
    rre = relative_rotation_error(T_est[..., :3, :3], T_gt[..., :3, :3])
    rte = relative_translation_error(T_est[..., :3, 3], T_gt[..., :3, 3])
    return rre, rte
