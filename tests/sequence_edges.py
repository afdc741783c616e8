"""Edges of a synthetic sequence built from its exact poses, for the multiway tests.

Frames: ``sequence.poses[k]`` is ``T_0_k`` (cloud k's points into cloud 0's frame); an edge's
pose is ``T_i_j``.
"""

from __future__ import annotations

import numpy as np

from gcnet.transforms import euler_zyx, from_rotation_translation, invert


def truth(sequence, i: int, j: int) -> np.ndarray:
    """(4, 4) float64 exact ``T_i_j = inv(T_0_i) @ T_0_j``."""
    return invert(sequence.poses[i]) @ sequence.poses[j]


def jitter(rng, deg: float = 0.5, m: float = 0.01) -> np.ndarray:
    """(4, 4) float64 small motion: Euler angles ~ N(0, deg) degrees, translation ~ N(0, m) per axis."""
    return from_rotation_translation(euler_zyx(*np.radians(rng.normal(0, deg, 3))), rng.normal(0, m, 3))
