"""From registered edges to placed clouds: trust, connect, optimise, switch off what disagrees.

:func:`solve_multiway` is the lower level of :func:`gcnet.register_multiway`: it takes the
edges already registered (so a test, or a resumed run, can hand it any edges, a wrong one
included) and

1. trusts an edge as a constraint only if it converged, its score is at least ``min_score``
   and it has an information matrix;
2. places the clouds that trusted edges connect to cloud 0 (the others are reported not
   placed, their pose NaN: never guessed);
3. starts from poses chained along a spanning tree (:func:`chain_poses`) and optimises the graph
   (:mod:`.pose_graph`: GTSAM with a Cauchy kernel, or Open3D's line process);
4. computes each trusted edge's residual (the rotation and translation between its pose and
   the optimised ``inv(P_i) @ P_j``); while the worst exceeds the tolerance, that edge is
   switched off (it disagrees with the rest) and the graph re-optimised from step 2;
5. a loop closure (3 or more apart in the sequence) that is the only path between clouds and
   cloud 0 cannot be checked so; it stays a constraint only if its score is at least
   ``BRIDGE_MIN_SCORE`` (0.8), else it is switched off and its clouds are not placed.

Steps 2-5 run from two starts (the chain along the sequence, the chain by score), then from a
start around each of the (at most ``MAX_CHALLENGERS``) best-scoring trusted loop closures
(``|i - j| >= LOOP_MIN_GAP``), whose rivals are switched off first; the result is the one that
places more clouds, then (clouds in acquisition order) has the fewest jumps in the sensor's path
(:mod:`.continuity`: round 7's fresh street 30453, where a consensus slid scans 3-11 along the
facades, and design room 30102, where a wrong loop closure's start placed every scan with a
jump), then keeps more score in agreeing edges: a consensus of the starts, so that neither a
wrong edge in one chain, a broken sequence, nor a symmetric family of loop closures reached
first decides alone.
"""

from __future__ import annotations

import heapq
import time

import numpy as np

from ..transforms import invert, relative_rotation_error, relative_translation_error
from .continuity import path_jumps
from .edges import INLIER_VOXELS, LOOP_MIN_GAP
from .pose_graph import optimize
from .result import Edge, MultiwayResult

__all__ = ["solve_multiway", "chain_poses", "edge_residual", "trust_reason", "connected", "DEFAULT_ROTATION_TOLERANCE"]

DEFAULT_ROTATION_TOLERANCE = 5.0  # degrees
TRANSLATION_TOLERANCE_VOXELS = 4.0  # an edge's translation residual beyond this many voxels disagrees
# A loop closure that is a cloud's only path to cloud 0 has no residual to check it, and loop
# closures are where look-alike places give wrong poses: such an edge needs this score. (On a
# synthetic room a 0.50 loop closure, turned by 90 degrees, was the last scan's only edge.)
BRIDGE_MIN_SCORE = 0.8


def check_pairs(n: int, pairs) -> list[tuple[int, int]]:
    """The (i, j) index pairs as ints, each 0 <= i, j < n, i != j, no pair twice (either order);
    else a ValueError naming ``edges``."""
    out, seen = [], set()
    for k, pair in enumerate(pairs):
        try:
            i, j = pair
            if isinstance(i, bool) or isinstance(j, bool) or int(i) != i or int(j) != j:
                raise TypeError
            i, j = int(i), int(j)
        except (TypeError, ValueError):
            raise ValueError(f"edges[{k}] must be a pair of cloud indices (i, j), got {pair!r}") from None
        if not (0 <= i < n and 0 <= j < n):
            raise ValueError(f"edges[{k}] = ({i}, {j}): indices must be in [0, {n - 1}] for {n} clouds")
        if i == j:
            raise ValueError(f"edges[{k}] = ({i}, {j}) is a self edge: a cloud is not registered to itself")
        key = (min(i, j), max(i, j))
        if key in seen:
            raise ValueError(f"edges[{k}] = ({i}, {j}) joins clouds already joined by an earlier edge")
        seen.add(key)
        out.append((i, j))
    return out


