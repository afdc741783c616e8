"""A block whose trusted edges disagree is judged on the whole scene (gcnet.multiway.ambiguity, issue 29 round 4).

Oracle: the exact poses of a synthetic indoor sequence. Clouds 1..5 are held together by trusted
edges (the exact relative poses, jittered by a known error); cloud 0's trusted edges into them
are one right pose and two that place the block turned by 180 degrees about cloud 0's vertical
axis (what a room's symmetry gives, the case of fresh rooms 29900 / 29908), scoring higher and
agreeing with each other, so the plain solve places the block turned. Where the clouds land is
checked against where they are.

Most tests judge on the scene alone (``ordered=False``: the sensor's path is no evidence), as the
judgement was designed; the last ones show what the path adds (gcnet.multiway.continuity): a
turned block breaks the sensor's path where it meets cloud 0.
"""

from __future__ import annotations

import copy

import numpy as np
import pytest

from gcnet.data.sequences import indoor_sequence
from gcnet.multiway import solve_multiway
from gcnet.multiway.ambiguity import blocks_to_judge
from gcnet.multiway.continuity import path_jumps
from gcnet.multiway.edges import make_edge
from gcnet.multiway.register import refine_and_solve
from gcnet.multiway.result import Edge
from gcnet.multiway.solve import trust_reason
from gcnet.transforms import euler_zyx, from_rotation_translation, invert, transformation_errors
from sequence_edges import jitter, truth

pytest.importorskip("gtsam")

N = 6


@pytest.fixture(scope="module")
def generated():
    """(the sequence, T_world_0 of its scan 0, its room's interior size (W, D, H)): the room is
    [0, W] x [0, D] x [0, H] in the world frame, z up, so its 180-degree symmetry is known."""
    import gcnet.data._room as rooms
    import gcnet.data.sequences as sequences

    seen = {}
    make_room, finish = rooms.make_room, sequences._finish

    def spy_room(rng):
        seen["room"] = make_room(rng)
        return seen["room"]

    def spy_finish(kind, seed, clouds, T_world, extra):
        seen["T_world_0"] = np.asarray(T_world[0], dtype=np.float64)
        return finish(kind, seed, clouds, T_world, extra)

    with pytest.MonkeyPatch.context() as patch:
        patch.setattr(rooms, "make_room", spy_room)
        patch.setattr(sequences, "_finish", spy_finish)
        sequence = indoor_sequence(4, scans=N)
    return sequence, seen["T_world_0"], np.asarray(seen["room"].size, dtype=np.float64)


@pytest.fixture(scope="module")
def sequence(generated):
    return generated[0]


@pytest.fixture(scope="module")
def turn(generated):
    """X (4, 4) in cloud 0's frame: the room turned 180 degrees about its vertical axis through
    its middle (walls onto walls, the furniture elsewhere): what a room's symmetry offers."""
    _, T_world_0, size = generated
    centre = np.array([size[0] / 2, size[1] / 2, 0.0])
    about = (from_rotation_translation(np.eye(3), centre)
             @ from_rotation_translation(euler_zyx(np.radians(180), 0.0, 0.0), (0.0, 0.0, 0.0))
             @ from_rotation_translation(np.eye(3), -centre))
    return invert(T_world_0) @ about @ T_world_0


@pytest.fixture(scope="module")
def clouds(sequence):
    return [c.astype(np.float64) for c in sequence.clouds]


def _jitter(rng, deg=0.3, m=0.005):  # tighter than the default: the trusted edges are near the truth
    return jitter(rng, deg, m)


def _edges(sequence, clouds, turn, rng, right=((0, 2),), turned=((0, 4), (0, 5))):
    """Trusted (i, i+1), (i, i+2) among clouds 1..5; cloud 0's trusted edges: ``right`` the truth
    jittered (score 0.95), ``turned`` the block placed at ``turn`` (T_0_j = X @ P_j: scores 1.0,
    0.99, ...), each with the information of its own inliers."""
    edges = [make_edge(i, j, truth(sequence, i, j) @ _jitter(rng), 0.9, True, None, 0.05, clouds, "gtsam")
             for d in (1, 2) for i in range(1, N - d) for j in [i + d]]
    for i, j in right:
        edges.append(make_edge(i, j, truth(sequence, i, j) @ _jitter(rng), 0.95, True, None, 0.05, clouds, "gtsam"))
    for k, (i, j) in enumerate(turned):
        edges.append(make_edge(i, j, turn @ sequence.poses[j] @ _jitter(rng), 1.0 - 0.01 * k, True, None, 0.05,
                               clouds, "gtsam"))
    return edges


