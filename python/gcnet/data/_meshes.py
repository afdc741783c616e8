"""Merge posed primitives into one triangle soup and a ray-casting scene (no Open3D)."""

from __future__ import annotations

import numpy as np

from ..transforms import euler_zyx
from . import _primitives
from ._raycast import RaycastScene


class MeshBuilder:
    """Collects primitives (the closed meshes of :mod:`._primitives`) placed in one world frame.

    Every ``add_*`` method takes the primitive's centre and an optional (3, 3) rotation about
    that centre, in metres; vertices are stored in float64 and merged by concatenation, once,
    when the arrays are asked for.
    """

    def __init__(self):
        self._vertices: list[np.ndarray] = []
        self._triangles: list[np.ndarray] = []
        self._count = 0

    def add_mesh(self, vertices, triangles, center=(0.0, 0.0, 0.0), rotation=None) -> None:
        """Add a mesh ((V, 3) vertices, (F, 3) indices) whose own origin is placed at ``center``."""
        vertices = np.asarray(vertices, dtype=np.float64)
        if rotation is not None:
            vertices = vertices @ np.asarray(rotation, dtype=np.float64).T
        self._vertices.append(vertices + np.asarray(center, dtype=np.float64))
        self._triangles.append(np.asarray(triangles, dtype=np.int64) + self._count)
        self._count += len(vertices)

    def add_box(self, size, center, rotation=None) -> None:
        """Box of edge lengths ``size`` (x, y, z) in its own frame."""
        self.add_mesh(*_primitives.box([float(v) for v in size]), center, rotation)

    def add_cylinder(self, radius, height, center, rotation=None, resolution: int = 16) -> None:
        """Cylinder along its own z axis, centred (z spans +-height/2)."""
        self.add_mesh(*_primitives.cylinder(float(radius), float(height), resolution), center, rotation)

    def add_sphere(self, radius, center, resolution: int = 10) -> None:
        self.add_mesh(*_primitives.sphere(float(radius), resolution), center)

    def add_cone(self, radius, height, center, rotation=None, resolution: int = 16) -> None:
        """Cone with its base disc at ``center`` and its apex ``height`` along its own z."""
        self.add_mesh(*_primitives.cone(float(radius), float(height), resolution), center, rotation)

    def add_torus(self, radius, tube_radius, center, rotation=None) -> None:
        """Torus in its own xy plane."""
        self.add_mesh(*_primitives.torus(float(radius), float(tube_radius), 24, 10), center, rotation)

    @property
    def num_parts(self) -> int:
        return len(self._vertices)

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        """``(vertices (V, 3) float64, triangles (F, 3) int64)`` of everything added so far."""
        if not self._vertices:
            return np.zeros((0, 3)), np.zeros((0, 3), dtype=np.int64)
        return np.concatenate(self._vertices), np.concatenate(self._triangles)

    def transform(self, scale: float, offset) -> None:
        """Replace every vertex v by ``(v - offset) * scale`` (used to normalise objects)."""
        self._vertices = [(v - np.asarray(offset, dtype=np.float64)) * scale for v in self._vertices]

    def frame(self, origin, rotation=None) -> "LocalFrame":
        """Place parts in a local frame (origin (3,), rotation (3, 3) local -> world)."""
        return LocalFrame(self, origin, rotation)

    def scene(self) -> RaycastScene:
        """A :class:`RaycastScene` holding all parts as one mesh."""
        return RaycastScene(*self.arrays())


class LocalFrame:
    """Adds primitives to a :class:`MeshBuilder` in local coordinates (a piece of furniture,
    a car): ``centre`` arguments are local, ``yaw`` turns a part about the local z axis."""

    def __init__(self, builder: MeshBuilder, origin, rotation=None):
        self.builder = builder
        self.origin = np.asarray(origin, dtype=np.float64)
        self.rotation = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)

    def _pose(self, center, yaw=0.0, tilt=None):
        R = self.rotation
        if yaw:
            R = R @ euler_zyx(yaw)
        if tilt is not None:
            R = R @ tilt
        return self.origin + self.rotation @ np.asarray(center, dtype=np.float64), R

    def box(self, size, center, yaw=0.0) -> None:
        self.builder.add_box(size, *self._pose(center, yaw))

    def cylinder(self, radius, height, center, tilt=None, resolution: int = 16) -> None:
        """``tilt``: optional (3, 3) rotation of the part before the frame's (e.g. a wheel axle)."""
        self.builder.add_cylinder(radius, height, *self._pose(center, tilt=tilt), resolution=resolution)

    def sphere(self, radius, center, resolution: int = 10) -> None:
        self.builder.add_sphere(radius, self._pose(center)[0], resolution)

    def cone(self, radius, height, center, tilt=None) -> None:
        self.builder.add_cone(radius, height, *self._pose(center, tilt=tilt))

    def torus(self, radius, tube_radius, center, tilt=None) -> None:
        self.builder.add_torus(radius, tube_radius, *self._pose(center, tilt=tilt))
