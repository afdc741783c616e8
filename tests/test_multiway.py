"""gcnet.register_multiway and its lower level solve_multiway (issue 29).

Oracles: the exact poses of synthetic sequences (gcnet.data.sequences); edges built from those
poses, so that a wrong one can be injected with a known error and a high weight.
"""

from __future__ import annotations

import sys

import numpy as np
import pytest

import gcnet
from gcnet.data.sequences import indoor_sequence
from gcnet.evaluation.trajectory import trajectory_errors
from gcnet.extras import MissingExtraError
from gcnet.multiway import Edge, solve_multiway
from gcnet.multiway.edges import loop_candidates, make_edge, sequence_pairs
from gcnet.multiway.information import information_matrix
from gcnet.multiway.pose_graph import OPTIMIZERS
from gcnet.transforms import euler_zyx, from_rotation_translation, invert, transformation_errors

pytest.importorskip("gtsam")


@pytest.fixture(scope="module")
def sequence():
    return indoor_sequence(4, scans=9)


@pytest.fixture(scope="module")
def multiway(sequence):
    return gcnet.register_multiway(sequence.clouds, progress=False, seed=0)


def test_a_sequence_lands_on_its_exact_poses(sequence, multiway):
    errors = trajectory_errors(multiway.poses, sequence.poses, "indoor")
    assert multiway.placed.all() and not multiway.unplaced
    assert errors.within == len(sequence) - 1
    assert errors.ate_translation < 0.08 and errors.ate_rotation < 1.0
    assert np.array_equal(multiway.poses[0], np.eye(4))
    # n = 9 > 8: the neighbours (i, i+1), (i, i+2), and loop closures only >= 3 apart (this arc of
    # 240 degrees has none that overlaps enough: test_loop_candidates_* checks the choice)
    pairs = {(e.i, e.j) for e in multiway.edges}
    assert set(sequence_pairs(9)) <= pairs and all(j - i >= 3 for i, j in pairs - set(sequence_pairs(9)))
    for e in multiway.used_edges:  # every constraint agrees with the optimised poses
        assert e.residual_rotation <= multiway.tolerance[0] and e.residual_translation <= multiway.tolerance[1]
    assert set(multiway.timings) >= {"pairwise", "information", "optimisation", "total"}
    assert multiway.timings["optimisation"] < multiway.timings["pairwise"]


def _exact_edges(sequence, pairs, optimizer, rng, noise_deg=0.3, noise_m=0.01):
    edges = []
    for i, j in pairs:
        T = invert(sequence.poses[i]) @ sequence.poses[j]
        jitter = from_rotation_translation(euler_zyx(*np.radians(rng.normal(0, noise_deg, 3))), rng.normal(0, noise_m, 3))
        edges.append(make_edge(i, j, T @ jitter, 0.9, True, None, 0.05, sequence.clouds, optimizer))
    return edges


@pytest.mark.parametrize("optimizer", OPTIMIZERS)
def test_an_injected_wrong_loop_closure_with_a_high_weight_is_rejected(sequence, optimizer):
    if optimizer == "open3d":
        pytest.importorskip("open3d")
    rng = np.random.default_rng(0)
    pairs = [p for p in sequence_pairs(9)] + [(0, 3), (3, 6)]
    edges = _exact_edges(sequence, pairs, optimizer, rng)
    # the lie: clouds 0 and 5 as if 1.5 m and 40 degrees apart from where they are, score 0.99
    # and ten times the information of a right edge
    truth = invert(sequence.poses[0]) @ sequence.poses[5]
    lie = truth @ from_rotation_translation(euler_zyx(np.radians(40)), (1.5, 0.0, 0.0))
    wrong = make_edge(0, 5, lie, 0.99, True, None, 0.05, sequence.clouds, optimizer)
    wrong.information = 10 * edges[0].information
    result = solve_multiway(9, edges + [wrong], optimizer=optimizer)
    assert wrong.status == "rejected" and "disagrees" in wrong.reason
    assert [e for e in result.rejected_edges if "disagrees" in e.reason] == [wrong]
    assert len(result.used_edges) >= len(pairs) - 1  # right edges are kept (one may lack inliers)
    assert result.placed.all()
    for k in range(9):  # the edges' own noise (0.3 deg, 1 cm each) is all that is left
        rre, rte = transformation_errors(result.poses[k], sequence.poses[k])
        assert rre < 2.0 and rte < 0.08
    # and the poses are those of the graph without the lie
    clean = solve_multiway(9, _exact_edges(sequence, pairs, optimizer, np.random.default_rng(0)), optimizer=optimizer)
    assert np.allclose(result.poses, clean.poses, atol=1e-6)
    # without the check the lie would have bent the trajectory: the oracle can fail
    assert wrong.residual_rotation > 30