def edge_residual(edge: Edge, poses: np.ndarray) -> tuple[float, float]:
    """(rotation degrees, translation) between the edge's ``T_i_j`` and ``inv(P_i) @ P_j``."""
    predicted = invert(poses[edge.i]) @ poses[edge.j]
    return (float(relative_rotation_error(edge.pose[:3, :3], predicted[:3, :3])),
            float(relative_translation_error(edge.pose[:3, 3], predicted[:3, 3])))


CHAIN_ORDERS = ("sequence", "score")
PRESCREEN = 3.0  # a challenger's start first drops the edges this many tolerances off its chain
MAX_CHALLENGERS = 4  # the best-scoring loop closures that get a start of their own


def chain_poses(n: int, edges, order: str = "sequence", first: Edge | None = None) -> np.ndarray:
    """Poses ``T_0_i`` chained from cloud 0 along a spanning tree of ``edges`` (Prim's
    algorithm); (n, 4, 4) float64, NaN for clouds the edges do not reach. ``order`` "sequence"
    takes the nearest neighbours in the sequence first (smallest ``|i - j|``), then the highest
    score; "score" the highest score in steps of 0.1 first, then the nearest neighbours, then
    the score. The start decides which minimum the optimiser finds, and each order has a case
    the other loses (a wrong high-scoring loop closure; a broken chain bridged by a wrong close
    loop closure when right far ones score higher), so :func:`solve_multiway` tries both.
    ``first``: an edge of ``edges`` taken before any other as soon as it touches the tree (a
    start built around one loop closure)."""
    def key(e: Edge) -> tuple:
        gap = abs(e.i - e.j)
        forced = 0 if e is first else 1
        return (forced, gap, -e.score) if order == "sequence" else (forced, -round(e.score, 1), gap, -e.score)

    by_node: dict[int, list[Edge]] = {}
    for e in edges:
        by_node.setdefault(e.i, []).append(e)
        by_node.setdefault(e.j, []).append(e)
    poses = np.full((n, 4, 4), np.nan)
    poses[0] = np.eye(4)
    reached, heap, counter = {0}, [], 0

    def push(node: int) -> None:
        nonlocal counter
        for e in by_node.get(node, []):
            other = e.j if e.i == node else e.i
            if other not in reached:
                heapq.heappush(heap, (*key(e), counter, node, e))
                counter += 1

    push(0)
    while heap:
        *_, node, e = heapq.heappop(heap)
        other = e.j if e.i == node else e.i
        if other in reached:
            continue
        # P_j = P_i @ T_i_j, and P_i = P_j @ inv(T_i_j)
        poses[other] = poses[node] @ (e.pose if node == e.i else invert(e.pose))
        reached.add(other)
        push(other)
    return poses


def connected(links, start: int = 0, avoid: int | None = None) -> set:
    """The clouds the links join to ``start``, ``start`` included, never entering ``avoid``.
    ``links``: edges (anything with ``i`` and ``j``) or ``(i, j)`` pairs."""
    pairs = [(link.i, link.j) if hasattr(link, "i") else tuple(link) for link in links]
    reached, frontier = {start}, [start]
    while frontier:
        node = frontier.pop()
        for i, j in pairs:
            for a, b in ((i, j), (j, i)):
                if a == node and b not in reached and b != avoid:
                    reached.add(b)
                    frontier.append(b)
    return reached


def _weak_bridges(edges) -> Edge | None:
    """The lowest-scoring loop closure (``|i - j| >= LOOP_MIN_GAP``) scoring below
    ``BRIDGE_MIN_SCORE``, or confirmed candidate (:mod:`.candidates`: confirmed by another edge,
    so alone it is not), without which some cloud loses its path to cloud 0, or None."""
    reached = connected(edges)
    # an edge the whole scene chose (.ambiguity) was checked against every placed cloud: no weak bridge
    weak = [e for e in edges if not e.scene and (e.candidate or (abs(e.i - e.j) >= LOOP_MIN_GAP and e.score < BRIDGE_MIN_SCORE))
            and connected([f for f in edges if f is not e]) != reached]
    return min(weak, key=lambda e: e.score, default=None)


