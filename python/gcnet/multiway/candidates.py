"""Candidate edges: what one pair cannot decide, the graph can (issue 29, round 3).

A pairwise verification that finds a symmetric rival fitting as well as the pose (a room turned
by 180 degrees), or a score just under ``min_score``, rightly refuses to trust the pair alone.
In a pose graph that edge is a *candidate*: its pose and its symmetric rivals (the turns the
verification judged, ``Edge.rivals``) are hypotheses, and the graph can confirm one of them.

:func:`confirm_candidates` works on the clouds a solve left unplaced:

1. the unplaced clouds fall into components joined by trusted edges (each component chained
   from its lowest index, its *anchor*: the trusted edges fix it internally, only its place in
   cloud 0's frame is missing);
2. every edge with a pose between a placed cloud and the component is a candidate (an untrusted
   one, or a trusted one the solve switched off); each of its hypotheses (the pose, each rival)
   is settled on its pair by gcnet's point-to-plane ICP (at ``SETTLE_VOXELS`` working voxels,
   then at the clouds' own spacing, as :mod:`.refine` does), says where the component's anchor
   lies, and that placement is settled again with the whole component on all the placed clouds
   at once (:class:`Scene`: from ``SCENE_SETTLE_VOXELS`` working voxels down to the spacing),
   which also measures how well it *coincides* with them (the share of points within the fine
   distance, taken on whichever side is the one that must lie on the other's surfaces);
3. the settled placements are grouped by agreement within the residual tolerance (distinct
   placements, best *support* first: the coincidence less what the free space says against it,
   :meth:`.placement.Scene.rank`). The best is *confirmed* only where the hypotheses of two
   or more independent candidate edges (different pairs) agree on it: the two edges and the
   trusted paths on both sides close a cycle. One edge alone never places anything, however well
   it coincides;
4. a symmetric scene, or a street's repeating facades, can make several edges agree on a wrong
   placement (on design street 29800 three edges agreed on one slid 11 m along the street). So the
   confirmed best must also have ``DECISIVE_MARGIN`` times the support of every other distinct
   placement, confirmed or not: the whole scene breaks a symmetry one pair's overlap cannot (on
   design room 29702 the right placement coincided 0.50, the next distinct one 0.35). For clouds
   in acquisition order the placements that keep the sensor's path whole rank first, and the
   confirmed one must keep it whole (:mod:`.continuity`: no jump where the component meets its
   placed sequence neighbours). Else the component stays unplaced and the note says why.

The confirmed edges take their settled hypothesis as ``pose`` (the registration's in
``pairwise_pose``), an information matrix from its inliers weighted by its own score as every
edge's is (a wall-only overlap's point-to-point information overstates how sure it is: weighted
0.5 instead, design room 29702's loop closure (0, 11), 1 degree off, bent the trajectory from 0.027
to 0.050 m ATE), and ``candidate`` says why; the caller solves the graph again,
where the robust kernel and the residual switching still check them, and a confirmed candidate
left as a cloud's only path to cloud 0 is switched off (:mod:`.solve`).

Frames: clouds (N_k, 3) float arrays in their own frames; ``Edge.pose`` ``T_i_j``; ``poses``
(n, 4, 4) float64 ``T_0_k`` with NaN rows for clouds not placed.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from ..transforms import invert
from .information import MIN_INLIERS
from .placement import (DECISIVE_MARGIN, SETTLE_VOXELS, Scene, clusters, from_placement, is_placed, support_text,
                        wins, working_voxel_size)
from .refine import FineClouds, adopt_pose, fine_icp
from .result import Edge
from .solve import connected, solve_multiway

__all__ = ["confirm_candidates", "trusted_components"]

# A settled hypothesis needs this share of its source within the fine distance: a rival that
# lands on nothing is no hypothesis.
MIN_SETTLED_FITNESS = 0.1


def trusted_components(n: int, edges, poses, trusted, *, optimizer: str = "gtsam",
                       tolerance: tuple[float, float] | None = None) -> list[tuple[list[int], dict]]:
    """The unplaced clouds as components of trusted edges that agree: [(members ascending,
    {member: T_anchor_member})], the anchor the lowest member; ``trusted(edge)`` says whether an
    edge joins them.

    Each component is placed in its anchor's frame by the solve that places the clouds in cloud
    0's (:func:`.solve.solve_multiway`: disagreeing edges switched off; ``optimizer``,
    ``tolerance`` (degrees, distance) its own, None its defaults). A breadth-first chain took
    whichever edge it met first: on round 6's fresh room 30303 that was (3, 5), a trusted
    180-degree turn, before the right (4, 5), folding scans 5-11 of the component, so that no
    placement of it could be right. A cloud the solve does not reach starts the next component."""
    inner = [e for e in edges if trusted(e) and not is_placed(poses, e.i) and not is_placed(poses, e.j)]
    remaining, out = [k for k in range(n) if not is_placed(poses, k)], []
    while remaining:
        left = set(remaining)
        among = [e for e in inner if e.i in left and e.j in left]
        members = sorted(connected(among, remaining[0]))
        chained = _solve_inside(members, [e for e in among if e.i in members and e.j in members], optimizer,
                                tolerance)
        out.append((sorted(chained), chained))
        remaining = [k for k in remaining if k not in chained]
    return out


def _solve_inside(members: list[int], edges, optimizer: str, tolerance) -> dict:
    """{member: T_anchor_member} of the members the solve of their edges (copies, renumbered in
    ascending order so that each keeps i < j) places in the anchor's (the first member's) frame."""
    if len(members) == 1:
        return {members[0]: np.eye(4)}
    index = {m: k for k, m in enumerate(members)}
    copies = [replace(e, i=index[e.i], j=index[e.j], status="used", reason=None) for e in edges]
    limits = {} if tolerance is None else {"rotation_tolerance": tolerance[0], "translation_tolerance": tolerance[1]}
    inside = solve_multiway(len(members), copies, min_score=-np.inf, optimizer=optimizer, **limits)
    return {m: inside.poses[index[m]] for m in members if inside.placed[index[m]]}


def _settle(fine: FineClouds, working_voxel: float, i: int, j: int, T: np.ndarray):
    """T_i_j settled from ``T`` (two ICP steps, see the module): (T, fitness) or None."""
    for distance in (SETTLE_VOXELS * working_voxel, None):  # None: the fine distance
        icp = fine_icp(fine, i, j, T, distance)
        if not icp.converged:
            return None
        T = icp.transformation
    return (T, float(icp.fitness)) if icp.fitness >= MIN_SETTLED_FITNESS else None


def _hypotheses(fine, working_voxel, e: Edge, poses, chained, scene: Scene, members):
    """[(edge, hypothesis index (0: its pose), T_0_anchor, coincidence)] of a candidate edge: each
    hypothesis settled on its pair, then the component on the whole scene."""
    out = []
    for h, T in enumerate([e.pose, *e.rivals]):
        settled = _settle(fine, working_voxel, e.i, e.j, np.asarray(T, dtype=np.float64))
        if settled is None:
            continue
        # P_c from the placed side: P_j = P_i @ T_i_j, or P_i = P_j @ inv(T_i_j)
        inside, P = (e.j, poses[e.i] @ settled[0]) if is_placed(poses, e.i) else (e.i, poses[e.j] @ invert(settled[0]))
        placement = scene.settle(members, chained, P @ invert(chained[inside]))
        if placement is not None:
            out.append((e, h, *placement))
    return out


def confirm_candidates(clouds, edges, poses, *, fine: FineClouds, trusted, optimizer: str,
                       tolerance: tuple[float, float], ordered: bool = True) -> tuple[list[Edge], dict]:
    """Confirm candidate edges into the unplaced components (see the module; ``ordered``: the
    clouds are in acquisition order, and the sensor's path counts, :mod:`.continuity`).

    Args:
        clouds: the n clouds, (N_k, 3) float arrays in their own frames.
        edges: the registered :class:`~gcnet.multiway.result.Edge` objects (graph-seeded ones are
            ignored); the confirmed ones are updated in place.
        poses: (n, 4, 4) float64 ``T_0_k`` of the last solve, NaN rows for clouds not placed.
        fine: the clouds at the refinement's grid, with normals (:class:`~gcnet.multiway.refine.FineClouds`).
        trusted: ``trusted(edge) -> bool``: whether an edge is a constraint (the solve's rule).
        optimizer: whose information frame and scale ("gtsam" or "open3d").
        tolerance: (degrees, distance): how close two hypotheses' placements must be to agree
            (the solve's residual tolerance).

    Returns:
        (the edges confirmed, {unplaced cloud: what its candidates gave}); no edge confirmed for a
        component that stays unplaced.
    """
    n = len(clouds)
    working_voxel = working_voxel_size(edges, fine)
    confirmed, notes = [], {}
    scene = Scene(fine, poses, working_voxel, tolerance, ordered)
    for members, chained in trusted_components(n, edges, poses, trusted, optimizer=optimizer, tolerance=tolerance):
        inside = set(members)
        crossing = [e for e in edges if not e.graph and np.isfinite(e.pose).all() and
                    ((e.i in inside and is_placed(poses, e.j)) or (e.j in inside and is_placed(poses, e.i)))]
        items = [it for e in crossing for it in _hypotheses(fine, working_voxel, e, poses, chained, scene, members)]
        groups = clusters(items, tolerance)
        label = f"cloud{'s' if len(members) > 1 else ''} {', '.join(map(str, members))}"
        edge_names = ", ".join(f"({e.i}, {e.j})" for e in crossing)
        if not groups:
            what = (f"none of the hypotheses of its {len(crossing)} candidate edges ({edge_names}) settles"
                    if crossing else "no candidate edge")
            notes.update({m: f"candidates of {label}: {what}" for m in members})
            continue
        ranked = scene.rank(groups, members, chained)
        (seed, agreeing, *_), (clear, runner_up) = ranked[0], wins(ranked)
        if ranked[0][4] > 0:
            notes.update({m: (f"candidates of {label}: the best placement ({support_text(ranked[0])}) breaks the "
                              f"sensor's path, as every other does: not placed") for m in members})
            continue
        if len(agreeing) < 2:
            others = (f"which no other of its {len(crossing)} candidate edges confirms" if len(crossing) > 1 else
                      "its only candidate edge: nothing confirms it")
            notes.update({m: (f"candidates of {label}: the best placement ({support_text(ranked[0])}) rests on one "
                              f"edge, ({seed[0].i}, {seed[0].j}), {others}: not placed") for m in members})
            continue
        if not clear:
            notes.update({m: (f"candidates of {label}: the placement that edges "
                              f"{', '.join(f'({it[0].i}, {it[0].j})' for it in agreeing.values())} agree on has "
                              f"{support_text(ranked[0])}, another placement {runner_up:.2f}: the scene cannot tell "
                              f"them apart (margin {DECISIVE_MARGIN:g}), not placed") for m in members})
            continue
        names = ", ".join(f"({it[0].i}, {it[0].j})" for it in agreeing.values())
        placement = {m: seed[2] @ chained[m] for m in members}  # T_0_m at the confirmed placement
        for e, h, _, _ in agreeing.values():
            P = {k: placement.get(k, poses[k]) for k in (e.i, e.j)}
            T, (in_j, in_i), fitness = from_placement(fine, e, invert(P[e.i]) @ P[e.j])
            if len(in_j) < MIN_INLIERS:
                continue
            what = "its pose" if h == 0 else f"its symmetric rival {h}"
            adopt_pose(e, T, in_j, in_i, fine, optimizer)
            e.candidate = (f"confirmed candidate: {what}, settled, places {label} where the hypotheses of edges "
                           f"{names} agree (tolerance {tolerance[0]:g} deg, {tolerance[1]:.3g}); that placement "
                           f"has {support_text(ranked[0])}, the next distinct one {runner_up:.2f}; the edge's ICP "
                           f"from it: fitness {fitness:.2f}")
            confirmed.append(e)
    return confirmed, notes
