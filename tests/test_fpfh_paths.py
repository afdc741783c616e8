"""gcnet.features.fpfh computes the SPFH two ways: each pair described once for both of its points
when every point's SPFH is needed (most points keypoints, no neighbour cap), point by point
otherwise. Both must give the same descriptors bit for bit, on clouds built to stress the
difference: coordinates on a 0.25 grid (many pairs exactly at the radius, duplicate points),
normals that repeat (Darboux-frame ties), a single point; and the same bits at any thread
count. Open3D is the oracle for the values (test_fpfh.py); here the two passes check each other."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from gcnet.features import fpfh

RADII = [0.5, 0.25]  # on the 0.25 grid: pairs exactly at either radius


@st.composite
def grid_clouds(draw):
    n = draw(st.integers(1, 60))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    points = rng.integers(0, 5, size=(n, 3)).astype(np.float64) * 0.25
    choices = np.array([[0.6, 0.0, 0.8], [0.6, 0.0, -0.8], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0]])
    normals = np.where(rng.random((n, 1)) < 0.5, choices[rng.integers(0, 4, n)], rng.normal(size=(n, 3)))
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    return points, normals


@settings(max_examples=60, deadline=None)
@given(grid_clouds())
def test_pair_once_pass_equals_point_by_point(cloud):
    points, normals = cloud
    every = fpfh(points, normals, RADII, num_threads=1)  # all points: each pair described once
    keys = np.arange(0, len(points), 3)  # a third of the points: point by point
    few = fpfh(points, normals, RADII, keypoints=keys, num_threads=1)
    for a, b in zip(every, few):
        np.testing.assert_array_equal(b, a[keys])
    for threads in (2, 3):
        for a, b in zip(every, fpfh(points, normals, RADII, num_threads=threads)):
            np.testing.assert_array_equal(a, b)


def test_isolated_pair_at_the_radius_keeps_both_frames():
    """Two points exactly one radius apart, alone (and a third far away): each is the other's
    only neighbour and their normals tie (|n_i . d| == |n_j . d| = 0.6), so Open3D describes the
    pair from each point's own frame, phi = +0.6 from one (bin 8) and -0.6 from the other
    (bin 2). Each FPFH is the sum of both SPFH, so its phi part has 100 in each bin; with one
    frame for both points it would have 200 in one."""
    points = np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.0], [9.0, 9.0, 9.0]])
    normals = np.array([[0.6, 0.0, 0.8], [0.6, 0.0, -0.8], [0.0, 0.0, 1.0]])
    expected_phi = np.zeros(11)
    expected_phi[[2, 8]] = 100.0
    (every,) = fpfh(points, normals, 0.5)  # every point: the pair described once
    (few,) = fpfh(points, normals, 0.5, keypoints=[1])  # point by point
    for row in (every[0], every[1], few[0]):
        np.testing.assert_array_equal(row[22:], expected_phi)
    np.testing.assert_array_equal(few[0], every[1])
