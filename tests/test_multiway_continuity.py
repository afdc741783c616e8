"""The sensor's path as evidence (gcnet.multiway.continuity): jumps where a block meets its
sequence neighbours, and the runs between them that the judgement takes (gcnet.multiway.ambiguity).

Oracles: a sensor carried round a circle (closed-form poses), a block of it turned about the
circle's centre by a known angle, and steps built as a known step composed with a known turn or
shift.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcnet.multiway.ambiguity import runs_to_judge
from gcnet.multiway.continuity import (JUMP_DEGREES, JUMP_TRANSLATION_SHARE, boundary_jumps, is_jump, path_jumps,
                                       typical_step)
from gcnet.multiway.placement import wins
from gcnet.multiway.result import Edge
from gcnet.transforms import axis_angle, from_rotation_translation, invert

N = 12
TOLERANCE = 0.2  # the residual translation tolerance, metres


def _circle(yaw_steps, radius=0.4, jitter=None):
    """T_0_k of a camera on a circle, heading outwards, turning by ``yaw_steps`` (radians)."""
    phi = np.concatenate([[0.0], np.cumsum(yaw_steps)])
    world = []
    for k, p in enumerate(phi):
        R = axis_angle([0, 0, 1], p)
        if jitter is not None:
            R = R @ axis_angle([0, 1, 0], jitter[k])  # the camera's pitch, different in every scan
        world.append(from_rotation_translation(R, [radius * np.cos(p), radius * np.sin(p), 1.4]))
    return np.stack([invert(world[0]) @ W for W in world])


def _turned(poses, members, degrees, centre=(0.0, 0.0)):
    """The poses with ``members`` turned about a vertical axis through ``centre`` (scan 0's frame)."""
    turn = from_rotation_translation(axis_angle([0, 0, 1], np.radians(degrees)), [0, 0, 0])
    shift = from_rotation_translation(np.eye(3), [*centre, 0.0])
    out = np.array(poses, copy=True)
    for m in members:
        out[m] = shift @ turn @ invert(shift) @ poses[m]
    return out


def _path(seed):
    rng = np.random.default_rng(seed)
    return _circle(np.radians(rng.uniform(20, 40, N - 1)), jitter=np.radians(rng.uniform(-8, 8, N)))


@given(seed=st.integers(0, 10_000), outlier=st.integers(0, N - 2))
@settings(max_examples=40, deadline=None)
def test_the_typical_step_is_one_of_the_paths_own_not_the_wrong_one(seed, outlier):
    poses = _turned(_path(seed), range(outlier + 1, N), 180.0, centre=(0.3, -0.2))
    steps = [invert(poses[k]) @ poses[k + 1] for k in range(N - 1)]
    typical = typical_step(steps)
    assert typical is not steps[outlier]  # the medoid is never the turned step
    assert typical_step(steps[:2]) is None


@given(degrees=st.floats(0, 180), axis=st.sampled_from([[0, 0, 1], [1, 0, 0], [1, 1, 1]]))
@settings(max_examples=60, deadline=None)
def test_a_step_turned_from_the_typical_one_is_a_jump_from_45_degrees(degrees, axis):
    typical = invert(_circle([0.5])[0]) @ _circle([0.5])[1]
    step = typical @ from_rotation_translation(axis_angle(axis, np.radians(degrees)), [0, 0, 0])
    if abs(degrees - JUMP_DEGREES) > 1e-6:
        assert is_jump(step, typical, TOLERANCE) == (degrees > JUMP_DEGREES)


@given(shift=st.floats(0, 6), length=st.floats(0.1, 5))
@settings(max_examples=60, deadline=None)
def test_a_step_shifted_from_the_typical_one_is_a_jump_beyond_a_share_of_its_length(shift, length):
    typical = from_rotation_translation(axis_angle([0, 0, 1], 0.3), [length, 0, 0])
    step = from_rotation_translation(typical[:3, :3], [length, shift, 0])
    limit = max(JUMP_TRANSLATION_SHARE * length, TOLERANCE)
    if abs(shift - limit) > 1e-6:
        assert is_jump(step, typical, TOLERANCE) == (shift > limit)


def test_a_step_over_an_unplaced_cloud_is_measured_against_two_typical_steps():
    poses = _circle(np.radians([30.0] * (N - 1)))
    typical = invert(poses[0]) @ poses[1]
    two = invert(poses[3]) @ poses[5]
    assert not is_jump(two, typical, TOLERANCE, gap=2)
    assert is_jump(two, typical, TOLERANCE, gap=1)  # two steps' turn is not one step's


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_a_turned_block_jumps_at_both_ends_and_the_path_does_not(seed):
    poses = _path(seed)
    assert path_jumps(poses, TOLERANCE) == []
    for degrees in (90.0, 180.0):
        assert path_jumps(_turned(poses, range(4, 8), degrees), TOLERANCE) == [(3, 4), (7, 8)]
    # scan 5 unplaced, scans 6-11 turned: the jump is the step over the gap
    gapped = _turned(poses, range(6, N), 90.0)
    gapped[5] = np.nan
    assert path_jumps(gapped, TOLERANCE) == [(4, 6)]


@pytest.mark.parametrize("seed", [3, 4])
def test_a_blocks_placements_are_counted_by_the_jumps_at_its_boundary(seed):
    truth = _path(seed)
    members = [4, 5, 6, 7]
    rest = np.array(truth, copy=True)
    rest[members] = np.nan
    chained = {m: invert(truth[4]) @ truth[m] for m in members}
    turned = _turned(truth, members, 180.0)
    assert boundary_jumps(rest, members, chained, [truth[4], turned[4]], TOLERANCE) == [0, 2]
    end = [9, 10, 11]  # a block at the end of the sequence has one neighbour
    rest = np.array(truth, copy=True)
    rest[end] = np.nan
    chained = {m: invert(truth[9]) @ truth[m] for m in end}
    assert boundary_jumps(rest, end, chained, [truth[9], _turned(truth, end, 90.0)[9]], TOLERANCE) == [0, 1]
    rest[2:9] = np.nan  # no placed neighbour within two steps of the block: no evidence
    assert boundary_jumps(rest, end, chained, [truth[9], _turned(truth, end, 90.0)[9]], TOLERANCE) == [0, 0]


def test_the_runs_between_jumps_are_judged_in_components_of_the_used_edges():
    poses = _turned(_path(5), range(4, 8), 180.0)
    nan = np.full((4, 4), np.nan)
    edges = [Edge(i=k, j=k + 1, pose=nan, score=1.0, converged=True) for k in range(N - 1) if k != 5]
    placed = np.ones(N, dtype=bool)
    blocks = runs_to_judge(edges, poses, placed, TOLERANCE)
    # the run 4-7 has no used edge (5, 6): two blocks; 8-11 beyond the second jump is one; the
    # run holding cloud 0 is not judged
    assert [b for b, _ in blocks] == [[4, 5], [6, 7], [8, 9, 10, 11]]
    assert ["(3, 4), (7, 8)" in why for _, why in blocks] == [True, True, False]
    assert "(7, 8)" in blocks[2][1]
    assert runs_to_judge(edges, _path(5), placed, TOLERANCE) == []


def _ranked(support, jumps):
    return ((None, 0, np.eye(4), support), {}, support, 0.0, jumps)


def test_a_placement_breaking_the_path_is_no_rival_of_one_that_keeps_it():
    # the path-keeping placement wins though another coincides better
    assert wins([_ranked(0.05, 0), _ranked(0.30, 2)]) == (True, 0.0)
    assert wins([_ranked(0.05, 0), _ranked(0.05, 0)])[0] is False  # two whole paths: the margin decides
    # where the best breaks the path too, every placement is a rival
    assert wins([_ranked(0.05, 1), _ranked(0.30, 2)]) == (False, 0.30)
