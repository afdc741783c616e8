"""estimate_normals: analytic surfaces, a float64 PCA oracle and Open3D."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import oracles
from gcnet import geometry
from gcnet.transforms import random_rotation
from strategies import clouds


def abs_cos(a, b) -> np.ndarray:
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return np.abs(np.sum(a * b, axis=1)) / (np.linalg.norm(a, axis=1) * np.linalg.norm(b, axis=1))


def fibonacci_sphere(n: int, radius: float = 1.0) -> np.ndarray:
    i = np.arange(n) + 0.5
    phi = np.arccos(1 - 2 * i / n)
    theta = np.pi * (1 + 5**0.5) * i
    return radius * np.c_[np.cos(theta) * np.sin(phi), np.sin(theta) * np.sin(phi), np.cos(phi)]


def plane(rng, n=4000, offset=(0.0, 0.0, 0.0)):
    """Points of a tilted plane and its unit normal."""
    rot = random_rotation(rng)
    uv = rng.uniform(-2, 2, (n, 2))
    pts = uv[:, :1] * rot[:, 0] + uv[:, 1:] * rot[:, 1] + np.asarray(offset)
    return pts, np.broadcast_to(rot[:, 2], pts.shape)


def cylinder(rng, n=6000, radius=1.0):
    theta = rng.uniform(0, 2 * np.pi, n)
    z = rng.uniform(-2, 2, n)
    pts = np.c_[radius * np.cos(theta), radius * np.sin(theta), z]
    return pts, np.c_[np.cos(theta), np.sin(theta), np.zeros(n)]


@given(points=clouds(max_points=60), k=st.integers(1, 20), use_radius=st.booleans())
def test_unit_length(points, k, use_radius):
    radius = 2.0 if use_radius else None
    normals = geometry.estimate_normals(points, k=k, radius=radius)
    assert normals.shape == points.shape and normals.dtype == points.dtype
    np.testing.assert_allclose(np.linalg.norm(normals.astype(np.float64), axis=1), 1.0, atol=1e-6)


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
@pytest.mark.parametrize("offset", [(0.0, 0.0, 0.0), (1e5, -1e5, 3e4)])
def test_plane(dtype, offset):
    rng = np.random.default_rng(1)
    pts, truth = plane(rng, offset=offset)
    normals = geometry.estimate_normals(pts.astype(dtype), k=16)
    assert normals.dtype == dtype
    assert abs_cos(normals, truth).min() > 0.99


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_sphere(dtype):
    pts = fibonacci_sphere(6000, radius=2.0)
    normals = geometry.estimate_normals(pts.astype(dtype), k=20, radius=0.3)
    assert abs_cos(normals, pts).min() > 0.99


def test_cylinder():
    rng = np.random.default_rng(2)
    pts, truth = cylinder(rng)
    normals = geometry.estimate_normals(pts, k=20)
    assert abs_cos(normals, truth).min() > 0.99


def test_noisy_plane_mostly_right():
    rng = np.random.default_rng(3)
    pts, truth = plane(rng, n=20000)
    pts = pts + rng.normal(scale=0.002, size=pts.shape)
    normals = geometry.estimate_normals(pts.astype(np.float32), k=30, radius=0.2)
    assert np.mean(abs_cos(normals, truth) > 0.99) > 0.99


def test_matches_float64_pca_oracle():
    """Hybrid neighbourhood (k nearest within radius, the point itself included) + PCA."""
    rng = np.random.default_rng(4)
    # a bumpy surface with a sparse region so that the radius limit matters
    xy = np.concatenate([rng.uniform(-1, 1, (3000, 2)), rng.uniform(1, 3, (300, 2))])
    pts = np.c_[xy, 0.2 * np.sin(3 * xy[:, 0]) * np.cos(2 * xy[:, 1])] + rng.normal(scale=0.01, size=(3300, 3))
    k, radius = 12, 0.12
    expected, ratio, ambiguous = oracles.pca_normals(pts, k, radius)
    normals = geometry.estimate_normals(pts, k=k, radius=radius)
    usable = (ratio > 3) & ~ambiguous
    assert usable.mean() > 0.8
    assert abs_cos(normals[usable], expected[usable]).min() > 0.999
    # points with fewer than 3 neighbours in the radius get (0, 0, 1)
    lonely = ~np.isfinite(ratio)
    lonely &= ~ambiguous
    np.testing.assert_array_equal(normals[lonely], np.tile([0.0, 0.0, 1.0], (lonely.sum(), 1)))


def test_k_only_ignores_distance():
    """Without radius the k nearest are used however far: two far points still make a triangle."""
    pts = np.array([[0.0, 0.0, 0.0], [0.0, 100.0, 0.0], [0.0, 0.0, 100.0]])
    normals = geometry.estimate_normals(pts, k=3)
    np.testing.assert_allclose(np.abs(normals), np.tile([1.0, 0.0, 0.0], (3, 1)), atol=1e-6)
    # ... and a radius that keeps only the point itself falls back to (0, 0, 1)
    normals = geometry.estimate_normals(pts, k=3, radius=1.0)
    np.testing.assert_array_equal(normals, np.tile([0.0, 0.0, 1.0], (3, 1)))


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_fewer_than_three_neighbours(dtype):
    rng = np.random.default_rng(5)
    pts = rng.uniform(-10, 10, (200, 3)).astype(dtype)
    # k = 1 or 2: never 3 points
    for k in (1, 2):
        normals = geometry.estimate_normals(pts, k=k)
        np.testing.assert_array_equal(normals, np.tile(np.array([0, 0, 1], dtype=dtype), (200, 1)))
    # pairs of points 1e-3 apart, pairs far apart: radius 0.01 finds 2 points
    pairs = np.concatenate([pts, pts + np.array([1e-3, 0, 0], dtype=dtype)])
    normals = geometry.estimate_normals(pairs, k=30, radius=0.01)
    np.testing.assert_array_equal(normals, np.tile(np.array([0, 0, 1], dtype=dtype), (400, 1)))


def test_identical_points_fall_back():
    pts = np.ones((10, 3))
    normals = geometry.estimate_normals(pts, k=5)
    np.testing.assert_array_equal(normals, np.tile([0.0, 0.0, 1.0], (10, 1)))


@given(points=clouds(min_points=1, max_points=50), data=st.data())
def test_orient_towards(points, data):
    view = np.asarray(points[0], dtype=np.float64) + np.array(
        data.draw(st.tuples(*[st.floats(-50, 50)] * 3)), dtype=np.float64
    )
    k = data.draw(st.integers(1, 15))
    normals = geometry.estimate_normals(points, k=k, orient_towards=view)
    unoriented = geometry.estimate_normals(points, k=k)
    to_view = view - points.astype(np.float64)
    dots = np.sum(normals.astype(np.float64) * to_view, axis=1)
    tol = 1e-5 * (1 + np.linalg.norm(to_view, axis=1))
    assert (dots >= -tol).all(), f"normal faces away: {dots.min()}"
    # orientation only flips signs
    np.testing.assert_allclose(np.abs(normals), np.abs(unoriented), atol=1e-6)


def test_orient_towards_sphere_centre_and_outside():
    pts = fibonacci_sphere(3000, radius=1.0) + [1e5, 2e5, -1e5]
    centre = np.array([1e5, 2e5, -1e5])
    inward = geometry.estimate_normals(pts, k=16, orient_towards=centre)
    np.testing.assert_array_less(0.99, np.sum(inward * (centre - pts), axis=1))
    far = geometry.estimate_normals(pts, k=16, orient_towards=centre + [0, 0, 1000.0])
    # seen from far above: every normal has a non-negative component towards the viewpoint
    assert (np.sum(far * (centre + [0, 0, 1000.0] - pts), axis=1) >= 0).all()


def test_batch_isolation():
    """Two crossing planes as two clouds: each normal is its own plane's, near the crossing too."""
    rng = np.random.default_rng(6)
    a = np.c_[rng.uniform(-1, 1, (2000, 2)), np.zeros(2000)]  # z = 0
    b = np.c_[np.zeros(2000), rng.uniform(-1, 1, (2000, 2))]  # x = 0
    stacked = np.concatenate([a, b])
    normals = geometry.estimate_normals(stacked, k=16, lengths=[2000, 2000])
    np.testing.assert_allclose(np.abs(normals[:2000]), np.tile([0.0, 0, 1], (2000, 1)), atol=1e-6)
    np.testing.assert_allclose(np.abs(normals[2000:]), np.tile([1.0, 0, 0], (2000, 1)), atol=1e-6)
    # one cloud: near the crossing the planes mix and the normal tilts
    mixed = geometry.estimate_normals(stacked, k=16)
    near = np.abs(a[:, 0]) < 0.02
    assert abs_cos(mixed[:2000][near], np.tile([0.0, 0, 1], (near.sum(), 1))).min() < 0.99
    # stacked == per cloud
    np.testing.assert_array_equal(normals[:2000], geometry.estimate_normals(a, k=16))
    np.testing.assert_array_equal(normals[2000:], geometry.estimate_normals(b, k=16))


