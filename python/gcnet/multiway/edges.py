"""Which pairs a multiway registration registers, and each registered pair as an :class:`Edge`.

``edges="auto"``:

* up to ``ALL_PAIRS_UP_TO`` (8) clouds: every pair;
* more: first the neighbours in the sequence, (i, i+1) and (i, i+2); then loop-closure
  candidates chosen on the poses those chain to (:func:`loop_candidates`): pairs at least 3
  apart in the sequence whose chained clouds share coarse cells (a cell an eighth of the clouds'
  median size, so a chain's drift does not hide an overlap), the most overlapping first, at most
  2n of them; a cloud the chain does not reach gets candidates with the ``UNREACHED_CANDIDATES``
  reached clouds nearest to it in the sequence, counted either way round (a walk or a drive
  often comes back to its start), so one failed neighbour does not leave the rest out.
"""

from __future__ import annotations

import numpy as np

from ..transforms import apply
from .information import MIN_INLIERS, inlier_points, information_matrix
from .pose_graph import information_frame
from .result import Edge

__all__ = ["ALL_PAIRS_UP_TO", "sequence_pairs", "loop_candidates", "make_edge", "common_voxel_size", "INLIER_VOXELS"]

ALL_PAIRS_UP_TO = 8
LOOP_MIN_GAP = 3
LOOP_MIN_OVERLAP = 0.3
CELLS_PER_CLOUD = 8
UNREACHED_CANDIDATES = 4
INLIER_VOXELS = 1.5  # an edge's inlier distance in voxels (fpfh-gc's own)


# A voxel below the clouds' own point spacing leaves FPFH neighbourhoods too sparse: on the
# synthetic street (clouds gridded at 0.4 m) per-pair automatic voxels of 0.25-0.4 m slid pairs
# 10-20 m along the street with scores up to 0.7, a common 0.5 m voxel registered them all.
SPACING_FACTOR = 1.25
VOXEL_METHODS = ("fpfh", "fpfh-gc", "open3d-fpfh")


def common_voxel_size(clouds) -> float:
    """One working voxel for every pair of a multiway registration: the median of the automatic
    voxels of the neighbours (i, i+1), and at least ``SPACING_FACTOR`` x the clouds' median point
    spacing. One voxel for all edges also keeps their information matrices and tolerances on
    one scale."""
    from ..geometry import point_spacing
    from ..methods.fpfh import auto_voxel_size

    automatic = np.median([auto_voxel_size(a, b) for a, b in zip(clouds[:-1], clouds[1:])])
    spacing = np.median([point_spacing(c) for c in clouds])
    return float(max(automatic, SPACING_FACTOR * spacing))


def sequence_pairs(n: int) -> list[tuple[int, int]]:
    """Every pair for n <= ALL_PAIRS_UP_TO, else the neighbours (i, i+1) and (i, i+2)."""
    if n <= ALL_PAIRS_UP_TO:
        return [(i, j) for i in range(n) for j in range(i + 1, n)]
    return [(i, i + d) for d in (1, 2) for i in range(n - d)]


def _cells(points: np.ndarray, size: float) -> set:
    return set(map(tuple, np.floor(points / size).astype(np.int64)))


def loop_candidates(clouds, chained: np.ndarray, done, max_edges: int | None = None) -> list[tuple[int, int]]:
    """Loop-closure pairs (see the module) for clouds (float64 (N_i, 3) arrays, own frames)
    chained to poses ``T_0_i`` ((n, 4, 4), NaN where not reached); ``done``: pairs already
    registered. Returns (i, j) with i < j."""
    n = len(clouds)
    max_edges = 2 * n if max_edges is None else max_edges
    done = {(min(a, b), max(a, b)) for a, b in done}
    reached = np.isfinite(chained).all(axis=(1, 2))
    size = float(np.median([np.linalg.norm(np.ptp(c, axis=0)) for c in clouds])) / CELLS_PER_CLOUD
    cells = {k: _cells(apply(chained[k], clouds[k][:: max(1, len(clouds[k]) // 4000)]), size)
             for k in range(n) if reached[k]}
    scored = []
    for i in cells:
        for j in cells:
            if j - i >= LOOP_MIN_GAP and (i, j) not in done:
                overlap = len(cells[i] & cells[j]) / max(1, min(len(cells[i]), len(cells[j])))
                if overlap >= LOOP_MIN_OVERLAP:
                    scored.append((-overlap, i, j))
    pairs = [(i, j) for _, i, j in sorted(scored)[:max_edges]]
    for k in np.flatnonzero(~reached).tolist():
        nearest = sorted((min(abs(m - k), n - abs(m - k)), m) for m in cells)[:UNREACHED_CANDIDATES]
        pairs += [(min(k, m), max(k, m)) for _, m in nearest if (min(k, m), max(k, m)) not in done]
    return list(dict.fromkeys(pairs))


def make_edge(i: int, j: int, pose, score: float, converged: bool, reason, voxel_size, clouds, optimizer: str,
              seconds: float = 0.0, rivals=()) -> Edge:
    """An :class:`Edge` from a pairwise result (``pose`` = ``T_i_j``; ``rivals`` the symmetric
    rivals its verification judged, each a ``T_i_j``), its information matrix
    computed from the inliers of clouds[j] -> clouds[i] at ``INLIER_VOXELS`` voxels, in the
    frame ``optimizer`` perturbs (None, with the reason, when there are too few inliers): GTSAM's
    scaled as :mod:`.information` says, Open3D's the plain sum its tutorial uses."""
    pose = np.asarray(pose, dtype=np.float64)
    edge = Edge(int(i), int(j), pose, float(score), bool(converged), loop=abs(i - j) != 1,
                voxel_size=float(voxel_size) if voxel_size else None, registration_reason=reason,
                seconds=float(seconds), rivals=[np.asarray(r, dtype=np.float64) for r in rivals or ()])
    if not (converged and np.isfinite(pose).all() and voxel_size):
        return edge
    sigma = INLIER_VOXELS * float(voxel_size)
    in_j, in_i = inlier_points(clouds[j], clouds[i], pose, sigma, voxel_size=float(voxel_size))
    if len(in_j) < MIN_INLIERS:
        edge.registration_reason = f"{len(in_j)} inliers at {sigma:.3g}: too few for an information matrix"
        return edge
    if information_frame(optimizer) == "j":
        edge.information = information_matrix(in_j, sigma, weight=max(score, 1e-3))
    else:  # Open3D's own scale (its line process is tuned to it): the plain sum of G^T G
        edge.information = information_matrix(in_i, 1.0, weight=len(in_i))
    return edge