def test_a_scan_that_overlaps_nothing_is_not_placed(sequence):
    rng = np.random.default_rng(1)
    stranger = rng.normal(size=(3000, 3)) * (2.0, 0.3, 1.0) + (0, 0, 3)  # a blob seen by nobody
    clouds = [*sequence.clouds[:3], stranger]
    result = gcnet.register_multiway(clouds, progress=False)
    assert result.placed.tolist() == [True, True, True, False]
    assert np.isnan(result.poses[3]).all()
    assert "no trusted edges connect it to cloud 0" in result.unplaced[3]
    assert {(e.i, e.j) for e in result.edges if 3 in (e.i, e.j)} == {(0, 3), (1, 3), (2, 3)}
    for k in range(3):
        rre, rte = transformation_errors(result.poses[k], sequence.poses[k])
        assert rre < 3 and rte < 0.1


def test_user_given_edges_are_the_only_ones_registered(sequence):
    result = gcnet.register_multiway(sequence.clouds[:3], edges=[(1, 0), (2, 1)], progress=False)
    assert [(e.i, e.j) for e in result.edges] == [(1, 0), (2, 1)]
    for k in range(3):  # an edge (i, j) given as (1, 0) still means T_1_0: the poses come out right
        rre, rte = transformation_errors(result.poses[k], sequence.poses[k])
        assert rre < 2.0 and rte < 0.05


def test_a_dask_run_gives_the_in_process_poses(sequence):
    pytest.importorskip("distributed")
    clouds = sequence.clouds[:3]
    here = gcnet.register_multiway(clouds, progress=False)
    there = gcnet.register_multiway(clouds, scheduler="local:1", progress=False)
    assert np.array_equal(here.poses, there.poses)
    assert [(e.i, e.j, e.score) for e in here.edges] == [(e.i, e.j, e.score) for e in there.edges]


def test_solve_multiway_trusts_by_score_and_reports_the_reason(sequence):
    rng = np.random.default_rng(2)
    edges = _exact_edges(sequence, [(0, 1), (1, 2), (2, 3)], "gtsam", rng)
    edges[2].score = 0.2  # (2, 3) below min_score: cloud 3 has no other edge
    result = solve_multiway(4, edges, min_score=0.5)
    assert result.placed.tolist() == [True, True, True, False]
    assert "score 0.200 below min_score 0.5" in edges[2].reason and "(2, 3)" in result.unplaced[3]


def test_an_unplaced_clouds_trusted_edge_to_another_unplaced_one_says_so(sequence):
    rng = np.random.default_rng(2)
    edges = _exact_edges(sequence, [(0, 1), (1, 2), (2, 3)], "gtsam", rng)
    edges[1].score = 0.2  # (1, 2) below min_score: 2 and 3 are joined to each other only
    result = solve_multiway(4, edges, min_score=0.5)
    assert result.placed.tolist() == [True, True, False, False]
    assert "(2, 3): trusted, but to a cloud not placed either" in result.unplaced[3]
    assert "None" not in result.unplaced[3] and "(1, 2): score 0.200 below" in result.unplaced[2]


def test_information_matrix_against_a_closed_form():
    # points on the three axes at distance 1: sum G^T G is diagonal-ish and known by hand
    points = np.array([[1, 0, 0], [0, 1, 0], [0, 0, 1]] * 4, dtype=float)
    info = information_matrix(points, sigma=0.5, weight=2.0)
    # per point G^T G's rotation block is |p|^2 I - p p^T; its translation block I; cross block [p]x^T...
    expected_rot = np.mean([np.dot(p, p) * np.eye(3) - np.outer(p, p) for p in points], axis=0)
    assert np.allclose(info[:3, :3], 2.0 * expected_rot / 0.25)
    assert np.allclose(info[3:, 3:], 2.0 * np.eye(3) / 0.25)
    assert np.allclose(info, info.T)
    with pytest.raises(ValueError, match="points"):
        information_matrix(points[:5], sigma=0.5)