def trust_reason(edge: Edge, min_score: float) -> str | None:
    """Why an edge is no constraint, or None. A graph-seeded edge has no verification score: it
    was taken for agreeing with the graph (:func:`gcnet.multiway.refine.graph_edges`)."""
    if edge.graph or edge.candidate or edge.scene:  # confirmed (.candidates) or chosen (.ambiguity): pose settled
        return None if edge.information is not None else "no information matrix"
    if edge.excluded:  # the whole scene's judgement of its block (.ambiguity)
        return edge.excluded
    if not edge.converged:
        return f"registration did not converge ({edge.registration_reason or 'no reason given'})"
    if not np.isfinite(edge.pose).all():
        return "no pose"
    if edge.score < min_score:
        return f"score {edge.score:.3f} below min_score {min_score:g}"
    if edge.information is None:
        return edge.registration_reason or "no information matrix"
    return None


def _switch_off(n, edges, order, optimizer, rotation_tolerance, translation_tolerance, distance, first=None):
    """Steps 2-5 of the module from the edges' current status, starting from ``order``'s chain
    (``first`` in it first while it is used); the edges' status / reason / residuals are
    updated; returns (poses, placed). With ``first``, the edges that disagree grossly
    (``PRESCREEN`` x the tolerance) with the chain around it are switched off before the first
    optimisation: the start is a hypothesis, and its rivals would otherwise bend it."""
    if first is not None:
        initial = chain_poses(n, [e for e in edges if e.status == "used"], order, first)
        placed = np.isfinite(initial).all(axis=(1, 2))
        for e in edges:
            if e.status == "used" and e is not first and placed[e.i] and placed[e.j]:
                rotation, translation = edge_residual(e, initial)
                if max(rotation / rotation_tolerance, translation / translation_tolerance) > PRESCREEN:
                    e.status = "rejected"
                    e.reason = (f"disagrees with the start around loop closure ({first.i}, {first.j}): residual "
                                f"{rotation:.2f} deg, {translation:.3g}")
    while True:
        used = [e for e in edges if e.status == "used"]
        initial = chain_poses(n, used, order, first if any(e is first for e in used) else None)
        placed = np.isfinite(initial).all(axis=(1, 2))
        inside = [e for e in used if placed[e.i] and placed[e.j]]
        poses = optimize(n, initial, [(e.i, e.j, e.pose, e.information, e.loop) for e in inside], optimizer,
                         nodes=np.flatnonzero(placed).tolist(), distance=distance)
        worst, worst_excess = None, 1.0
        for e in inside:
            e.residual_rotation, e.residual_translation = edge_residual(e, poses)
            excess = max(e.residual_rotation / rotation_tolerance, e.residual_translation / translation_tolerance)
            if excess > worst_excess:
                worst, worst_excess = e, excess
        if worst is not None:
            worst.status = "rejected"
            worst.reason = (f"disagrees with the other edges after optimisation: residual "
                            f"{worst.residual_rotation:.2f} deg, {worst.residual_translation:.3g} (tolerance "
                            f"{rotation_tolerance:g} deg, {translation_tolerance:.3g})")
            continue
        weak = _weak_bridges(inside)
        if weak is None:
            return poses, placed
        weak.status = "rejected"
        weak.reason = ("a confirmed candidate left as the only path between cloud 0 and the clouds beyond it (the "
                       "edge that confirmed it was switched off): one unconfirmed edge places nothing"
                       if weak.candidate else
                       f"an unconfirmed loop closure: the only path between cloud 0 and the clouds beyond it, so "
                       f"no residual can check it, and its score {weak.score:.3f} is below {BRIDGE_MIN_SCORE:g}")


