"""The poses a scene's symmetry offers besides the one being judged.

A rectangular room looks the same turned 180 degrees about its vertical axis, a square one turned
90; walls, floor and ceiling of any room are three families of planes (a Manhattan frame). Two
scans of such a room meet RANSAC with a right pose and with its turns, and at 10-30 % overlap
the walls alone can make a turned pose's correspondences and surfaces look as good. The
verification (:mod:`gcnet.verification`) therefore judges each pose against its symmetric
rivals: the pose composed with 90 / 180 / 270 degree turns about the dominant axes of the
target's surfaces, through the centre of the overlap, of the target and of the moved source. Where a rival fits about as well, the
score drops (at most one of them is right); where the evidence a turned pose cannot fake (free
space, the correspondences) tells them apart, the rival scores low and costs nothing.

:func:`dominant_axes` estimates the axes from the target's normals (local PCA on a sample);
:func:`symmetry_rivals` lists the turned poses, best-coinciding first.
"""

from __future__ import annotations

import numpy as np

from . import transforms
from .negative_evidence import SEARCH_THREADS, nearest_within, turn_about

NORMAL_SAMPLES = 300  # target points whose normals give the dominant axes
NORMAL_NEIGHBOURS = 12
AXIS_TOLERANCE_DEG = 10.0  # normals this close share a direction
TURNS_DEG = (90.0, 180.0, 270.0)
SCREEN_SAMPLES = 300  # source points each turned pose is screened on before the best are judged
# The screen in two rounds: every turn on the first SCREEN_FIRST of those points, then the
# SCREEN_KEPT that coincide best there on the rest (their coincidence on all SCREEN_SAMPLES is
# what one round gave; a turn outside the first round's best few was never among the judged).
SCREEN_FIRST = 100
SCREEN_KEPT = 6
RIVALS_JUDGED = 2  # the best-coinciding turned poses judged in full


def dominant_axes(points: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """(3, 3) float64, one unit axis per row: the scene's Manhattan frame, from the unoriented
    normals of a sample of ``points`` ((N, 3), N >= 3): the most common normal direction (the
    normal shared by most others within AXIS_TOLERANCE_DEG), the most common one perpendicular
    to it, and their cross product. In a room: the floor's normal and the walls' (whichever
    family is larger comes first). Modes rather than the normals' scatter matrix, whose
    eigenvectors are arbitrary when the families are about equal (a square room)."""
    from . import geometry

    sample = points if len(points) <= NORMAL_SAMPLES else points[rng.choice(len(points), NORMAL_SAMPLES,
                                                                            replace=False)]
    index, _ = geometry.knn(sample, points, min(NORMAL_NEIGHBOURS, len(points)), num_threads=SEARCH_THREADS)
    neighbours = points[index]  # (S, k, 3)
    centred = neighbours - neighbours.mean(axis=1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("ski,skj->sij", centred, centred))
    normals = vectors[:, :, 0]  # smallest variance: the normal, sign irrelevant below
    cosine = np.abs(normals @ normals.T)
    close = cosine > np.cos(np.radians(AXIS_TOLERANCE_DEG))

    def mode(candidates: np.ndarray) -> np.ndarray:
        votes = close[np.ix_(candidates, candidates)].sum(axis=1)
        members = candidates[close[candidates[int(np.argmax(votes))], candidates]]
        _, axes = np.linalg.eigh(normals[members].T @ normals[members])
        return axes[:, -1]

    first = mode(np.arange(len(normals)))
    perpendicular = np.flatnonzero(np.abs(normals @ first) < np.sin(np.radians(AXIS_TOLERANCE_DEG)))
    if len(perpendicular):
        second = mode(perpendicular)
        second = second - (second @ first) * first
    else:  # no second family: any perpendicular direction
        second = np.cross(first, np.eye(3)[int(np.argmin(np.abs(first)))])
    second /= np.linalg.norm(second)
    return np.stack([first, second, np.cross(first, second)])


def pivots(src: np.ndarray, tgt: np.ndarray, T: np.ndarray, overlap_centre: np.ndarray) -> list[np.ndarray]:
    """Where a symmetry's axis may pass (target frame): the centre of the overlap, of the
    target's bounding box (a room scanned from inside: the room's centre) and of the moved
    source's. The turn must keep the overlap's walls on walls, and a room turns about its own
    centre, which the overlap's centre need not be."""
    moved = transforms.apply(T, src)
    return [np.asarray(overlap_centre, np.float64), 0.5 * (tgt.min(axis=0) + tgt.max(axis=0)),
            0.5 * (moved.min(axis=0) + moved.max(axis=0))]


def symmetry_rivals(src: np.ndarray, tgt: np.ndarray, T: np.ndarray, centre: np.ndarray, threshold: float,
                    rng: np.random.Generator, coincidence,
                    coincidence_radius: float) -> tuple[list[tuple[np.ndarray, str, float]], float]:
    """The RIVALS_JUDGED turned poses of ``T`` (4x4 T_target_source) that coincide best, and how
    well ``T`` itself coincides on the same sample.

    Args:
        src: (N, 3) source (its frame), tgt: (M, 3) target (its frame), float64.
        centre: (3,) the centre of the overlap at ``T`` (target frame), one of the turns'
            pivots (:func:`pivots`).
        threshold: the inlier distance. coincidence: distances -> surface coincidence in [0, 1],
            looking no farther than ``coincidence_radius`` (farther distances come as +inf).

    Returns:
        ``([(pose, description, coincidence)], own)``: each pose is ``turn @ T`` (turn: TURNS_DEG
        about one of the :func:`dominant_axes` through ``centre``), described as "turned 90
        degrees about the target's first axis", with its screened coincidence (of SCREEN_SAMPLES
        source points, unsettled), best first; ``own``: ``T``'s on the same points.
    """
    if len(src) < 3 or len(tgt) < 3:
        return [], 0.0
    axes = dominant_axes(tgt, rng)
    sample = src if len(src) <= SCREEN_SAMPLES else src[rng.choice(len(src), SCREEN_SAMPLES, replace=False)]
    centres = pivots(src, tgt, T, centre)
    candidates = [(turn_about(axis, degrees, pivot) @ T,
                   f"turned {degrees:.0f} degrees about the target's {('first', 'second', 'third')[a]} dominant axis")
                  for a, axis in enumerate(axes) for degrees in TURNS_DEG for pivot in centres]
    poses = [pose for pose, _ in candidates] + [T]  # the pose itself last

    def distances(chosen, points):  # one search for all the chosen poses; none farther than the radius
        moved = np.concatenate([transforms.apply(poses[i], points) for i in chosen])
        return dict(zip(chosen, np.split(nearest_within(moved, tgt, coincidence_radius), len(chosen))))

    first = distances(range(len(poses)), sample[:SCREEN_FIRST])
    order = np.argsort([-coincidence(first[i]) for i in range(len(candidates))], kind="stable")
    kept = [int(i) for i in order[:SCREEN_KEPT]] + [len(candidates)]
    rest = distances(kept, sample[SCREEN_FIRST:]) if len(sample) > SCREEN_FIRST else {i: np.empty(0) for i in kept}
    screened = {i: coincidence(np.concatenate([first[i], rest[i]])) for i in kept}
    best = sorted(kept[:-1], key=lambda i: (-screened[i], i))[:RIVALS_JUDGED]
    return [(*candidates[i], screened[i]) for i in best], screened[len(candidates)]
