"""The graph-seeded refinement of a multiway registration (issue 29, round 2).

A pairwise pose is the best each pair alone can do, from a global registration's start and at
the registration's working voxel. Once the graph is optimised, ``inv(P_i) @ P_j`` is a start that
the other edges agree with. Two uses of it, both point-to-plane ICP on the clouds at
``fine_voxel`` (their own spacing: the detail the working voxel smoothed away) with a
correspondence distance of ``REFINE_INLIER_VOXELS`` fine voxels:

* :func:`refine_edges`: each trusted edge is re-run from the graph's start, and its information
  matrix recomputed from the inliers of the refined pose;
* :func:`graph_edges`: every other pair of placed clouds (never registered, or registered wrongly:
  on a street the global registration of scans 2-5 apart slides along repeating facades) whose
  ICP from the graph's start converges with a fitness of at least ``GRAPH_EDGE_MIN_FITNESS``
  becomes a new edge (``graph=True``). Open3D's multiway tutorial gets its street precision from
  the same thing, more constraints per scan (all pairs); here they cost one ICP each, not a
  registration.

An ICP that does not converge, or moves further than the switching tolerance from the graph's
start (it slid: the start is already the consensus), is not taken: the edge keeps its pairwise
pose, the pair gets no graph edge. The caller (:func:`gcnet.multiway.register.run_multiway`)
then solves the graph again, where every edge, graph-seeded ones included, is checked again.

Frames: clouds are (N_k, 3) float arrays, each in its own frame; an edge's ``pose`` is ``T_i_j``
(cloud j's points into cloud i's frame); ``poses`` (n, 4, 4) float64 ``T_0_k``, NaN rows for
clouds not placed.
"""

from __future__ import annotations

import time

import numpy as np

from ..transforms import invert, relative_rotation_error, relative_translation_error
from .information import MIN_INLIERS, inlier_points, information_matrix
from .pose_graph import information_frame
from .result import Edge

__all__ = ["refine_edges", "graph_edges", "fine_voxel_size", "FineClouds", "adopt_pose", "edge_information",
           "REFINE_INLIER_VOXELS", "GRAPH_EDGE_MIN_FITNESS", "is_placed", "fine_icp", "fine_inliers"]

# Measured on design street seeds 29150-29151 (ATE after the second solve): 1.0 fine voxels gave
# 0.006 / 0.041 m, 1.5 gave 0.021 / 0.049 m, with the graph edges; 3.0 was worse than no refinement.
REFINE_INLIER_VOXELS = 1.0
# A graph edge needs this share of the source's fine points within the distance: at 0.5 only a
# few neighbours qualify (29150: 5 edges, ATE 0.010 m), at 0.3 most real overlaps (29 edges, 0.006 m).
GRAPH_EDGE_MIN_FITNESS = 0.3
REFINE_ITERATIONS = 30
NORMAL_NEIGHBOURS = 20


def fine_voxel_size(clouds) -> float:
    """The refinement's grid: the clouds' median point spacing (finer only repeats points)."""
    from ..geometry import point_spacing

    return float(np.median([point_spacing(c) for c in clouds]))


class FineClouds:
    """The clouds at ``fine_voxel`` with their normals, each computed once, on first use."""

    def __init__(self, clouds, fine_voxel: float, num_threads=None):
        if not fine_voxel > 0:
            raise ValueError(f"fine_voxel must be positive, got {fine_voxel}")
        self.clouds, self.fine_voxel, self.num_threads, self._done = clouds, float(fine_voxel), num_threads, {}

    def __getitem__(self, k: int):
        """(points (M, 3) float64, unit normals (M, 3)) of cloud k."""
        from ..geometry import estimate_normals, grid_subsample

        if k not in self._done:
            points = grid_subsample(np.asarray(self.clouds[k], dtype=np.float64), self.fine_voxel).points
            self._done[k] = points, estimate_normals(points, k=NORMAL_NEIGHBOURS, radius=3 * self.fine_voxel,
                                                     num_threads=self.num_threads)
        return self._done[k]


def fine_icp(fine: FineClouds, i: int, j: int, start: np.ndarray, distance: float | None = None):
    """Point-to-plane ICP of cloud j onto cloud i (their fine points) from ``start`` (T_i_j), at
    correspondence ``distance`` (None: the fine distance): gcnet.estimation's ICP result."""
    from ..estimation import icp_point_to_plane

    (source, _), (target, target_normals) = fine[j], fine[i]
    return icp_point_to_plane(source, target, target_normals, start,
                              inlier_threshold=REFINE_INLIER_VOXELS * fine.fine_voxel if distance is None else distance,
                              max_iterations=REFINE_ITERATIONS, num_threads=fine.num_threads)


def fine_inliers(fine: FineClouds, i: int, j: int, T: np.ndarray):
    """The inliers of cloud j at ``T`` (T_i_j) on cloud i at the fine distance: (in frame j, in frame i)."""
    return inlier_points(fine[j][0], fine[i][0], T, REFINE_INLIER_VOXELS * fine.fine_voxel)


