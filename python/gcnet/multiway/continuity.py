"""The acquisition order as evidence: a placement that breaks the sensor's path (issue 29, round 11).

Clouds given in acquisition order are steps of one sensor path: a camera carried round a room, a
car driving down a street. The step between consecutive clouds ``inv(P_k) @ P_k+1`` is much the
same all along such a path. A block of clouds placed turned by a room's symmetry breaks it where
the block meets its sequence neighbours: on round 10's fresh room 30701 the solve placed scans 3-8
turned by 180 degrees (four agreeing wrong loop closures), and the steps 2-3 and 8-9 turned 152 and
140 degrees where every other step of the sequence turned 23-40. The scene's coincidence could not
tell the two placements apart there (0.033 against 0.019); the path can.

A step is a *jump* when it is unlike the sequence's typical step: the step with the least summed
difference from all the others (their medoid, so that a few wrong steps do not move it). Unlike
means a rotation ``JUMP_DEGREES`` or more from it, or a translation differing by more than
``JUMP_TRANSLATION_SHARE`` of the typical step's length (and by more than the residual tolerance).
:func:`boundary_jumps` counts them where a block of clouds meets its placed sequence neighbours,
for each placement of the block: :meth:`.placement.Scene.rank` ranks the placements with fewer
jumps first. A sequence with fewer than ``MIN_STEPS`` steps to compare with gives no evidence.

Frames: ``poses`` (n, 4, 4) float64 ``T_0_k``, NaN rows for clouds not placed; a block's
``chained`` maps each member to ``T_anchor_member``; a placement is ``T_0_anchor``.
"""

from __future__ import annotations

import numpy as np

from ..transforms import invert, transformation_errors
from .refine import is_placed

__all__ = ["boundary_jumps", "path_jumps", "typical_step", "is_jump", "neighbours", "JUMP_DEGREES", "JUMP_TRANSLATION_SHARE",
           "MIN_STEPS", "MAX_GAP"]

# A symmetric room's wrong placements are turns of 90 or 180 degrees; a sensor carried through a
# room turns 20-50 degrees between scans, a car a few: a step 45 degrees off the typical one is
# no step of the path.
JUMP_DEGREES = 45.0
# A street's repeating facades slide a block by whole facade lengths (3-15 m, issue 29 rounds 3 and
# 7) where a car's steps vary by a quarter of their length.
JUMP_TRANSLATION_SHARE = 0.5
MIN_STEPS = 3
# A cloud left unplaced between two placed ones: the step over it is compared with two typical steps.
MAX_GAP = 3


def typical_step(steps) -> np.ndarray | None:
    """The medoid of the (4, 4) steps (least summed difference from the others: rotation in
    degrees over ``JUMP_DEGREES`` plus translation over the steps' median length), or None for
    fewer than ``MIN_STEPS``."""
    steps = list(steps)
    if len(steps) < MIN_STEPS:
        return None
    length = max(float(np.median([np.linalg.norm(S[:3, 3]) for S in steps])), 1e-12)
    cost = [sum(r / JUMP_DEGREES + t / length for r, t in (transformation_errors(S, R) for R in steps)) for S in steps]
    return steps[int(np.argmin(cost))]


def is_jump(step, typical, translation_tolerance: float, gap: int = 1) -> bool:
    """Whether ``step``, over ``gap`` steps of the sequence (clouds k and k + gap, none placed
    between), is unlike ``gap`` typical steps (see the module)."""
    expected = np.linalg.matrix_power(typical, gap)
    rotation, translation = transformation_errors(step, expected)  # both in the step's start frame
    limit = max(JUMP_TRANSLATION_SHARE * gap * float(np.linalg.norm(typical[:3, 3])), translation_tolerance)
    return rotation >= JUMP_DEGREES or translation > limit


def neighbours(placed: list[int]) -> list[tuple[int, int]]:
    """The consecutive pairs (k, l) of the ascending ``placed`` at most ``MAX_GAP`` apart."""
    return [(k, l) for k, l in zip(placed, placed[1:]) if l - k <= MAX_GAP]


def boundary_jumps(poses, members, chained, placements, translation_tolerance: float) -> list[int]:
    """For each placement ``T_0_anchor`` of the block ``members`` (the other clouds as ``poses``
    places them): how many steps between a member and a placed sequence neighbour outside the
    block (at most ``MAX_GAP`` apart, nothing placed between) are jumps. The typical step comes
    from the steps that do not cross the block's boundary (between consecutive placed clouds
    outside it, and inside it by ``chained``). All zeros where there is no typical step."""
    inside = set(members)
    n = len(poses)
    own = [invert(chained[k]) @ chained[k + 1] for k in range(n - 1) if k in inside and k + 1 in inside]
    own += [invert(poses[k]) @ poses[k + 1] for k in range(n - 1)
            if k not in inside and k + 1 not in inside and is_placed(poses, k) and is_placed(poses, k + 1)]
    typical = typical_step(own)
    if typical is None:
        return [0] * len(placements)
    order = sorted(inside | {k for k in range(n) if is_placed(poses, k)})
    boundary = [(k, l) for k, l in neighbours(order) if (k in inside) != (l in inside)]
    out = []
    for T in placements:
        P = {m: T @ chained[m] for m in members}
        count = 0
        for k, l in boundary:
            step = invert(P.get(k, poses[k])) @ P.get(l, poses[l])
            count += is_jump(step, typical, translation_tolerance, l - k)
        out.append(count)
    return out


def path_jumps(poses, translation_tolerance: float) -> list[tuple[int, int]]:
    """The steps (k, l) between consecutive placed clouds (at most ``MAX_GAP`` apart) that are
    jumps, against the typical step of the placed neighbours (empty where there is none)."""
    placed = [k for k in range(len(poses)) if is_placed(poses, k)]
    typical = typical_step(invert(poses[k]) @ poses[l] for k, l in neighbours(placed) if l == k + 1)
    if typical is None:
        return []
    return [(k, l) for k, l in neighbours(placed)
            if is_jump(invert(poses[k]) @ poses[l], typical, translation_tolerance, l - k)]
