"""A block's placement judged on the whole scene: what the candidates and the ambiguity judgement share.

Both :mod:`.candidates` (clouds a solve left unplaced) and :mod:`.ambiguity` (placed blocks whose
trusted edges disagree) weigh *hypotheses* of where a block of clouds lies in cloud 0's frame (an
edge's pose, its recorded symmetric rivals, the solve's own placement). Each hypothesis is settled
by ICP of the whole block on every placed cloud outside it at once (:class:`Scene`), which also
measures how well the block *coincides* with them; the settled placements are grouped by
agreement within the residual tolerance (:func:`clusters`), and the best must coincide
``DECISIVE_MARGIN`` times better than every other distinct placement to win.

Frames: ``poses`` (n, 4, 4) float64 ``T_0_k`` with NaN rows for clouds not placed; a block's
``chained`` maps each member to ``T_anchor_member`` (its anchor the lowest member); a placement
is ``T_0_anchor``.
"""

from __future__ import annotations

import numpy as np

from ..geometry import knn
from ..transforms import apply, invert, relative_rotation_error, relative_translation_error
from .edges import INLIER_VOXELS
from .information import inlier_points
from .refine import REFINE_INLIER_VOXELS, REFINE_ITERATIONS, FineClouds, is_placed
from .result import Edge

__all__ = ["Scene", "agree", "clusters", "from_placement", "working_voxel_size", "is_placed",
           "SETTLE_VOXELS", "DECISIVE_MARGIN"]

# The first settling step's correspondence distance, in working voxels: a global registration's
# pose sits within its inlier distance (1.5 voxels) of the surfaces it found.
SETTLE_VOXELS = INLIER_VOXELS
# The scene settling's first step, in working voxels: the agreement tolerance (solve.py's
# TRANSLATION_TOLERANCE_VOXELS), so that hypotheses that agree converge to one placement.
SCENE_SETTLE_VOXELS = 4.0
SCENE_ITERATIONS = 15  # per step of the scene settling (its three steps move a placement a few voxels)
# The winning placement must coincide this many times better than any other distinct placement.
DECISIVE_MARGIN = 1.1
SCENE_SAMPLE = 1000  # points per cloud in the scene settling and its coincidence (speed: a share, not a count)


def working_voxel_size(edges, fine: FineClouds) -> float:
    """The registrations' working voxel (the median of the edges'), or the fine one without any."""
    voxels = [e.voxel_size for e in edges if e.voxel_size]
    return float(np.median(voxels)) if voxels else fine.fine_voxel


def agree(A, B, tolerance) -> tuple[bool, float, float]:
    """Whether two anchor poses ``T_0_anchor`` agree within ``tolerance`` (degrees, distance): the
    motion between them, in the anchor's frame, and its rotation (degrees) and translation."""
    motion = invert(A) @ B
    rotation = float(relative_rotation_error(motion[:3, :3], np.eye(3)))
    translation = float(relative_translation_error(motion[:3, 3], np.zeros(3)))
    return rotation <= tolerance[0] and translation <= tolerance[1], rotation, translation


def _sample(points):
    return points[:: max(1, len(points) // SCENE_SAMPLE)]


class Scene:
    """The placed clouds merged in cloud 0's frame (sampled, with normals), to settle and judge a
    block's placement on all of them at once.

    ``tolerance`` (degrees, distance), the residual tolerance: a start that agrees within it with
    one already settled for the same block is not settled again (the first step's capture range
    is that tolerance, so both converge to one placement; a symmetric room's edges give the same
    few turned placements many times over: an eleven-scan block had 23 hypotheses).
    """

    def __init__(self, fine: FineClouds, poses, working_voxel: float, tolerance: tuple[float, float]):
        placed = [k for k in range(len(poses)) if is_placed(poses, k)]
        self.fine, self.working_voxel, self.tolerance = fine, working_voxel, tolerance
        self.points = np.concatenate([apply(poses[k], _sample(fine[k][0])) for k in placed])
        self.normals = np.concatenate([_sample(fine[k][1]) @ poses[k][:3, :3].T for k in placed])
        self.settled: dict[tuple, list] = {}  # block members -> [(start, result)]
        self.icp_runs = 0

    def settle(self, members, chained, anchor_pose):
        """(T_0_anchor settled by ICP of the whole block onto the placed clouds, the share of
        the block's points within the fine distance there: its coincidence), or None."""
        done = self.settled.setdefault(tuple(members), [])
        for start, result in done:
            if agree(start, anchor_pose, self.tolerance)[0]:
                return result
        result = self._settle(members, chained, anchor_pose)
        done.append((np.asarray(anchor_pose, dtype=np.float64), result))
        return result

    def _settle(self, members, chained, anchor_pose):
        from ..estimation import icp_point_to_plane

        self.icp_runs += 1
        block = np.concatenate([apply(chained[m], _sample(self.fine[m][0])) for m in members])
        T, sigma = anchor_pose, REFINE_INLIER_VOXELS * self.fine.fine_voxel
        for distance in (SCENE_SETTLE_VOXELS * self.working_voxel, SETTLE_VOXELS * self.working_voxel, sigma):
            icp = icp_point_to_plane(block, self.points, self.normals, T, inlier_threshold=distance,
                                     max_iterations=SCENE_ITERATIONS, num_threads=self.fine.num_threads)
            if not icp.converged:
                return None
            T = icp.transformation
        # both ways: a block far larger than the placed clouds (or smaller) is judged on the
        # side that must lie on the other's surfaces
        _, back = knn(self.points, apply(T, block), 1)
        return T, max(float(icp.fitness), float(np.mean(back[:, 0] <= sigma)))


def clusters(items, tolerance) -> list[tuple[tuple, dict]]:
    """The distinct placements of ``items`` [(edge or None, hypothesis index, T_0_anchor,
    coincidence)], best coincidence first: [(its best item, {edge id: that edge's best agreeing
    item})], each item in the first cluster whose best item it agrees with."""
    out = []
    for item in sorted(items, key=lambda it: -it[3]):
        for seed, members in out:
            if agree(seed[2], item[2], tolerance)[0]:
                members.setdefault(id(item[0]), item)
                break
        else:
            out.append((item, {id(item[0]): item}))
    return out


def from_placement(fine: FineClouds, e: Edge, start: np.ndarray):
    """The edge's T_i_j by ICP at the fine distance from the placement's ``start`` (the start
    itself where ICP fails), its inliers (in_j, in_i) and the ICP's fitness."""
    from ..estimation import icp_point_to_plane

    sigma = REFINE_INLIER_VOXELS * fine.fine_voxel
    (source, _), (target, normals) = fine[e.j], fine[e.i]
    icp = icp_point_to_plane(source, target, normals, start, inlier_threshold=sigma,
                             max_iterations=REFINE_ITERATIONS, num_threads=fine.num_threads)
    T = icp.transformation if icp.converged else start
    return T, inlier_points(source, target, T, sigma), float(icp.fitness)
