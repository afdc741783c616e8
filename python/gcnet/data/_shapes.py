"""Procedural objects for the object-centric (MVP-RG-like) generator: unions of primitives,
normalised to the unit sphere (centred on their bounding box, farthest vertex at radius 1)."""

from __future__ import annotations

import numpy as np

from ..transforms import random_rotation
from ._meshes import MeshBuilder


def make_object(rng: np.random.Generator):
    """A :class:`RaycastScene` holding a union of 2-5 posed boxes, cylinders, spheres, tori and cones.

    Each part is attached near an earlier one, so the union is one connected-looking object.
    Returns ``(scene, num_parts)``.
    """
    b = MeshBuilder()
    centres = [np.zeros(3)]
    for i in range(rng.integers(2, 6)):
        anchor = centres[rng.integers(0, len(centres))]
        direction = rng.normal(size=3)
        centre = anchor if i == 0 else anchor + direction / np.linalg.norm(direction) * rng.uniform(0.2, 0.6)
        R = random_rotation(rng)
        kind = rng.integers(0, 5)
        if kind == 0:
            b.add_box(rng.uniform(0.15, 1.0, size=3), centre, R)
        elif kind == 1:
            b.add_cylinder(rng.uniform(0.08, 0.4), rng.uniform(0.2, 1.0), centre, R, resolution=32)
        elif kind == 2:
            b.add_sphere(rng.uniform(0.15, 0.45), centre, resolution=20)
        elif kind == 3:
            radius = rng.uniform(0.2, 0.45)
            b.add_torus(radius, radius * rng.uniform(0.2, 0.45), centre, R)
        else:
            b.add_cone(rng.uniform(0.15, 0.4), rng.uniform(0.3, 0.9), centre, R)
        centres.append(centre)
    vertices, _ = b.arrays()
    middle = (vertices.min(axis=0) + vertices.max(axis=0)) / 2
    b.transform(1.0 / np.linalg.norm(vertices - middle, axis=1).max(), middle)
    return b.scene(), b.num_parts
