"""Multiway registration: many clouds into one frame through a pose graph (issue 29).

* :func:`register_multiway` (also ``gcnet.register_multiway``): clouds -> pairs registered on the
  batch engine -> edges with scores and information matrices -> pose graph (GTSAM or Open3D)
  -> :class:`MultiwayResult`;
* :func:`solve_multiway`: the same from edges already registered (:class:`Edge`);
* modules: edges.py (which pairs; an edge from a pairwise result), information.py (an edge's
  information matrix), pose_graph.py (the optimisers behind one interface), solve.py (trust,
  connect, optimise, switch off), candidates.py (untrusted edges into unplaced clouds that the graph
  confirms), refine.py (the graph-seeded refinement), result.py (Edge, MultiwayResult), register.py
  (the front door).
"""

from __future__ import annotations

from .register import register_multiway
from .result import Edge, MultiwayResult
from .solve import solve_multiway

__all__ = ["register_multiway", "solve_multiway", "Edge", "MultiwayResult"]
