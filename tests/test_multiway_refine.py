"""The graph-seeded refinement of multiway's trusted edges (gcnet.multiway.refine, issue 29).

Oracle: the exact poses of a synthetic indoor sequence. Edges are the exact relative poses
jittered by a known error; the refinement, started from the graph they optimise to, must bring
each edge back near the exact pose (closer than the jitter), keep the pairwise pose beside it,
and refuse an ICP that moves an edge beyond the tolerance.
"""

from __future__ import annotations

import numpy as np
import pytest

from gcnet.data.sequences import indoor_sequence
from gcnet.multiway import solve_multiway
from gcnet.multiway.edges import make_edge, sequence_pairs
from gcnet.multiway.refine import fine_voxel_size, graph_edges, refine_edges
from gcnet.transforms import euler_zyx, from_rotation_translation, invert, transformation_errors

pytest.importorskip("gtsam")


@pytest.fixture(scope="module")
def sequence():
    return indoor_sequence(4, scans=6)


def _jittered_edges(sequence, rng, noise_deg=1.5, noise_m=0.04):
    edges = []
    for i, j in sequence_pairs(len(sequence)):
        T = invert(sequence.poses[i]) @ sequence.poses[j]
        jitter = from_rotation_translation(euler_zyx(*np.radians(rng.normal(0, noise_deg, 3))), rng.normal(0, noise_m, 3))
        edges.append(make_edge(i, j, T @ jitter, 0.9, True, None, 0.05, sequence.clouds, "gtsam"))
    return edges


def _edge_errors(sequence, edges):
    return np.array([transformation_errors(e.pose, invert(sequence.poses[e.i]) @ sequence.poses[e.j]) for e in edges])


def test_refined_edges_come_back_to_the_exact_poses(sequence):
    edges = _jittered_edges(sequence, np.random.default_rng(0))
    before = _edge_errors(sequence, edges)
    originals = [e.pose.copy() for e in edges]
    result = solve_multiway(len(sequence), edges)
    clouds = [c.astype(np.float64) for c in sequence.clouds]
    counts = refine_edges(clouds, result.edges, result.poses, fine_voxel=fine_voxel_size(clouds), optimizer="gtsam",
                          tolerance=result.tolerance)
    used = [e for e in edges if e.status == "used"]
    assert counts["refined"] >= 0.8 * len(used) and counts["refined"] + counts["kept"] == len(used)
    after = _edge_errors(sequence, edges)
    refined = np.array([e.pairwise_pose is not None for e in edges])
    # the oracle can fail: the jitter was large (median over 1 degree / 3 cm)
    assert np.median(before[:, 0]) > 1.0 and np.median(before[:, 1]) > 0.03
    assert np.median(after[refined, 0]) < 0.5 and np.median(after[refined, 1]) < 0.015
    for e, original in zip(edges, originals):  # the pairwise pose is kept beside the refined one
        assert np.array_equal(e.pairwise_pose if e.pairwise_pose is not None else e.pose, original)
        if e.pairwise_pose is not None:
            assert e.information is not None and np.allclose(e.information, e.information.T)
    # and solving again on the refined edges gives poses nearer the exact ones than the first solve
    again = solve_multiway(len(sequence), edges)
    first = np.array([transformation_errors(result.poses[k], sequence.poses[k])[1] for k in range(len(sequence))])
    second = np.array([transformation_errors(again.poses[k], sequence.poses[k])[1] for k in range(len(sequence))])
    assert np.sqrt(np.mean(second ** 2)) < 0.5 * np.sqrt(np.mean(first ** 2))


def test_an_icp_moving_beyond_the_tolerance_is_not_taken(sequence):
    edges = _jittered_edges(sequence, np.random.default_rng(1))
    result = solve_multiway(len(sequence), edges)
    poses = [e.pose.copy() for e in edges]
    clouds = [c.astype(np.float64) for c in sequence.clouds]
    counts = refine_edges(clouds, edges, result.poses, fine_voxel=0.04, optimizer="gtsam", tolerance=(1e-6, 1e-9))
    assert counts["refined"] == 0 and counts["kept"] == len(result.used_edges)
    assert all(np.array_equal(e.pose, p) and e.pairwise_pose is None for e, p in zip(edges, poses))