def solve_multiway(n: int, edges, *, min_score: float = 0.5, optimizer: str = "gtsam",
                   rotation_tolerance: float = DEFAULT_ROTATION_TOLERANCE,
                   translation_tolerance: float | None = None, timings: dict | None = None,
                   ordered: bool = True) -> MultiwayResult:
    """Place ``n`` clouds from registered edges (see the module).

    Args:
        n: number of clouds, >= 2.
        edges: :class:`~gcnet.multiway.result.Edge` objects (``pose`` = ``T_i_j``, cloud j's points
            into cloud i's frame; ``information`` (6, 6) in the optimiser's frame, or None). They
            are updated in place (status, reason, residuals) and returned in the result.
        min_score: edges scoring below it are not constraints.
        optimizer: "gtsam" or "open3d" (:mod:`gcnet.multiway.pose_graph`).
        rotation_tolerance: degrees; translation_tolerance: the clouds' unit (None: 4 voxels of
            the edges' median ``voxel_size``). An edge whose residual after optimisation
            exceeds either is switched off.
        timings: seconds already spent (pairwise, ...); "optimisation" and "total" are added.
        ordered: the clouds are in acquisition order along one sensor path: of the starts'
            results that place as many clouds, the one whose path has the fewest jumps wins
            (:mod:`.continuity`). False: the order means nothing.

    Returns:
        :class:`~gcnet.multiway.result.MultiwayResult`.
    """
    if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 2:
        raise ValueError(f"n must be an integer >= 2 (clouds), got {n!r}")
    edges = list(edges)
    # a graph-seeded edge may join clouds whose registered edge was rejected: each kind once a pair
    check_pairs(n, [(e.i, e.j) for e in edges if not e.graph])
    check_pairs(n, [(e.i, e.j) for e in edges if e.graph])
    if translation_tolerance is None:
        voxels = [e.voxel_size for e in edges if e.voxel_size]
        if not voxels:
            raise ValueError("translation_tolerance is needed: no edge says its voxel_size")
        translation_tolerance = TRANSLATION_TOLERANCE_VOXELS * float(np.median(voxels))
    started = time.perf_counter()
    trusted = {}
    for e in edges:
        why = trust_reason(e, min_score)
        trusted[id(e)] = ("used", None) if why is None else ("rejected", why)
    distance = translation_tolerance / TRANSLATION_TOLERANCE_VOXELS * INLIER_VOXELS
    attempts = []

    def attempt(order: str, first: Edge | None = None) -> None:
        for e in edges:
            e.status, e.reason = trusted[id(e)]
            e.residual_rotation = e.residual_translation = float("nan")
        poses, placed = _switch_off(n, edges, order, optimizer, rotation_tolerance, translation_tolerance, distance,
                                    first)
        # the consensus: most clouds placed, then the fewest jumps in the sensor's path, then the
        # most score agreeing with the poses
        jumps = len(path_jumps(poses, translation_tolerance)) if ordered else 0
        support = (int(placed.sum()), -jumps, sum(e.score for e in edges if e.status == "used"))
        attempts.append((support, order, poses, placed, [(e.status, e.reason, e.residual_rotation,
                                                          e.residual_translation) for e in edges]))

    for order in CHAIN_ORDERS:
        attempt(order)
    # A scene's symmetry can give two consistent families of loop closures (a room turned by 90
    # degrees); whichever the chains reach first wins the switching. So each of the
    # best-scoring trusted loop closures also gets a start of its own, the neighbours chained
    # from it first (on a synthetic room two wrong 0.97-0.99 closures beat three right 0.92-1.0
    # ones from both chains).
    challengers = sorted((e for e in edges if trusted[id(e)][0] == "used" and abs(e.i - e.j) >= LOOP_MIN_GAP),
                         key=lambda e: -e.score)[:MAX_CHALLENGERS]
    for e in challengers:
        attempt("sequence", e)
    _, order, poses, placed, states = max(attempts, key=lambda a: a[0])
    for e, state in zip(edges, states):
        e.status, e.reason, e.residual_rotation, e.residual_translation = state
    for e in edges:
        if e.status == "rejected" and placed[e.i] and placed[e.j] and np.isfinite(e.pose).all():
            e.residual_rotation, e.residual_translation = edge_residual(e, poses)
    unplaced = {}
    for k in np.flatnonzero(~placed).tolist():
        own = [e for e in edges if k in (e.i, e.j)]
        # a trusted edge here joins it only to other clouds not placed (it has no reason of its own)
        why = "; ".join(f"({e.i}, {e.j}): {e.reason or 'trusted, but to a cloud not placed either'}"
                        for e in own) or "no edge"
        unplaced[k] = f"no trusted edges connect it to cloud 0 (its edges: {why})"
    timings = dict(timings or {})
    timings["optimisation"] = time.perf_counter() - started
    timings["total"] = sum(v for key, v in timings.items() if key != "total")
    return MultiwayResult(poses=poses, placed=placed, edges=edges, unplaced=unplaced, timings=timings,
                          optimizer=optimizer, min_score=float(min_score),
                          tolerance=(float(rotation_tolerance), float(translation_tolerance)))
