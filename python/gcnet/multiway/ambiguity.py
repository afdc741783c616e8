"""Blocks whose trusted edges disagree: the whole scene decides, or nothing is placed (issue 29, rounds 4-5).

A solve switches off the worst-disagreeing edge until the rest agree. Where the disagreement is
between the trusted edges that hold a *block* of clouds to the rest (scan 0's edges into scans
1-11, one a right pose and one turned 180 degrees by a room's symmetry), that picks one placement
of the block by which edge is switched off first, not by which is right: on round 3's fresh rooms
29900 / 29908 two high-scoring (0.94-1.00) turned edges won and placed scans 1-11 as one turned block.

:func:`judge_blocks` looks at the clouds a solve placed:

1. a block is what moves if the edges at one cloud ``k`` are wrong: for every trusted edge the
   solve switched off (both ends placed; turned or slid: round 5 judged only turns, as on
   coincidence alone round 4's fresh street 30153 could not keep its right placement against
   the repeating facades and lost six right scans; with the free-space support it keeps it, and
   on round 7's fresh street 30453 a slid consensus left unjudged placed nine scans 15 m off),
   at each end ``k``, the placed clouds no longer
   reached from cloud 0 without passing through ``k`` (``k`` itself, or for ``k`` = 0 every other
   placed cloud), in components of the used edges; and the clouds beyond each used edge whose
   removal cuts them off cloud 0 (a bridge) where the switched-off edge crosses the same cut: the
   two edges disagree on where that block lies, and the solve's placement rests on the bridge
   alone (the ends' rule sees only one cloud there: on round 5's fresh room 30203 scans 8-11 hung
   on a 180-degree (6, 10) against a switched-off 90-degree (7, 9), each end judged alone); the
   clouds on the far side of the scene's sparsest cut between the switched-off edge's ends
   (:func:`sparsest_cut_side`: a cluster held to the rest by a few edges, none of them a bridge;
   on round 9's fresh room 30607 scans 4-8 hung on three agreeing 90-degree turns against a
   switched-off 180-degree (2, 4) and were placed turned, judged only at its ends); also,
   when cloud 0 holds to the rest by one used edge only, the clouds beyond it (a large block
   resting on one edge into cloud 0); and, for clouds in acquisition order, once the candidates
   have run, each run of the sensor's path that ends in a jump (:func:`runs_to_judge`: a block
   placed turned by agreeing edges, none of them switched off);
2. the block's competing placements are every edge's between it and the rest (its pose and its
   recorded symmetric rivals, trusted or not) and the solve's own (in acquisition order also as
   the solve has it: a block that overlaps the rest little slides when settled), each settled and judged on
   the rest of the scene as :mod:`.candidates` does (the block settled by ICP on all the clouds
   outside it; its *coincidence* with them);
3. the placements are grouped by agreement within the residual tolerance and ranked, those with
   fewer jumps where the block meets its sequence neighbours first (:mod:`.continuity`), then by
   their support on the scene (the coincidence less what the free space says against it,
   :meth:`.placement.Scene.rank`). Where the best has ``DECISIVE_MARGIN`` (1.1) times the
   support of every other distinct placement (a placement that jumps is no rival of one that
   keeps the path whole), it wins: the solve's own placement is kept;
   another is taken only where the hypotheses of two independent edges (different pairs) agree
   on it, as the candidates demand (one block judged against cloud 0 alone is a weak signal: on
   design room 29900 a 90-degree turn coincided 0.26, the solve's placement 0.24, and with each
   pair settled first the turn won), or where one edge's hypothesis is the only placement that
   keeps the sensor's path whole (the path is the second witness: round 10's fresh room 30701
   had scans 3-8 right by one edge against four agreeing 180-degree turns), and never where it
   jumps itself. Taken, the
   crossing edge with the most inliers there takes its settled pose
   (``Edge.scene`` says why; as checked on the whole scene it is no weak bridge) and every
   trusted edge between the block and the rest that disagrees with it is taken out
   (``Edge.excluded``). Else (also where no crossing pair overlaps enough at the chosen placement
   to carry it into the graph) no placement clearly wins: every trusted edge between the block and
   the rest is taken out, naming the disagreement, and the block is left unplaced (the
   candidates may still place it, by their rule of two agreeing edges). Cost: one scene ICP per
   hypothesis; an eleven-scan block with 23 hypotheses took tens of seconds on 2 loaded cores.

Frames: clouds (N_k, 3) in their own frames; ``Edge.pose`` ``T_i_j``; ``poses`` (n, 4, 4)
float64 ``T_0_k``, NaN rows for clouds not placed.
"""

