"""A block's placement judged on the whole scene (gcnet.multiway.placement, issue 29 round 5).

Oracle: the exact poses of a synthetic indoor sequence (clouds 0..2 placed at the truth, clouds
3..4 the block, chained from the truth), closed-form motions for the agreement rule, and a count
of the scene ICPs run for the memo of agreeing starts.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from gcnet.data.sequences import indoor_sequence
from gcnet.multiway.placement import FREE_SPACE_WEIGHT, SCENE_SAMPLE, Scene, agree, clusters
from gcnet.multiway.refine import REFINE_INLIER_VOXELS, FineClouds, fine_voxel_size
from gcnet.transforms import apply, euler_zyx, from_rotation_translation, invert, transformation_errors

N = 5
BLOCK = [3, 4]
TOLERANCE = (5.0, 0.2)


@pytest.fixture(scope="module")
def sequence():
    return indoor_sequence(7, scans=N)


@pytest.fixture(scope="module")
def scene_parts(sequence):
    clouds = [c.astype(np.float64) for c in sequence.clouds]
    fine = FineClouds(clouds, fine_voxel_size(clouds), 2)
    placed = np.array(sequence.poses, dtype=np.float64, copy=True)
    placed[BLOCK] = np.nan
    chained = {m: invert(sequence.poses[BLOCK[0]]) @ sequence.poses[m] for m in BLOCK}
    return fine, placed, chained


def _moved(pose, deg, metres):
    return pose @ from_rotation_translation(euler_zyx(np.radians(deg), 0.0, 0.0), (metres, 0.0, 0.0))


@given(deg=st.floats(-179.0, 179.0), metres=st.floats(-2.0, 2.0), axis=st.integers(0, 2))
@settings(max_examples=60, deadline=None)
def test_agree_measures_the_motion_between_two_placements(deg, metres, axis):
    """Closed form: B = A moved by a turn of ``deg`` about one axis and a shift of ``metres``."""
    angles = [0.0, 0.0, 0.0]
    angles[axis] = np.radians(deg)
    A = from_rotation_translation(euler_zyx(0.3, -0.2, 0.1), (1.0, 2.0, 3.0))
    B = A @ from_rotation_translation(euler_zyx(*angles), (0.0, metres, 0.0))
    ok, rotation, translation = agree(A, B, TOLERANCE)
    assert rotation == pytest.approx(abs(deg), abs=1e-6)
    assert translation == pytest.approx(abs(metres), abs=1e-9)
    # on the tolerance itself rounding decides (0.2 m came back as 0.2000000000000001): not judged there
    assume(abs(abs(deg) - TOLERANCE[0]) > 1e-6 and abs(abs(metres) - TOLERANCE[1]) > 1e-9)
    assert ok == (abs(deg) <= TOLERANCE[0] and abs(metres) <= TOLERANCE[1])


def test_clusters_group_agreeing_placements_best_first():
    """Items of two edges agreeing on one placement and one elsewhere: two clusters, the better
    coincidence first, each edge once per cluster (its best item)."""
    edge_a, edge_b = object(), object()
    here, there = np.eye(4), _moved(np.eye(4), 90.0, 0.0)
    items = [(edge_a, 0, here, 0.4), (edge_b, 1, _moved(here, 1.0, 0.05), 0.5), (edge_a, 2, there, 0.3),
             (edge_a, 1, _moved(here, -1.0, 0.0), 0.45)]
    groups = clusters(items, TOLERANCE)
    assert [round(seed[3], 2) for seed, _ in groups] == [0.5, 0.3]
    assert {id(edge_a), id(edge_b)} == set(groups[0][1])
    assert groups[0][1][id(edge_a)][3] == 0.45  # edge a's best item there
    assert list(groups[1][1]) == [id(edge_a)]


def test_scene_settles_a_block_onto_the_truth_and_does_not_repeat_an_agreeing_start(sequence, scene_parts):
    fine, placed, chained = scene_parts
    scene = Scene(fine, placed, 0.05, TOLERANCE)
    truth = sequence.poses[BLOCK[0]]
    T, coincidence = scene.settle(BLOCK, chained, _moved(truth, 2.0, 0.08))
    rotation, translation = transformation_errors(T, truth)
    assert rotation < 0.5 and translation < 0.03, (rotation, translation)
    assert scene.icp_runs == 1
    again = scene.settle(BLOCK, chained, _moved(truth, -1.5, -0.05))  # agrees with the first start
    assert scene.icp_runs == 1 and again[0] is T
    turned = scene.settle(BLOCK, chained, _moved(truth, 90.0, 0.0))  # a turn: a placement of its own
    assert scene.icp_runs == 2
    assert turned is None or turned[1] < coincidence
    scene.settle([BLOCK[0]], {BLOCK[0]: np.eye(4)}, _moved(truth, 2.0, 0.08))  # another block: its own
    assert scene.icp_runs == 3


def test_free_space_is_clear_at_the_truth_and_counts_against_a_turned_placement(sequence, scene_parts):
    """At the exact placement no point lands where another scan's sensor saw empty space; turned
    by 90 or 180 degrees about the block's sensor, the far walls do. The support is the coincidence
    less FREE_SPACE_WEIGHT times that share, best first."""
    fine, placed, chained = scene_parts
    scene = Scene(fine, placed, 0.05, TOLERANCE)
    truth = sequence.poses[BLOCK[0]]
    starts = [truth, _moved(truth, 90.0, 0.0), _moved(truth, 180.0, 0.0)]
    free = scene.free_space(BLOCK, chained, starts)
    assert free[0] < 0.01 and min(free[1:]) > free[0] + 0.02, free
    items = [(None, h, T, 0.3) for h, T in enumerate(starts)]  # equal coincidences: free space decides
    groups = clusters(items, TOLERANCE)
    ranked = scene.rank(groups, BLOCK, chained)
    assert [entry[0][1] for entry in ranked][0] == 0
    for seed, _, coincidence, share, _ in ranked:
        assert seed[3] == pytest.approx(coincidence - FREE_SPACE_WEIGHT * share)
        assert share == pytest.approx(free[seed[1]])


def test_the_coincidence_as_it_is_counts_the_blocks_points_near_the_placed_clouds(sequence, scene_parts):
    """Oracle: brute force, every block point's distance to every placed sampled point, the share
    within the fine distance taken both ways; at the truth the block lies on the placed clouds'
    surfaces, moved 3 m away on none of them, and the settled coincidence at the truth is the same
    measure after ICP (no worse)."""
    fine, placed, chained = scene_parts
    scene = Scene(fine, placed, 0.05, TOLERANCE)
    truth = sequence.poses[BLOCK[0]]
    sigma = REFINE_INLIER_VOXELS * fine.fine_voxel
    block = np.concatenate([apply(truth @ chained[m], fine[m][0][:: max(1, len(fine[m][0]) // SCENE_SAMPLE)])
                            for m in BLOCK])
    distance = np.sqrt(((block[:, None, :] - scene.points[None, :, :]) ** 2).sum(-1))
    at_truth = scene.coincidence(BLOCK, chained, truth)
    assert at_truth == pytest.approx(max(np.mean(distance.min(axis=1) <= sigma), np.mean(distance.min(axis=0) <= sigma)))
    assert at_truth > 0.05
    assert scene.coincidence(BLOCK, chained, _moved(truth, 0.0, 3.0) @ from_rotation_translation(np.eye(3),
                                                                                                (0, 0, 3.0))) == 0.0
    assert scene.settle(BLOCK, chained, truth)[1] >= at_truth - 0.02
