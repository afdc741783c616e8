"""Candidate edges that the pose graph confirms (gcnet.multiway.candidates, issue 29 round 3).

Oracle: the exact poses of a synthetic indoor sequence. Trusted edges are the exact relative
poses jittered by a known error; the edges into the last cloud are untrusted (scores below
min_score, as the pairwise verification leaves a symmetric pair) and built from the truth turned
by a known angle, so that where the cloud lands can be checked against where it is.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcnet.data.sequences import indoor_sequence
from gcnet.multiway import solve_multiway
from gcnet.multiway.candidates import trusted_components
from gcnet.multiway.edges import make_edge
from gcnet.multiway.register import refine_and_solve
from gcnet.multiway.solve import trust_reason
from gcnet.transforms import euler_zyx, from_rotation_translation, transformation_errors
from sequence_edges import jitter, truth

pytest.importorskip("gtsam")

N = 6
LAST = N - 1
SYMMETRIC = "the scene is symmetric: the pose turned 90 degrees about the target's dominant axis fits as well"


@pytest.fixture(scope="module")
def sequence():
    return indoor_sequence(4, scans=N)


@pytest.fixture(scope="module")
def clouds(sequence):
    return [c.astype(np.float64) for c in sequence.clouds]


def _turned(sequence, i, j):
    """T_i_j with cloud j turned 90 degrees about its camera's vertical axis (OpenCV: y down),
    through the middle of its points: what a room's symmetry offers as a rival."""
    turn = from_rotation_translation(euler_zyx(0.0, np.radians(90), 0.0), (0.0, 0.0, 0.0))
    centre = np.mean(sequence.clouds[j], axis=0)
    about = from_rotation_translation(np.eye(3), centre) @ turn @ from_rotation_translation(np.eye(3), -centre)
    return truth(sequence, i, j) @ about


def _edges(sequence, clouds, into_last, rng):
    """Trusted (i, i+1), (i, i+2) among clouds 0..LAST-1, plus the untrusted ``into_last``
    [(i, pose T_i_LAST, rivals, score)]."""
    edges = [make_edge(i, j, truth(sequence, i, j) @ jitter(rng), 0.9, True, None, 0.05, clouds, "gtsam")
             for d in (1, 2) for i in range(LAST - d) for j in [i + d]]
    for i, pose, rivals, score in into_last:
        edges.append(make_edge(i, LAST, pose, score, False, SYMMETRIC, 0.05, clouds, "gtsam", rivals=rivals))
    return edges


def _solve(clouds, edges):
    first = solve_multiway(N, edges)
    return first, refine_and_solve(clouds, edges, first, min_score=0.5, optimizer="gtsam", rotation_tolerance=5.0,
                                   translation_tolerance=None, timings={})


def test_a_turned_edge_whose_rival_is_right_is_confirmed_by_a_cycle(sequence, clouds):
    rng = np.random.default_rng(0)
    # (4, 5): the registration's pose is the 90-degree turn, its symmetric rival (unsettled, off by
    # the jitter) the truth; (3, 5): the right pose, just under min_score. Each alone places nothing.
    turned = [(LAST - 1, _turned(sequence, LAST - 1, LAST), [truth(sequence, LAST - 1, LAST) @ jitter(rng, 1.0, 0.02)],
               0.45),
              (LAST - 2, truth(sequence, LAST - 2, LAST) @ jitter(rng, 1.0, 0.02), [], 0.40)]
    edges = _edges(sequence, clouds, turned, rng)
    first, result = _solve(clouds, edges)
    assert not first.placed[LAST]  # the oracle can fail: without the candidates the cloud is not placed
    assert result.placed.all() and not result.unplaced
    rre, rte = transformation_errors(result.poses[LAST], sequence.poses[LAST])
    assert rre < 1.0 and rte < 0.03
    confirmed = {(e.i, e.j): e for e in result.confirmed_candidates}
    assert set(confirmed) == {(LAST - 1, LAST), (LAST - 2, LAST)}
    rival = confirmed[(LAST - 1, LAST)]
    assert "its symmetric rival 1" in rival.candidate and "its pose" in confirmed[(LAST - 2, LAST)].candidate
    assert f"({LAST - 2}, {LAST})" in rival.candidate and "agree" in rival.candidate
    # the edge now holds the settled rival, the registration's turned pose is kept beside it
    assert np.array_equal(rival.pairwise_pose, turned[0][1])
    assert transformation_errors(rival.pose, truth(sequence, LAST - 1, LAST))[0] < 1.0
    assert transformation_errors(rival.pairwise_pose, truth(sequence, LAST - 1, LAST))[0] > 80