from __future__ import annotations

import numpy as np

from ..transforms import invert
from .placement import (DECISIVE_MARGIN, Scene, agree, clusters, from_placement, is_placed, path_witness, support_text,
                        wins, working_voxel_size)
from .continuity import neighbours, path_jumps
from .information import MIN_INLIERS
from .refine import FineClouds, adopt_pose
from .solve import connected

__all__ = ["judge_blocks", "blocks_to_judge", "runs_to_judge", "sparsest_cut_side"]


def _hypotheses(e, rest, chained, scene: Scene, members):
    """[(edge, hypothesis index (0: its pose), T_0_anchor, coincidence)] of an edge between the
    block and the rest: each hypothesis (unsettled) says where the block lies, and the block is
    settled and judged there on the rest of the scene (its first step's 4 working voxels take a
    global registration's error; a pair's own settling, as the candidates do, cost 40 s a run on
    a 2-core machine and a block's edge may hold on a small overlap)."""
    out = []
    for h, T in enumerate([e.pose, *e.rivals]):
        T = np.asarray(T, dtype=np.float64)
        inside, P = (e.j, rest[e.i] @ T) if is_placed(rest, e.i) else (e.i, rest[e.j] @ invert(T))
        placement = scene.settle(members, chained, P @ invert(chained[inside]))
        if placement is not None:
            out.append((e, h, *placement))
    return out


def _components(members: set, pairs) -> list[list[int]]:
    inside = [(a, b) for a, b in pairs if a in members and b in members]
    out, seen = [], set()
    for m in sorted(members):
        if m not in seen:
            part = connected(inside, m)
            seen |= part
            out.append(sorted(part))
    return out


def blocks_to_judge(edges, placed, trusted) -> list[tuple[list[int], str]]:
    """[(block members ascending, why it is judged)] after a solve (see the module, step 1);
    ``placed`` (n,) bool, ``trusted(edge)`` the solve's trust rule."""
    used = [(e.i, e.j) for e in edges if e.status == "used" and placed[e.i] and placed[e.j]]
    on_placed = {k for k in range(len(placed)) if placed[k]}
    out, seen = [], set()

    def add(beyond: set, why: str) -> None:
        for block in _components(beyond, used):
            if tuple(block) not in seen:
                seen.add(tuple(block))
                out.append((block, why))

    bridges = None
    for e in edges:
        if not e.graph and e.status == "rejected" and trusted(e) and placed[e.i] and placed[e.j]:
            for k in (e.i, e.j):
                add(on_placed - ({0} if k == 0 else connected(used, 0, avoid=k)),
                    f"the trusted edges at cloud {k} disagree (({e.i}, {e.j}) was switched off: {e.reason})")
            bridges = _bridges(used, on_placed) if bridges is None else bridges
            for pair, beyond in bridges:
                if (e.i in beyond) != (e.j in beyond):
                    add(beyond, f"its trusted edges to the rest disagree: it rests on {pair} alone, and ({e.i}, "
                                f"{e.j}), which crosses the same cut, was switched off ({e.reason})")
            # what moves if the few used edges across the scene's sparsest cut between the two ends
            # are the wrong ones: the side away from cloud 0 (round 9's fresh room 30607: scans 4-8
            # held by three agreeing 90-degree turns, none a bridge, against a switched-off (2, 4),
            # while the ends alone are judged on their own edges)
            side = sparsest_cut_side(used, sorted(on_placed), e.i, e.j)
            if side:
                add(side if 0 not in side else on_placed - side,
                    f"it hangs on the few used edges of the scene's sparsest cut between clouds {e.i} and {e.j}, "
                    f"which the edge between them crosses: ({e.i}, {e.j}) was switched off ({e.reason})")
    zero = [p for p in used if 0 in p]
    if len(zero) == 1:
        add(on_placed - {0}, f"it rests on one edge into cloud 0, {zero[0]}")
    return out


def runs_to_judge(edges, poses, placed, tolerance: float) -> list[tuple[list[int], str]]:
    """[(block members ascending, why it is judged)]: the runs of the sensor's path (placed
    clouds joined by steps at most ``MAX_GAP`` apart that are no jumps,
    :func:`.continuity.path_jumps`) that end in a jump and do not hold cloud 0, in components of
    the used edges. A run placed turned or slid meets its neighbours by steps no sensor made
    though no edge of it disagrees (round 10's fresh room 30701: scans 3-8 turned by 180
    degrees by four agreeing loop closures)."""
    jumps = path_jumps(poses, tolerance)
    ends = {k for step in jumps for k in step}
    on_placed = [k for k in range(len(placed)) if placed[k]]
    links = [step for step in neighbours(on_placed) if step not in jumps]
    used = [(e.i, e.j) for e in edges if e.status == "used" and placed[e.i] and placed[e.j]]
    out, seen = [], set()
    for k in sorted(ends):
        run = connected(links, k)
        if k in seen or 0 in run:
            continue
        seen |= run
        steps = ", ".join(f"({a}, {b})" for a, b in jumps if a in run or b in run)
        out += [(block, f"the sensor's path jumps where it meets its sequence neighbours (steps {steps})")
                for block in _components(run, used)]
    return out


