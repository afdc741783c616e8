"""Closed triangle meshes of the primitives the procedural scenes are made of, in numpy.

Each function returns ``(vertices (V, 3) float64, triangles (F, 3) int64)`` in the primitive's
own frame. The surfaces are closed and consistently wound with outward normals
((v1 - v0) x (v2 - v0) points out); their vertices lie on the smooth surface (the same
tessellations, vertex for vertex, as Open3D's ``TriangleMesh.create_*`` factories with the same
resolutions, so the scenes look as they did when Open3D built them).
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np

# Each shape's unit tessellation is made once per resolution (read-only) and scaled per call: a
# street has hundreds of parts, and building each from scratch in numpy cost more than casting.


def box(size) -> tuple[np.ndarray, np.ndarray]:
    """Box of edge lengths ``size`` (x, y, z), centred on the origin: 8 vertices, 12 triangles."""
    vertices, triangles = _unit_box()
    return vertices * (np.asarray(size, dtype=np.float64) / 2), triangles.copy()


def cylinder(radius: float, height: float, resolution: int = 16, split: int = 4) -> tuple[np.ndarray, np.ndarray]:
    """Cylinder about the z axis, z in [-height / 2, height / 2]: ``split`` bands of ``resolution``
    quads on the side and a triangle fan on each cap."""
    vertices, triangles = _unit_cylinder(resolution, split)
    return vertices * np.array([radius, radius, height], dtype=np.float64), triangles.copy()


def cone(radius: float, height: float, resolution: int = 16) -> tuple[np.ndarray, np.ndarray]:
    """Cone about the z axis: its base disc at z = 0, its apex at z = ``height``."""
    vertices, triangles = _unit_cone(resolution)
    return vertices * np.array([radius, radius, height], dtype=np.float64), triangles.copy()


def sphere(radius: float, resolution: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """UV sphere centred on the origin: ``resolution - 1`` rings of ``2 * resolution`` vertices
    between the poles (polar angles pi i / resolution)."""
    vertices, triangles = _unit_sphere(resolution)
    return vertices * float(radius), triangles.copy()


def torus(radius: float, tube_radius: float, radial_resolution: int = 24,
          tubular_resolution: int = 10) -> tuple[np.ndarray, np.ndarray]:
    """Torus about the z axis: a tube of ``tube_radius`` around the circle of ``radius`` in the
    xy plane. Vertex ``i * tubular_resolution + j`` sits at angle 2 pi i / radial_resolution
    around the axis and 2 pi j / tubular_resolution around the tube."""
    (cos_u, sin_u, cos_v, sin_v), triangles = _unit_torus(radial_resolution, tubular_resolution)
    reach = radius + tube_radius * cos_v
    vertices = np.stack([reach * cos_u, reach * sin_u, tube_radius * sin_v], axis=-1).reshape(-1, 3)
    return vertices, triangles.copy()


def _frozen(*arrays: np.ndarray) -> tuple[np.ndarray, ...]:
    for a in arrays:
        a.setflags(write=False)
    return arrays


@lru_cache(maxsize=None)
def _unit_box():
    corners = np.array([[x, y, z] for z in (-1, 1) for y in (-1, 1) for x in (-1, 1)], dtype=np.float64)
    # Corner k has bit 0 set for +x, bit 1 for +y, bit 2 for +z. Each face as a quad wound
    # counter-clockwise seen from outside.
    faces = [(0, 2, 3, 1), (4, 5, 7, 6), (0, 1, 5, 4), (2, 6, 7, 3), (0, 4, 6, 2), (1, 3, 7, 5)]
    return _frozen(corners, _quads(np.array(faces, dtype=np.int64)))


@lru_cache(maxsize=None)
def _unit_cylinder(resolution: int, split: int):
    """Radius 1, height 1."""
    z = 0.5 - np.arange(split + 1) / split
    ring = _circle(1.0, resolution)
    sides = np.concatenate([np.column_stack([ring, np.full(resolution, zk)]) for zk in z])
    vertices = np.concatenate([[[0.0, 0.0, 0.5], [0.0, 0.0, -0.5]], sides])
    rings = 2 + resolution * np.arange(split + 1)
    triangles = np.concatenate([
        _fan(0, rings[0], resolution, outward_up=True),
        _fan(1, rings[-1], resolution, outward_up=False),
        _bands(rings, resolution),
    ])
    return _frozen(vertices, triangles)


@lru_cache(maxsize=None)
def _unit_cone(resolution: int):
    """Radius 1, height 1."""
    ring = np.column_stack([_circle(1.0, resolution), np.zeros(resolution)])
    vertices = np.concatenate([[[0.0, 0.0, 0.0], [0.0, 0.0, 1.0]], ring])
    triangles = np.concatenate([_fan(1, 2, resolution, outward_up=True), _fan(0, 2, resolution, outward_up=False)])
    return _frozen(vertices, triangles)


@lru_cache(maxsize=None)
def _unit_sphere(resolution: int):
    """Radius 1."""
    polar = np.pi * np.arange(1, resolution) / resolution
    ring = _circle(1.0, 2 * resolution)
    rings = [np.column_stack([np.sin(p) * ring, np.full(len(ring), np.cos(p))]) for p in polar]
    vertices = np.concatenate([[[0.0, 0.0, 1.0], [0.0, 0.0, -1.0]], *rings])
    starts = 2 + 2 * resolution * np.arange(resolution - 1)
    triangles = np.concatenate([
        _fan(0, starts[0], 2 * resolution, outward_up=True),
        _fan(1, starts[-1], 2 * resolution, outward_up=False),
        _bands(starts, 2 * resolution),
    ])
    return _frozen(vertices, triangles)


@lru_cache(maxsize=None)
def _unit_torus(radial_resolution: int, tubular_resolution: int):
    """The (radial, tubular) grids of cos / sin of both angles, and the triangles."""
    u = 2 * np.pi * np.arange(radial_resolution) / radial_resolution
    v = 2 * np.pi * np.arange(tubular_resolution) / tubular_resolution
    uu, vv = np.meshgrid(u, v, indexing="ij")
    i, j = np.meshgrid(np.arange(radial_resolution), np.arange(tubular_resolution), indexing="ij")
    i_next, j_next = (i + 1) % radial_resolution, (j + 1) % tubular_resolution
    def index(a, b):
        return (a * tubular_resolution + b).ravel()
    # Around the axis then around the tube: (d/du) x (d/dv) points out of the tube.
    quads = np.stack([index(i, j), index(i_next, j), index(i_next, j_next), index(i, j_next)], axis=1)
    (triangles,) = _frozen(_quads(quads))
    return _frozen(np.cos(uu), np.sin(uu), np.cos(vv), np.sin(vv)), triangles


def _circle(radius: float, resolution: int) -> np.ndarray:
    """(resolution, 2) points of a circle, counter-clockwise from +x."""
    angle = 2 * np.pi * np.arange(resolution) / resolution
    return radius * np.column_stack([np.cos(angle), np.sin(angle)])


def _quads(quads: np.ndarray) -> np.ndarray:
    """Two triangles per quad (a, b, c, d), keeping its winding."""
    return np.concatenate([quads[:, [0, 1, 2]], quads[:, [0, 2, 3]]]).astype(np.int64)


def _fan(centre: int, start: int, count: int, outward_up: bool) -> np.ndarray:
    """Triangles joining vertex ``centre`` to the ring ``start .. start + count`` (counter-clockwise
    seen from +z), facing +z when ``outward_up``."""
    j = np.arange(count)
    a, b = start + j, start + (j + 1) % count
    if not outward_up:
        a, b = b, a
    return np.stack([np.full(count, centre), a, b], axis=1).astype(np.int64)


def _bands(starts: np.ndarray, count: int) -> np.ndarray:
    """Quads between consecutive rings (each counter-clockwise seen from +z, every next one lower),
    facing away from the axis."""
    j = np.arange(count)
    quads = [np.stack([lo + j, lo + (j + 1) % count, up + (j + 1) % count, up + j], axis=1)
             for up, lo in zip(starts[:-1], starts[1:])]
    return _quads(np.concatenate(quads))
