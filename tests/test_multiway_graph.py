"""The multiway graph's own logic: the walk the solve and its judgement share
(gcnet.multiway.solve.connected) and the blocks the judgement picks (gcnet.multiway.ambiguity).

Oracles: scipy's connected components of the same graph with the avoided cloud's links removed;
planted partitions (two cliques joined by a few edges).
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

from gcnet.multiway.ambiguity import blocks_to_judge, sparsest_cut_side
from gcnet.multiway.result import Edge
from gcnet.multiway.solve import connected

N = 8
pairs_strategy = st.lists(st.tuples(st.integers(0, N - 1), st.integers(0, N - 1)).filter(lambda p: p[0] != p[1]),
                          max_size=14)


def _oracle(pairs, start, avoid):
    kept = [(i, j) for i, j in pairs if avoid not in (i, j)]
    rows = [i for i, _ in kept] + [j for _, j in kept]
    cols = [j for _, j in kept] + [i for i, _ in kept]
    graph = coo_matrix((np.ones(len(rows)), (rows, cols)), shape=(N, N))
    _, labels = connected_components(graph, directed=False)
    return {k for k in range(N) if labels[k] == labels[start]}


@given(pairs=pairs_strategy, start=st.integers(0, N - 1), avoid=st.one_of(st.none(), st.integers(0, N - 1)))
@settings(max_examples=80, deadline=None)
def test_connected_matches_the_components_of_the_graph(pairs, start, avoid):
    if avoid == start:
        avoid = None  # the start is always reached
    assert connected(pairs, start, avoid=avoid) == _oracle(pairs, start, avoid)


def test_connected_takes_edges_as_well_as_pairs():
    nan = np.full((4, 4), np.nan)
    edges = [Edge(i=i, j=j, pose=nan, score=1.0, converged=True) for i, j in ((0, 1), (1, 2), (3, 4))]
    assert connected(edges) == {0, 1, 2}
    assert connected(edges, 0, avoid=1) == {0}
    assert connected(edges, 4) == {3, 4}


def test_connected_never_enters_the_avoided_cloud():
    # a ring 0-1-2-3-0: avoiding 1 still reaches 2 the other way round, avoiding 1 and cutting 3-0 does not
    ring = [(0, 1), (1, 2), (2, 3), (3, 0)]
    assert connected(ring, 0, avoid=1) == {0, 2, 3}
    assert connected(ring[:3], 0, avoid=1) == {0}


@pytest.mark.parametrize("start", [0, 5])
def test_a_cloud_without_links_reaches_only_itself(start):
    assert connected([], start) == {start}


def _clique(members):
    return [(a, b) for k, a in enumerate(members) for b in members[k + 1:]]


@given(left=st.integers(3, 7), right=st.integers(3, 7), links=st.integers(1, 3), seed=st.integers(0, 2**16))
@settings(max_examples=60, deadline=None)
def test_the_sparsest_cut_between_two_planted_clusters_is_the_gap(left, right, links, seed):
    # Oracle: the planted partition. Two cliques joined by at most three edges: any other cut
    # through a clique of three or more cuts at least two of its edges per cloud it takes.
    rng = np.random.default_rng(seed)
    a, b = list(range(left)), list(range(left, left + right))
    gap = {(int(rng.choice(a)), int(rng.choice(b))) for _ in range(links)}
    pairs = _clique(a) + _clique(b) + sorted(gap)
    i, j = next(iter(gap))
    side = sparsest_cut_side(pairs, list(range(left + right)), i, j)
    assert side in (set(a), set(b))


def test_a_cut_that_does_not_separate_the_two_ends_is_never_chosen():
    # clouds 0-2 and 3-5 are two triangles joined by (2, 3); the cut between 4 and 5 must go
    # through the second triangle, however much sparser the gap is
    pairs = _clique([0, 1, 2]) + _clique([3, 4, 5]) + [(2, 3)]
    side = sparsest_cut_side(pairs, list(range(6)), 4, 5)
    assert (4 in side) != (5 in side)
    assert sparsest_cut_side(pairs, [0], 0, 1) == set()
    assert sparsest_cut_side(pairs, list(range(6)), 0, 9) == set()


def _edge(i, j, status="used"):
    return Edge(i=i, j=j, pose=np.eye(4), score=0.9, converged=True, information=np.eye(6), status=status,
                reason=f"({i}, {j}) off")


def test_a_block_held_by_three_agreeing_edges_is_judged_whole():
    """Round 9's fresh room 30607 as a graph: scans 0-2 with 9-11 and scans 4-8 are each held
    together by many used edges, and to each other by three, (1, 4), (2, 5), (2, 6), which
    agree on a wrong turn; (2, 4), across the same gap, was switched off. None of the three is a
    bridge and the ends' rule sees scan 2 and scan 4 alone, so the block 4-8 is judged whole
    only through the sparsest cut."""
    inside = [(0, 1), (0, 2), (1, 2), (0, 9), (0, 10), (0, 11), (1, 11), (9, 10), (9, 11), (10, 11),
              (4, 5), (5, 6), (5, 7), (6, 7), (6, 8), (7, 8)]
    edges = [_edge(i, j) for i, j in inside + [(1, 4), (2, 5), (2, 6)]] + [_edge(2, 4, "rejected")]
    placed = np.array([k != 3 for k in range(12)])
    blocks = {tuple(members): why for members, why in blocks_to_judge(edges, placed, lambda e: True)}
    assert (4, 5, 6, 7, 8) in blocks and "sparsest cut" in blocks[4, 5, 6, 7, 8]
    # the ends' blocks are still judged, each for its own reason
    assert (2,) in blocks and (4,) in blocks