def test_batch_with_empty_member_and_orientation():
    rng = np.random.default_rng(7)
    a = np.c_[rng.uniform(-1, 1, (500, 2)), np.zeros(500)]
    b = a + [0, 0, 10.0]
    normals = geometry.estimate_normals(np.concatenate([a, b]), k=10, lengths=[500, 0, 500], orient_towards=[0, 0, 5.0])
    np.testing.assert_allclose(normals[:500], np.tile([0.0, 0, 1], (500, 1)), atol=1e-6)
    np.testing.assert_allclose(normals[500:], np.tile([0.0, 0, -1], (500, 1)), atol=1e-6)


def test_agrees_with_open3d():
    o3d = pytest.importorskip("open3d")
    rng = np.random.default_rng(8)
    # a smooth, curved, unevenly sampled surface
    xy = rng.uniform(-1, 1, (8000, 2))
    pts = np.c_[xy, 0.3 * np.sin(2 * xy[:, 0]) + 0.2 * xy[:, 1] ** 2]
    radius, max_nn = 0.08, 30
    cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
    cloud.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    reference = np.asarray(cloud.normals)
    normals = geometry.estimate_normals(pts.astype(np.float32), k=max_nn, radius=radius)
    cos = abs_cos(normals, reference)
    assert cos.min() > 0.99, f"worst |cos| {cos.min():.4f} at point {cos.argmin()}"