def sparsest_cut_side(pairs, nodes, a: int, b: int) -> set:
    """Of the cuts along the spectral order of the graph of ``pairs`` over ``nodes`` (its
    Fiedler vector: the sweep that approximates the sparsest cut), the side (the lower end of
    the order) of the one with the least conductance, cut edges / the smaller side's volume
    (the sum of its clouds' degrees), among those that separate ``a`` from ``b``. A dense
    cluster held to the rest by three edges has conductance 3 / 15; a cloud of degree two, 1.
    Empty where no such cut exists (fewer than two nodes, ``a`` or ``b`` not among them)."""
    index = {node: k for k, node in enumerate(nodes)}
    if len(nodes) < 2 or a not in index or b not in index:
        return set()
    inside = [(index[i], index[j]) for i, j in pairs if i in index and j in index and i != j]
    laplacian = np.zeros((len(nodes), len(nodes)))
    for i, j in inside:
        laplacian[i, j] -= 1.0
        laplacian[j, i] -= 1.0
        laplacian[i, i] += 1.0
        laplacian[j, j] += 1.0
    degree = np.diag(laplacian).copy()
    order = np.argsort(np.linalg.eigh(laplacian)[1][:, 1], kind="stable")
    best, best_side = np.inf, set()
    for k in range(1, len(nodes)):
        member = np.zeros(len(nodes))
        member[order[:k]] = 1.0
        if member[index[a]] == member[index[b]]:
            continue
        cut = member @ laplacian @ member  # an indicator's quadratic form: the edges it cuts
        volume = min(degree @ member, degree @ (1.0 - member))
        conductance = cut / volume if volume > 0 else np.inf
        if conductance < best:
            best, best_side = conductance, {nodes[m] for m in np.flatnonzero(member)}
    return best_side


def _bridges(used, on_placed: set) -> list[tuple[tuple[int, int], set]]:
    """[(pair, the placed clouds beyond it)]: the used pairs whose removal cuts clouds off cloud 0."""
    out = []
    for pair in dict.fromkeys(used):
        beyond = on_placed - connected([p for p in used if p != pair])
        if beyond:
            out.append((pair, beyond))
    return out


def _exclude(held, notes: list, label: str, why: str, what: str) -> None:
    """Take the block's trusted crossing edges ``held`` out, saying why (no placement clearly won)."""
    text = (f"excluded: {label} judged on the whole scene, as {why}: {what}: no placement clearly wins, "
            f"the block is not placed by these edges")
    for e in held:
        e.excluded = text
    notes.append(text)


