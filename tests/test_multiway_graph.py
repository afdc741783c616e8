"""The graph walk the multiway solve and its judgement share (gcnet.multiway.solve.connected).

Oracle: scipy's connected components of the same graph with the avoided cloud's links removed.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy.sparse import coo_matrix
from scipy.sparse.csgraph import connected_components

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