def _trusted(e):
    return trust_reason(e, 0.5) is None


def _solve(clouds, edges, ordered=False):
    first = solve_multiway(N, edges, ordered=ordered)
    return first, refine_and_solve(clouds, edges, first, min_score=0.5, optimizer="gtsam", rotation_tolerance=5.0,
                                   translation_tolerance=None, timings={}, ordered=ordered)


def _errors(result, sequence):
    return [transformation_errors(result.poses[k], sequence.poses[k]) for k in range(1, N) if result.placed[k]]


def test_the_turned_edges_are_trusted_and_the_plain_solve_places_the_block_turned(sequence, clouds, turn):
    """The oracle can fail: every edge of the fixture is a constraint (the turned ones land walls
    on walls: enough inliers), and without the scene's judgement the two agreeing turned edges win."""
    edges = _edges(sequence, clouds, turn, np.random.default_rng(0))
    assert all(_trusted(e) for e in edges), [(e.i, e.j, trust_reason(e, 0.5)) for e in edges]
    first = solve_multiway(N, edges, ordered=False)
    assert first.placed.all()
    assert all(rre > 170 for rre, _ in _errors(first, sequence))
    assert [1, 2, 3, 4, 5] in [members for members, _ in blocks_to_judge(edges, first.placed, _trusted)]


def test_a_block_with_a_right_and_two_turned_edges_is_placed_right_or_not_at_all(sequence, clouds, turn):
    """The right edge is one edge's hypothesis against two agreeing turned ones: the block is never
    placed turned; here it is left unplaced, the turned edges taken out and the reason given."""
    edges = _edges(sequence, clouds, turn, np.random.default_rng(0))
    _, result = _solve(clouds, edges)
    errors = _errors(result, sequence)
    assert all(rre < 1.0 and rte < 0.05 for rre, rte in errors), errors  # never turned
    assert {(e.i, e.j) for e in result.edges if e.excluded} >= {(0, 4), (0, 5)}
    for e in result.edges:
        if e.excluded:
            assert e.status == "rejected" and e.reason == e.excluded
    if not result.placed.all():
        reasons = " ".join(result.unplaced.values())
        assert "judged on the whole scene, as the trusted edges at cloud 0 disagree" in reasons
        assert "rests on one edge's hypothesis" in reasons or "no placement clearly wins" in reasons


def test_a_block_on_one_turned_edge_into_cloud_0_is_not_placed_turned(sequence, clouds, turn):
    """Cloud 0's only trusted edge is the 180-degree turn, recording the truth (a little off) as its
    symmetric rival, as the verification does: nothing disagrees, but the whole block rests on
    that one edge, so it is judged on the scene. The right rival coincides better, but one edge's
    hypothesis does not move a block: it is left unplaced, with the reason, never turned."""
    rng = np.random.default_rng(1)
    edges = _edges(sequence, clouds, turn, rng, right=(), turned=((0, 4),))
    edges[-1].rivals = [truth(sequence, 0, 4) @ _jitter(rng, 1.0, 0.02)]
    first, result = _solve(clouds, edges)
    assert first.placed.all() and all(rre > 170 for rre, _ in _errors(first, sequence))
    assert result.placed.tolist() == [True] + [False] * (N - 1)
    reason = result.unplaced[4]
    assert "rests on one edge into cloud 0" in reason and "rests on one edge's hypothesis" in reason, reason
    assert edges[-1].excluded and edges[-1].status == "rejected"