def test_without_the_right_rival_one_edge_does_not_place_the_cloud(sequence, clouds):
    """The same two edges, but the turned one's rival is missing: the right (3, 5) is alone, so the
    cloud stays unplaced, and the reason says so."""
    rng = np.random.default_rng(0)
    turned = [(LAST - 1, _turned(sequence, LAST - 1, LAST), [], 0.45),
              (LAST - 2, truth(sequence, LAST - 2, LAST) @ jitter(rng, 1.0, 0.02), [], 0.40)]
    _, result = _solve(clouds, _edges(sequence, clouds, turned, rng))
    assert result.placed[:LAST].all() and not result.placed[LAST]
    assert np.isnan(result.poses[LAST]).all() and not result.confirmed_candidates
    assert "candidates of cloud 5" in result.unplaced[LAST] and "not placed" in result.unplaced[LAST]


def test_a_cloud_whose_only_edge_is_ambiguous_stays_unplaced_with_its_reason(sequence, clouds):
    # its only edge is even right (the truth, a little off): one unconfirmed edge is not enough
    rng = np.random.default_rng(1)
    only = [(LAST - 1, truth(sequence, LAST - 1, LAST) @ jitter(rng, 1.0, 0.02), [_turned(sequence, LAST - 1, LAST)],
             0.45)]
    _, result = _solve(clouds, _edges(sequence, clouds, only, rng))
    assert result.placed.tolist() == [True] * LAST + [False]
    reason = result.unplaced[LAST]
    assert "no trusted edges connect it to cloud 0" in reason and "the scene is symmetric" in reason
    assert "rests on one edge, (4, 5), its only candidate edge: nothing confirms it" in reason
    assert [e.status for e in result.edges if LAST in (e.i, e.j)] == ["rejected"]


def test_trusted_components_chain_the_unplaced_clouds_from_their_anchor(sequence, clouds):
    rng = np.random.default_rng(2)
    edges = [make_edge(i, j, truth(sequence, i, j), 0.9, True, None, 0.05, clouds, "gtsam")
             for i, j in [(0, 1), (2, 3), (3, 4), (2, 4)]]
    edges.append(make_edge(1, 2, truth(sequence, 1, 2) @ jitter(rng), 0.2, True, None, 0.05, clouds, "gtsam"))
    poses = np.full((N, 4, 4), np.nan)
    poses[0], poses[1] = np.eye(4), sequence.poses[1]
    components = trusted_components(N, edges, poses, lambda e: trust_reason(e, 0.5) is None)
    assert [members for members, _ in components] == [[2, 3, 4], [5]]
    members, chained = components[0]
    for m in members:  # T_anchor_m = inv(P_2) @ P_m, exactly: the edges are the truth
        assert np.allclose(chained[m], truth(sequence, 2, m), atol=1e-9)


def test_a_confirmed_candidate_left_alone_is_switched_off(sequence, clouds):
    """The bridge rule: a confirmed candidate whose partner is gone is one unconfirmed edge."""
    rng = np.random.default_rng(3)
    edges = [make_edge(i, i + 1, truth(sequence, i, i + 1) @ jitter(rng), 0.9, True, None, 0.05, clouds, "gtsam")
             for i in range(3)]
    edges[-1].candidate = "confirmed candidate: (test)"
    edges[-1].score, edges[-1].converged = 0.3, False
    result = solve_multiway(4, edges)
    assert result.placed.tolist() == [True, True, True, False]
    assert edges[-1].status == "rejected" and "one unconfirmed edge places nothing" in edges[-1].reason


def test_trusted_components_switch_off_a_turned_edge_inside_the_component(sequence, clouds):
    """Clouds 2-5 unplaced, joined by right edges and by a trusted (3, 5) turned 180 degrees
    (round 6's fresh room 30303): a breadth-first chain from cloud 2 meets (3, 5) before (4, 5)
    and folds cloud 5; the component's own solve switches the turn off and places 5 right."""
    rng = np.random.default_rng(4)
    edges = [make_edge(i, j, truth(sequence, i, j), 1.0, True, None, 0.05, clouds, "gtsam")
             for i, j in [(0, 1), (2, 3), (3, 4), (2, 4), (4, 5)]]
    turned = make_edge(3, 5, truth(sequence, 3, 5) @ from_rotation_translation(euler_zyx(np.pi, 0.0, 0.0), (0.0, 0.0, 0.0))
                       @ jitter(rng), 0.72, True, None, 0.05, clouds, "gtsam")
    turned.information = edges[-1].information.copy()  # trusted, as the verification trusted it
    edges.append(turned)
    poses = np.full((N, 4, 4), np.nan)
    poses[0], poses[1] = np.eye(4), sequence.poses[1]
    trusted = lambda e: trust_reason(e, 0.5) is None  # noqa: E731
    assert all(trusted(e) for e in edges)
    (members, chained), = trusted_components(N, edges, poses, trusted)
    assert members == [2, 3, 4, 5]
    for m in members:
        rotation, translation = transformation_errors(chained[m], truth(sequence, 2, m))
        assert rotation < 0.1 and translation < 1e-3, (m, rotation, translation)
