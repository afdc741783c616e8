"""The process-wide thread default, and thread-count independence of every kernel."""

from __future__ import annotations

import os

import numpy as np
import pytest

import gcnet
from gcnet import geometry


def all_cores() -> int:
    if hasattr(os, "sched_getaffinity"):
        return len(os.sched_getaffinity(0))
    return os.cpu_count() or 1


def test_round_trip(restore_num_threads):
    for n in (1, 2, 3, 7):
        gcnet.set_num_threads(n)
        assert gcnet.get_num_threads() == n


def test_none_and_zero_mean_all_cores(restore_num_threads):
    gcnet.set_num_threads(1)
    gcnet.set_num_threads(None)
    assert gcnet.get_num_threads() == all_cores()
    gcnet.set_num_threads(3)
    gcnet.set_num_threads(0)
    assert gcnet.get_num_threads() == all_cores()


@pytest.mark.parametrize("value", [-1, -8, 1.5, "2", True, False, [2]])
def test_bad_values(restore_num_threads, value):
    gcnet.set_num_threads(2)
    with pytest.raises(ValueError, match="num_threads"):
        gcnet.set_num_threads(value)
    assert gcnet.get_num_threads() == 2  # a rejected value changes nothing


@pytest.mark.parametrize("value", [1025, 2**31 - 1, 2**31, 2**40, 2**63, 2**64, -(2**31) - 1])
def test_huge_counts_are_one_error_naming_the_argument(restore_num_threads, value):
    """Beyond what a C int holds pybind11 would answer "incompatible function arguments" with
    its signature dump: the bound is checked in Python, and the message names the argument, its
    range and the value."""
    gcnet.set_num_threads(2)
    with pytest.raises(ValueError) as info:
        gcnet.set_num_threads(value)
    message = str(info.value)
    assert message.startswith("num_threads must be")
    assert "[0, 1024]" in message and str(value) in message
    assert "incompatible" not in message and "\n" not in message
    assert gcnet.get_num_threads() == 2


def test_the_largest_count_and_numpy_integers_are_accepted(restore_num_threads):
    gcnet.set_num_threads(1024)
    assert gcnet.get_num_threads() == 1024
    gcnet.set_num_threads(np.int64(3))
    assert gcnet.get_num_threads() == 3


def test_default_is_used_when_none_given(restore_num_threads):
    """With the default set to 1 the result equals an explicit num_threads=1 call."""
    rng = np.random.default_rng(0)
    points = rng.normal(size=(30_000, 3))
    gcnet.set_num_threads(1)
    default = geometry.grid_subsample(points, 0.02)
    explicit = geometry.grid_subsample(points, 0.02, num_threads=1)
    assert default.points.tobytes() == explicit.points.tobytes()


@pytest.fixture(scope="module")
def scene():
    rng = np.random.default_rng(42)
    n = 40_000
    xy = rng.uniform(0, 4, (n, 2))
    surface = np.c_[xy, 0.1 * np.sin(3 * xy[:, 0])] + rng.normal(scale=0.003, size=(n, 3))
    volume = rng.uniform(0, 4, (10_000, 3))
    points = np.concatenate([surface, volume]) + [1e5, 2e4, -3e3]
    lengths = np.array([n, 10_000])
    return points, lengths


def arrays_of(result):
    if isinstance(result, geometry.KPConvPyramid):
        return [*result.points, *result.lengths, *result.neighbors, *result.subsampling, *result.upsampling]
    if isinstance(result, tuple):
        return [x for x in result if x is not None]
    return [result]


def both(fn):
    """Results for 1 and 2 threads. A run with 3 threads (more than a 2-core runner has) must
    give the 1-thread result too."""
    one, two, three = fn(1), fn(2), fn(3)
    for a, c in zip(arrays_of(one), arrays_of(three), strict=True):
        assert a.dtype == c.dtype and a.shape == c.shape and a.tobytes() == c.tobytes()
    return one, two


def test_grid_subsample_threads(scene):
    points, lengths = scene
    feats = np.random.default_rng(1).normal(size=(len(points), 4)).astype(np.float32)
    one, two = both(lambda t: geometry.grid_subsample(points, 0.02, lengths, feats, num_threads=t))
    assert one.points.tobytes() == two.points.tobytes()
    assert one.features.tobytes() == two.features.tobytes()
    np.testing.assert_array_equal(one.lengths, two.lengths)
    assert len(one.points) > 1000


def test_radius_neighbors_threads(scene):
    points, lengths = scene
    sub = geometry.grid_subsample(points, 0.05, lengths)
    for limit in (None, 20):
        one, two = both(
            lambda t, limit=limit: geometry.radius_neighbors(
                sub.points, sub.points, 0.12, limit, sub.lengths, sub.lengths, return_distances=True, num_threads=t
            )
        )
        np.testing.assert_array_equal(one[0], two[0])
        assert one[1].tobytes() == two[1].tobytes()


def test_knn_threads(scene):
    points, lengths = scene
    queries = points[::7]
    qlen = np.array([len(range(0, lengths[0], 7)), len(queries) - len(range(0, lengths[0], 7))])
    one, two = both(lambda t: geometry.knn(queries, points, 12, qlen, lengths, num_threads=t))
    np.testing.assert_array_equal(one[0], two[0])
    assert one[1].tobytes() == two[1].tobytes()


def test_estimate_normals_threads(scene):
    points, lengths = scene
    one, two = both(
        lambda t: geometry.estimate_normals(
            points, k=20, radius=0.1, orient_towards=[1e5, 2e4, 0], lengths=lengths, num_threads=t
        )
    )
    assert one.tobytes() == two.tobytes()


def test_kpconv_pyramid_threads(scene):
    points, lengths = scene
    one, two = both(
        lambda t: geometry.kpconv_pyramid(
            points, lengths, 0.03, 4, 2.5, [30, 30, 30, 30], upsample_neighbors=2, num_threads=t
        )
    )
    for a, b in zip(arrays_of(one), arrays_of(two), strict=True):
        assert a.tobytes() == b.tobytes()
