"""Issue 26's API gaps in the back end and the verification: each bad argument is refused with
its own name (or, for a threshold longer than the clouds, the pose is not trusted, saying why)."""

from __future__ import annotations

import numpy as np
import pytest

from gcnet import matching
from gcnet.registration import register_descriptors
from gcnet.verification import verify_pose


def _clouds(n=300, seed=0):
    rng = np.random.default_rng(seed)
    source = rng.uniform(-1, 1, size=(n, 3))
    return source, source + [0.1, 0.0, 0.0]


def _descriptors(n, seed=1, dim=8):
    return np.random.default_rng(seed).normal(size=(n, dim)).astype(np.float32)


@pytest.mark.parametrize("level", [5, -4, 1.0, True, "0"])
def test_match_level_outside_the_levels_is_refused_by_name(level):
    source, target = _clouds()
    levels = [_descriptors(300, s) for s in range(3)]
    with pytest.raises(ValueError, match="match_level"):
        register_descriptors(source, target, levels, levels, inlier_threshold=0.05, match_level=level)


def test_nan_descriptors_are_named_as_the_caller_named_them():
    source, target = _clouds()
    bad = _descriptors(300)
    bad[7, 2] = np.nan
    with pytest.raises(ValueError, match=r"source_levels\[0\]"):
        register_descriptors(source, target, [bad], [_descriptors(300)], inlier_threshold=0.05)
    with pytest.raises(ValueError, match="target_features"):
        matching.match_features(_descriptors(300), bad)


@pytest.mark.parametrize("count", [-1, 1.5, True])
def test_alternative_hypotheses_must_be_a_count(count):
    source, target = _clouds()
    levels = [_descriptors(300)]
    with pytest.raises((ValueError, TypeError), match="alternative_hypotheses"):
        register_descriptors(source, target, levels, levels, inlier_threshold=0.05, alternative_hypotheses=count)


def _pose_inputs():
    source, target = _clouds()
    T = np.eye(4)
    T[0, 3] = 0.1
    return source, target, T, source[:100], target[:100]


@pytest.mark.parametrize("kwargs, name", [
    ({"nearest_distances": np.zeros(10)}, "nearest_distances"),
    ({"nearest_distances": np.full(300, np.nan)}, "nearest_distances"),
    ({"nearest_distances": -np.ones(300)}, "nearest_distances"),
    ({"runner_up_inliers": -1}, "runner_up_inliers"),
    ({"num_tests": -5}, "num_tests"),
    ({"num_tests": 2.5}, "num_tests"),
])
def test_verify_pose_refuses_inconsistent_evidence(kwargs, name):
    source, target, T, sc, tc = _pose_inputs()
    with pytest.raises((ValueError, TypeError), match=name):
        verify_pose(source, target, T, sc, tc, 0.02, **kwargs)


def test_a_threshold_longer_than_the_clouds_verifies_nothing():
    source, target, T, sc, tc = _pose_inputs()
    right = verify_pose(source, target, T, sc, tc, 0.02)
    assert right.converged  # the exact pose at a sane threshold
    huge = verify_pose(source, target, T, sc, tc, 1e6)
    assert not huge.converged and huge.score == 0.0
    assert "inlier threshold" in huge.reason and "every pose fits" in huge.reason


def test_register_with_a_huge_threshold_says_why(monkeypatch):
    source, target = _clouds(2000)
    levels = [_descriptors(2000)]
    result = register_descriptors(source, target, levels, levels, inlier_threshold=1e6)
    assert not result.converged and "every pose fits" in result.info["reason"]
