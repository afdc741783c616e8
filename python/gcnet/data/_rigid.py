"""Rigid transforms as 4x4 float64 matrices: validation, composition and random draws.

A transform named ``T_a_b`` maps points of frame ``b`` into frame ``a``:
``p_a = T_a_b[:3, :3] @ p_b + T_a_b[:3, 3]``.
"""

from __future__ import annotations

import numpy as np

from .._pose_files import rigidity_problem


def as_transform(value, name: str = "T_target_source") -> np.ndarray:
    """Return ``value`` as a validated 4x4 float64 rigid transform (a new array).

    Rigid within :data:`gcnet._pose_files.RIGID_ATOL` (1e-3, what poses stored as text with
    ~7 digits need), the same rule the pose file readers apply.

    Raises:
        TypeError: not numeric.
        ValueError: not 4x4, non-finite, last row not (0, 0, 0, 1), or the 3x3 block is not a
            rotation.
    """
    try:
        T = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"{name} must be a 4x4 numeric matrix, got {type(value).__name__}") from exc
    if T.shape != (4, 4):
        raise ValueError(f"{name} must be a 4x4 matrix, got shape {T.shape}")
    problem = rigidity_problem(T)
    if problem:
        raise ValueError(f"{name} is not a rigid transform: {problem}")
    return T


def make_transform(rotation, translation) -> np.ndarray:
    """4x4 float64 transform from a (3, 3) rotation and a (3,) translation."""
    T = np.eye(4)
    T[:3, :3] = rotation
    T[:3, 3] = translation
    return T


def invert(T: np.ndarray) -> np.ndarray:
    """Exact inverse of a rigid transform (transpose, not a general matrix inverse)."""
    R, t = T[:3, :3], T[:3, 3]
    return make_transform(R.T, -R.T @ t)


def apply(T: np.ndarray, points: np.ndarray) -> np.ndarray:
    """(N, 3) points mapped by T, in float64."""
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A (3, 3) rotation drawn uniformly from SO(3) (normalised Gaussian quaternion)."""
    w, x, y, z = (q := rng.normal(size=4)) / np.linalg.norm(q)
    return np.array(
        [
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ]
    )


def euler_zyx(yaw: float, pitch: float = 0.0, roll: float = 0.0) -> np.ndarray:
    """(3, 3) rotation R_z(yaw) @ R_y(pitch) @ R_x(roll), angles in radians (z up)."""
    cy, sy, cp, sp, cr, sr = np.cos(yaw), np.sin(yaw), np.cos(pitch), np.sin(pitch), np.cos(roll), np.sin(roll)
    Rz = np.array([[cy, -sy, 0.0], [sy, cy, 0.0], [0.0, 0.0, 1.0]])
    Ry = np.array([[cp, 0.0, sp], [0.0, 1.0, 0.0], [-sp, 0.0, cp]])
    Rx = np.array([[1.0, 0.0, 0.0], [0.0, cr, -sr], [0.0, sr, cr]])
    return Rz @ Ry @ Rx