def test_rejected_and_unplaced_edges_are_left_alone(sequence):
    edges = _jittered_edges(sequence, np.random.default_rng(2))
    result = solve_multiway(len(sequence), edges)
    edges[0].status = "rejected"
    poses = result.poses.copy()
    poses[5] = np.nan  # cloud 5 not placed: none of its edges is touched
    clouds = [c.astype(np.float64) for c in sequence.clouds]
    refine_edges(clouds, edges, poses, fine_voxel=0.04, optimizer="gtsam", tolerance=result.tolerance)
    assert edges[0].pairwise_pose is None
    assert all(e.pairwise_pose is None for e in edges if 5 in (e.i, e.j))


@pytest.mark.parametrize("fine_voxel", [0.0, -1.0, float("nan")])
def test_bad_fine_voxel_is_named(sequence, fine_voxel):
    with pytest.raises(ValueError, match="fine_voxel"):
        refine_edges(sequence.clouds, [], np.full((6, 4, 4), np.nan), fine_voxel=fine_voxel, optimizer="gtsam",
                     tolerance=(5.0, 0.2))


def test_graph_edges_join_the_other_overlapping_pairs_at_their_exact_poses():
    # 15 degree steps: scans two apart overlap well (at 30 degrees, the fixture's, their fitness is
    # under 0.3 and they get no graph edge, as on the benchmark's indoor sequences)
    sequence = indoor_sequence(4, scans=6, yaw_step_deg=15.0)
    rng = np.random.default_rng(3)
    n = len(sequence)
    # the pairwise edges' own errors (0.3 deg, 1 cm): graph edges start from the poses they give
    edges = [e for e in _jittered_edges(sequence, rng, noise_deg=0.3, noise_m=0.01) if e.j - e.i == 1]
    # a registered edge the pairwise score did not trust: its pair may still get a graph edge
    wrong = make_edge(0, 2, invert(sequence.poses[0]) @ sequence.poses[2], 0.1, True, None, 0.05, sequence.clouds,
                      "gtsam")
    result = solve_multiway(n, edges + [wrong])
    assert wrong.status == "rejected"
    clouds = [c.astype(np.float64) for c in sequence.clouds]
    added = graph_edges(clouds, result.edges, result.poses, fine_voxel=fine_voxel_size(clouds), optimizer="gtsam",
                        tolerance=result.tolerance)
    assert added, "the scans 60 degrees apart overlap: some (i, i+2) pair must be joined"
    used = {(e.i, e.j) for e in result.used_edges}
    for e in added:
        assert e.graph and e.converged and (e.i, e.j) not in used and e.i < e.j
        assert 0.3 <= e.score <= 1.0 and e.information.shape == (6, 6)
        rre, rte = transformation_errors(e.pose, invert(sequence.poses[e.i]) @ sequence.poses[e.j])
        assert rre < 0.5 and rte < 0.015
    # a graph edge beside the rejected registered one of the same pair is no duplicate; both count
    again = solve_multiway(n, result.edges + added)
    assert all(e.status == "used" for e in added) and again.placed.all()
    assert [e.graph for e in again.edges].count(True) == len(added)
    # no pair overlaps fully: a fitness of 1 admits none
    assert graph_edges(clouds, result.edges, result.poses, fine_voxel=0.04, optimizer="gtsam",
                       tolerance=result.tolerance, min_fitness=1.0) == []
    with pytest.raises(ValueError, match="min_fitness"):
        graph_edges(clouds, result.edges, result.poses, fine_voxel=0.04, optimizer="gtsam",
                    tolerance=result.tolerance, min_fitness=1.5)