def judge_blocks(clouds, edges, poses, placed, *, fine: FineClouds, trusted, optimizer: str,
                 tolerance: tuple[float, float], blocks=None, ordered: bool = True,
                 keep_jumps: bool = True) -> list[str]:
    """Judge each block (of :func:`blocks_to_judge`, or ``blocks`` [(members, why)]) on the
    whole scene (see the module; ``ordered``: the clouds are in acquisition order, and the
    sensor's path counts, :mod:`.continuity`; ``keep_jumps`` False: the solve's own placement is
    not kept where it jumps, as when judging the runs of :func:`runs_to_judge`); the
    edges are updated in place (``scene``, ``pose``, ``information`` of a winning edge,
    ``excluded`` of the trusted edges taken out). Returns one note per block changed (empty: no
    edge changed, a new solve is not needed)."""
    working_voxel = working_voxel_size(edges, fine)
    notes = []
    for members, why in blocks_to_judge(edges, placed, trusted) if blocks is None else blocks:
        inside = set(members)
        rest = np.array(poses, copy=True)
        rest[members] = np.nan  # the scene the block is judged on: every placed cloud outside it
        if not np.isfinite(rest).all(axis=(1, 2)).any():
            continue
        anchor = members[0]
        chained = {m: invert(poses[anchor]) @ poses[m] for m in members}
        scene = Scene(fine, rest, working_voxel, tolerance, ordered)
        crossing = [e for e in edges if not e.graph and np.isfinite(e.pose).all() and
                    ((e.i in inside) != (e.j in inside)) and placed[e.i] and placed[e.j]]
        items = [it for e in crossing for it in _hypotheses(e, rest, chained, scene, members)]
        own = scene.settle(members, chained, poses[anchor])
        if own is not None:
            items.append((None, -1, *own))  # the solve's placement competes too
        if ordered:
            # and as the solve has it: a block that overlaps the rest little slides when settled on
            # it, and then breaks the path the solve's own placement keeps whole (round 11's fresh
            # room 30801: scans 4-8 slid 0.53 m, every settled placement jumping)
            items.append((None, -2, poses[anchor], scene.coincidence(members, chained, poses[anchor])))
        groups = clusters(items, tolerance)
        if not groups:
            continue
        ranked = scene.rank(groups, members, chained)
        (seed, agreeing, *_), (clear, runner_up) = ranked[0], wins(ranked)
        label = f"cloud{'s' if len(members) > 1 else ''} {', '.join(map(str, members))}"
        held = [e for e in crossing if trusted(e)]
        # the sensor's path is a second witness: the one placement that keeps it whole (round
        # 10's fresh room 30701: scans 3-8 right by (8, 9) alone, turned by four agreeing edges);
        # and a new placement that breaks it is not taken, nor, judging a run for its jumps, the
        # solve's own (round 11's fresh street 30853: scans 9-11 slid 15 m along the facades,
        # the scene's best there)
        path, breaks = path_witness(ranked), ranked[0][4] > 0
        if clear and agree(seed[2], poses[anchor], tolerance)[0] and not (breaks and not keep_jumps):
            continue  # the solve's placement is the one the scene chooses: nothing to change
        backers = {id(it[0]) for it in agreeing.values() if it[0] is not None}
        if not clear or breaks or (len(backers) < 2 and not path):
            what = (f"its best placement has {support_text(ranked[0])}, another distinct one {runner_up:.2f} "
                    f"(margin {DECISIVE_MARGIN:g})" if not clear else
                    f"its best placement ({support_text(ranked[0])}) breaks the sensor's path" if breaks else
                    f"its best placement ({support_text(ranked[0])}, the next distinct one {runner_up:.2f}) is not "
                    f"the solve's and rests on one edge's hypothesis")
            _exclude(held, notes, label, why, what)
            continue
        winner = max((it for it in agreeing.values() if it[0] is not None), key=lambda it: it[3], default=None)
        placement = {m: seed[2] @ chained[m] for m in members}
        # the pair that carries the placement into the graph: the crossing edge with the most
        # inliers there (the winning edge's own pair may overlap too little for an information)
        carried = []
        for e in crossing:
            P = {k: placement.get(k, poses[k]) for k in (e.i, e.j)}
            T, (in_j, in_i), fitness = from_placement(fine, e, invert(P[e.i]) @ P[e.j])
            carried.append((len(in_j), e, T, in_j, in_i, fitness))
        count, e, T, in_j, in_i, fitness = max(carried, key=lambda c: c[0])
        if winner is None or count < MIN_INLIERS:
            # the solve's placement is not the scene's choice, and the choice has no pair to hold it
            _exclude(held, notes, label, why,
                     f"its best placement ({support_text(ranked[0])}) is not the solve's, and no pair between the "
                     f"block and the rest overlaps enough there to carry it ({count} inliers, {MIN_INLIERS} needed)")
            continue
        source, h = winner[0], winner[1]
        what = (("its pose" if h == 0 else f"its symmetric rival {h}") if source is e else
                f"edge ({source.i}, {source.j})'s {'pose' if h == 0 else f'symmetric rival {h}'}, carried by this pair")
        adopt_pose(e, T, in_j, in_i, fine, optimizer)
        e.scene = (f"chosen by the whole scene: {what}, settled, places {label} (judged as {why}) where it has "
                   f"{support_text(ranked[0])}, the next distinct placement {runner_up:.2f}"
                   f"{'; it alone keeps the sensor path whole, every other jumps' if path else ''}; the edge's ICP "
                   f"from it: fitness {fitness:.2f}")
        e.excluded = None
        for other in held:
            if other is e:
                continue
            start = poses[other.i] if other.i not in inside else placement[other.i]
            end = poses[other.j] if other.j not in inside else placement[other.j]
            ok, rotation, translation = agree(start @ other.pose, end, tolerance)
            if not ok:
                other.excluded = (f"excluded: disagrees ({rotation:.1f} deg, {translation:.3g}) with the placement "
                                  f"of {label} that the whole scene chose, through edge ({e.i}, {e.j})")
        notes.append(e.scene)
    return notes