def _from_graph(fine: FineClouds, i: int, j: int, poses, tolerance, min_fitness: float = 0.0):
    """ICP of cloud j onto cloud i from the graph's ``inv(P_i) @ P_j``: (T_i_j, information
    points in frame j, in frame i, fitness), or None when it is not taken (see the module)."""
    start = invert(poses[i]) @ poses[j]
    icp = fine_icp(fine, i, j, start)
    T = icp.transformation
    if not icp.converged or icp.fitness < min_fitness or \
            relative_rotation_error(T[:3, :3], start[:3, :3]) > tolerance[0] or \
            relative_translation_error(T[:3, 3], start[:3, 3]) > tolerance[1]:
        return None
    in_j, in_i = fine_inliers(fine, i, j, T)
    return None if len(in_j) < MIN_INLIERS else (T, in_j, in_i, float(icp.fitness))


def adopt_pose(e: Edge, T: np.ndarray, in_j, in_i, fine: FineClouds, optimizer: str) -> None:
    """Give edge ``e`` the settled ``T`` (its ``T_i_j``) and the information of its inliers at the
    fine distance (``in_j``, ``in_i``: the inlier points in frames j and i), weighted by its score;
    the registration's pose stays in ``pairwise_pose`` (an edge settled before already has it)."""
    e.pairwise_pose, e.pose = e.pose if e.pairwise_pose is None else e.pairwise_pose, T
    e.information = edge_information(in_j, in_i, REFINE_INLIER_VOXELS * fine.fine_voxel, e.score, optimizer)


def edge_information(in_j, in_i, sigma: float, weight: float, optimizer: str) -> np.ndarray:
    """As :func:`gcnet.multiway.edges.make_edge`: GTSAM's scaled sum in frame j, Open3D's plain sum in frame i."""
    if information_frame(optimizer) == "j":
        return information_matrix(in_j, sigma, weight=max(weight, 1e-3))
    return information_matrix(in_i, 1.0, weight=len(in_i))


def is_placed(poses, k: int) -> bool:
    return bool(np.isfinite(poses[k]).all())


def refine_edges(clouds, edges, poses: np.ndarray, *, fine_voxel: float | FineClouds, optimizer: str,
                 tolerance: tuple[float, float], num_threads=None) -> dict:
    """Refine each edge with status "used" whose clouds are placed (see the module), in place;
    a refined edge keeps its pairwise pose in ``pairwise_pose``.

    Args:
        clouds: the n clouds, (N_k, 3) float arrays in their own frames.
        edges: :class:`~gcnet.multiway.result.Edge` objects; only the used ones are touched.
        poses: (n, 4, 4) float64 optimised ``T_0_k`` (NaN rows: not placed).
        fine_voxel: the refinement's grid (the clouds' unit), > 0, or a :class:`FineClouds`.
        optimizer: whose information frame and scale the new information takes ("gtsam" or "open3d").
        tolerance: (degrees, distance): an ICP moving the edge further than this from the graph's
            start is not taken.
        num_threads: threads of the ICP and the normals (None: the process default).

    Returns:
        {"refined": count taken, "kept": count left as they were, "seconds": wall time}.
    """
    started = time.perf_counter()
    fine = fine_voxel if isinstance(fine_voxel, FineClouds) else FineClouds(clouds, fine_voxel, num_threads)
    refined = kept = 0
    for e in edges:
        if e.status != "used" or not (is_placed(poses, e.i) and is_placed(poses, e.j)):
            continue
        found = _from_graph(fine, e.i, e.j, poses, tolerance)
        if found is None:
            kept += 1
            continue
        T, in_j, in_i, _ = found
        adopt_pose(e, T, in_j, in_i, fine, optimizer)
        refined += 1
    return {"refined": refined, "kept": kept, "seconds": time.perf_counter() - started}


def graph_edges(clouds, edges, poses: np.ndarray, *, fine_voxel: float | FineClouds, optimizer: str,
                tolerance: tuple[float, float], min_fitness: float = GRAPH_EDGE_MIN_FITNESS,
                num_threads=None) -> list[Edge]:
    """New graph-seeded edges (see the module) for the pairs i < j of placed clouds that no used
    edge joins; arguments as :func:`refine_edges`, ``min_fitness`` in [0, 1]. Each is an
    :class:`~gcnet.multiway.result.Edge` with ``graph=True``, ``score`` its ICP fitness,
    ``converged`` True and information of weight 1 (a verified edge's weight is its score)."""
    if not 0.0 <= min_fitness <= 1.0:
        raise ValueError(f"min_fitness must be in [0, 1], got {min_fitness}")
    fine = fine_voxel if isinstance(fine_voxel, FineClouds) else FineClouds(clouds, fine_voxel, num_threads)
    joined = {(min(e.i, e.j), max(e.i, e.j)) for e in edges if e.status == "used"}
    placed = [k for k in range(len(poses)) if is_placed(poses, k)]
    voxels = [e.voxel_size for e in edges if e.voxel_size]
    voxel = float(np.median(voxels)) if voxels else None
    out = []
    for i in placed:
        for j in placed:
            if j <= i or (i, j) in joined:
                continue
            found = _from_graph(fine, i, j, poses, tolerance, min_fitness)
            if found is None:
                continue
            T, in_j, in_i, fitness = found
            out.append(Edge(i, j, T, fitness, True, edge_information(in_j, in_i, REFINE_INLIER_VOXELS * fine.fine_voxel,
                                                                 1.0, optimizer),
                            loop=abs(i - j) != 1, voxel_size=voxel, graph=True))
    return out