def test_loop_candidates_pair_overlapping_chained_clouds():
    rng = np.random.default_rng(3)
    block = rng.uniform(0, 1, size=(2000, 3))
    clouds = [block + (0.0 if k in (0, 5) else 10.0 * k, 0, 0) for k in range(6)]
    chained = np.stack([np.eye(4)] * 6)
    chained[3] = np.nan  # not reached: candidates with its nearest reached neighbours
    pairs = loop_candidates(clouds, chained, done=[(0, 1)])
    assert (0, 5) in pairs  # the only overlapping pair at least 3 apart
    assert all(3 in p for p in pairs if p != (0, 5))


@pytest.mark.parametrize("clouds, edges, match", [
    ("one", "auto", "list of clouds"),
    ([np.zeros((10, 3))], "auto", "at least 2"),
    (None, [(0, 2)], r"edges\[0\] = \(0, 2\)"),
    (None, [(1, 1)], "self edge"),
    (None, [(0, 1), (1, 0)], "already joined"),
    (None, [(0, 1.5)], "pair of cloud indices"),
    (None, "every", "'auto' or a list"),
])
def test_bad_input_is_named(clouds, edges, match):
    rng = np.random.default_rng(4)
    clouds = [rng.normal(size=(50, 3)), rng.normal(size=(50, 3))] if clouds is None else clouds
    with pytest.raises((ValueError, TypeError), match=match):
        gcnet.register_multiway(clouds, edges=edges, progress=False)


def test_bad_optimizer_and_missing_gtsam(monkeypatch):
    clouds = [np.zeros((10, 3)), np.ones((10, 3))]
    with pytest.raises(ValueError, match="optimizer"):
        gcnet.register_multiway(clouds, optimizer="ceres", progress=False)
    monkeypatch.setitem(sys.modules, "gtsam", None)
    edge = Edge(0, 1, np.eye(4), 0.9, True, information=np.eye(6), voxel_size=0.05)
    with pytest.raises(MissingExtraError, match=r"pip install 'gcnet\[multiway\]'"):
        solve_multiway(2, [edge])


def test_a_symmetric_family_of_loop_closures_reached_first_loses_to_the_better_supported_one(sequence, monkeypatch):
    """Two wrong loop closures that agree with each other (clouds 5-8 turned by 90 degrees as one,
    as a room's symmetry gives them) are what both chain orders reach first across a broken
    chain; three right ones (to clouds 7 and 8) score a little higher. The start around each switched-off loop
    closure finds the better-supported consensus (seen on a synthetic room, round 2)."""
    import gcnet.multiway.solve as solve

    rng = np.random.default_rng(5)
    # the neighbours (i, i+1), (i, i+2) on either side of a break: nothing joins 0-4 to 5-8
    pairs = [(i, i + d) for d in (1, 2) for i in range(9 - d) if i + d <= 4 or i >= 5]
    edges = _exact_edges(sequence, pairs, "gtsam", rng)
    information = edges[0].information
    turn = from_rotation_translation(euler_zyx(np.radians(90)), (0.3, 0.0, 0.0))

    def loop(i, j, score, wrong):
        T = invert(sequence.poses[i]) @ (turn if wrong else np.eye(4)) @ sequence.poses[j]
        e = make_edge(i, j, T, score, True, None, 0.05, sequence.clouds, "gtsam")
        e.information = information.copy()  # as sure as a neighbour, whatever their overlap
        return e

    wrong = [loop(2, 6, 0.97, True), loop(3, 7, 0.97, True)]
    right = [loop(0, 8, 0.99, False), loop(1, 8, 0.99, False), loop(0, 7, 0.99, False)]

    def solve_all():
        return solve_multiway(9, [*(_copy(e) for e in edges), *map(_copy, wrong), *map(_copy, right)])

    result = solve_all()
    assert result.placed.all()
    assert {(e.i, e.j) for e in result.rejected_edges} == {(2, 6), (3, 7)}
    for k in range(9):
        rre, rte = transformation_errors(result.poses[k], sequence.poses[k])
        assert rre < 2.0 and rte < 0.08
    # the oracle can fail: without the challengers' starts the wrong family wins
    monkeypatch.setattr(solve, "MAX_CHALLENGERS", 0)
    without = solve_all()
    assert {(2, 6), (3, 7)} <= {(e.i, e.j) for e in without.used_edges}
    assert max(transformation_errors(without.poses[k], sequence.poses[k])[0] for k in range(9)) > 45


def _copy(e: Edge) -> Edge:
    from dataclasses import replace

    return replace(e, pose=e.pose.copy(), information=None if e.information is None else e.information.copy())