def test_a_block_on_one_turned_edge_is_placed_where_two_edges_agree(sequence, clouds, turn):
    """The same turned edge, and a second, untrusted one whose symmetric rival is the truth: two
    independent edges agree on the right placement, which wins on the scene: placed right."""
    rng = np.random.default_rng(1)
    edges = _edges(sequence, clouds, turn, rng, right=(), turned=((0, 4),))
    edges[-1].rivals = [truth(sequence, 0, 4) @ _jitter(rng, 1.0, 0.02)]
    edges.append(make_edge(0, 1, turn @ sequence.poses[1], 0.3, False, "symmetric", 0.05, clouds, "gtsam",
                           rivals=[truth(sequence, 0, 1) @ _jitter(rng, 1.0, 0.02)]))
    first, result = _solve(clouds, edges)
    assert first.placed.all() and all(rre > 170 for rre, _ in _errors(first, sequence))
    errors = _errors(result, sequence)
    assert result.placed.all() and all(rre < 1.0 and rte < 0.05 for rre, rte in errors), errors
    (chosen,) = [e for e in result.edges if e.scene]
    assert "symmetric rival 1" in chosen.scene and "one edge into cloud 0" in chosen.scene
    assert chosen.status == "used" and transformation_errors(chosen.pose, truth(sequence, chosen.i, chosen.j))[0] < 1.0


def _loop_closure(sequence, clouds, rng, motion):
    """A trusted loop closure (1, 4) at the truth moved by ``motion`` (in cloud 4's frame), scoring 0.9."""
    return make_edge(1, 4, truth(sequence, 1, 4) @ motion @ _jitter(rng), 0.9, True, None, 0.05, clouds, "gtsam")


@pytest.mark.parametrize("motion", [
    from_rotation_translation(np.eye(3), (0.6, 0.0, 0.0)),  # slid 0.6 m, as along a street's facades
    from_rotation_translation(euler_zyx(np.radians(90), 0.0, 0.0), (0.0, 0.0, 0.0)),  # a turn
], ids=["slid", "turned"])
def test_a_switched_off_edge_has_its_blocks_judged_and_the_right_solve_is_kept(sequence, clouds, turn, motion):
    """Every other edge is right (cloud 0 holds by two): the solve switches the wrong loop closure
    off and places every cloud right. Slid or turned, the edge's blocks are judged on the scene,
    which keeps the solve's placement (the judgement must not unplace a right block)."""
    rng = np.random.default_rng(2)
    edges = _edges(sequence, clouds, turn, rng, right=((0, 1), (0, 2)), turned=())
    edges.append(_loop_closure(sequence, clouds, rng, motion))
    assert _trusted(edges[-1]), trust_reason(edges[-1], 0.5)
    first, result = _solve(clouds, edges)
    assert edges[-1].status == "rejected" and "disagrees" in edges[-1].reason
    blocks = blocks_to_judge(edges, first.placed, _trusted)
    assert blocks and all("(1, 4) was switched off" in why for _, why in blocks), blocks
    assert not any(e.excluded for e in result.edges)
    errors = _errors(result, sequence)
    assert result.placed.all() and all(rre < 1.0 and rte < 0.05 for rre, rte in errors), errors


def _graph_edge(i, j, status="used"):
    return Edge(i, j, np.eye(4), 0.9, True, information=np.eye(6), status=status, reason=f"({i}, {j}) off")


def test_a_block_hanging_on_a_bridge_is_judged_when_a_switched_off_edge_crosses_its_cut():
    """Graph logic, no geometry: clouds 0-1-2-3-4-5 joined by used edges in a line, cloud 0
    also to cloud 2 (so that 2-3, 3-4 and 4-5 are the bridges), and the trusted (2, 5) switched
    off. Its ends' rule judges cloud 5 and, around cloud 2, clouds 2-5; the clouds beyond each
    bridge that (2, 5) crosses, (2, 3) and (3, 4), are judged too: 3-5 and 4-5, whose placement
    rests on that bridge alone against (2, 5)'s word (round 5's fresh room 30203: scans 8-11 on
    one turned edge)."""
    edges = [_graph_edge(i, i + 1) for i in range(5)] + [_graph_edge(0, 2), _graph_edge(2, 5, "rejected")]
    blocks = blocks_to_judge(edges, np.ones(6, dtype=bool), lambda e: True)
    assert {tuple(members) for members, _ in blocks} == {(5,), (2, 3, 4, 5), (3, 4, 5), (4, 5)}
    for members, why in blocks:
        if tuple(members) in {(3, 4, 5), (4, 5)}:
            assert f"rests on ({members[0] - 1}, {members[0]}) alone" in why and "(2, 5)" in why, why


def test_the_sensors_path_outvotes_two_agreeing_turned_edges(sequence, clouds, turn):
    """The first tests' edges, the clouds in acquisition order: the starts that follow the two
    turned edges place the block with a jump at (0, 1) (a step turned 180 degrees where the camera
    turns about 30 between scans), and the consensus takes the start that keeps the path whole:
    every cloud right, the turned edges switched off."""
    edges = _edges(sequence, clouds, turn, np.random.default_rng(0))
    plain = solve_multiway(N, copy.deepcopy(edges), ordered=False)
    assert path_jumps(plain.poses, plain.tolerance[1]) == [(0, 1)]  # the control: turned, the path jumps
    first, result = _solve(clouds, edges, ordered=True)
    for solved in (first, result):
        errors = _errors(solved, sequence)
        assert solved.placed.all() and all(rre < 1.0 and rte < 0.05 for rre, rte in errors), errors
    assert {(e.i, e.j) for e in result.edges if e.status == "rejected"} >= {(0, 4), (0, 5)}


def test_the_sensors_path_is_the_second_witness_of_a_rival_against_one_turned_edge(sequence, clouds, turn):
    """Cloud 0's only trusted edge is the turned (0, 4) recording the truth as its symmetric rival;
    an untrusted (0, 1) is slid 3 m (its hypothesis lands elsewhere: it confirms nothing, but its
    pair overlaps at the right placement). The rival is still one edge's hypothesis; in acquisition
    order it alone keeps the sensor's path whole (the turned placement jumps at (0, 1), the slid one
    too), so the path is its second witness: placed right, and the edge says why. Without the path
    (``ordered=False``) the block stays unplaced."""
    slid = from_rotation_translation(np.eye(3), (3.0, 0.0, 0.0))
    for ordered in (False, True):
        rng = np.random.default_rng(1)
        edges = _edges(sequence, clouds, turn, rng, right=(), turned=((0, 4),))
        edges[-1].rivals = [truth(sequence, 0, 4) @ _jitter(rng, 1.0, 0.02)]
        edges.append(make_edge(0, 1, truth(sequence, 0, 1) @ slid, 0.3, False, "low score", 0.05, clouds, "gtsam"))
        first, result = _solve(clouds, edges, ordered=ordered)
        assert first.placed.all() and all(rre > 170 for rre, _ in _errors(first, sequence))  # nothing else to start
        errors = _errors(result, sequence)
        assert all(rre < 1.0 and rte < 0.05 for rre, rte in errors), errors  # never turned
        assert result.placed.all() == ordered
    (chosen,) = [e for e in result.edges if e.scene]
    assert "edge (0, 4)'s symmetric rival 1" in chosen.scene or "its symmetric rival 1" in chosen.scene, chosen.scene
    assert "it alone keeps the sensor path whole" in chosen.scene


def test_a_chosen_placement_no_pair_can_carry_leaves_the_block_unplaced(sequence, clouds, turn):
    """Cloud 0's only edge is a turned (0, 4) whose rival is the truth: in acquisition order the
    rival wins on the scene and the path, but at the right placement clouds 0 and 4 hardly
    overlap, so no pair carries it into the graph: the block is not placed (never left turned)."""
    rng = np.random.default_rng(1)
    edges = _edges(sequence, clouds, turn, rng, right=(), turned=((0, 4),))
    edges[-1].rivals = [truth(sequence, 0, 4) @ _jitter(rng, 1.0, 0.02)]
    _, result = _solve(clouds, edges, ordered=True)
    assert result.placed.tolist() == [True] + [False] * (N - 1)
    assert "no pair between the block and the rest overlaps enough there to carry it" in result.unplaced[4]


def test_a_block_placed_turned_by_agreeing_edges_alone_breaks_the_path_and_is_not_placed(sequence, clouds, turn):
    """Cloud 0's only edges are the two agreeing turned ones, no rival recorded: nothing disagrees,
    so on the scene alone the block stays turned (the control). In acquisition order the turned
    block jumps at (0, 1); judged as a run of the path, no placement keeps the path whole, and the
    solve's own is not kept for being the scene's best: the block is not placed, with the reason."""
    edges = _edges(sequence, clouds, turn, np.random.default_rng(3), right=())
    _, plain = _solve(clouds, copy.deepcopy(edges), ordered=False)
    assert plain.placed.all() and all(rre > 170 for rre, _ in _errors(plain, sequence))
    _, result = _solve(clouds, edges, ordered=True)
    assert result.placed.tolist() == [True] + [False] * (N - 1)
    reason = result.unplaced[4]
    assert "the sensor's path jumps" in reason and "breaks the sensor's path" in reason, reason
