"""A block's placement judged on the whole scene: what the candidates and the ambiguity judgement share.

Both :mod:`.candidates` (clouds a solve left unplaced) and :mod:`.ambiguity` (placed blocks whose
trusted edges disagree) weigh *hypotheses* of where a block of clouds lies in cloud 0's frame (an
edge's pose, its recorded symmetric rivals, the solve's own placement). Each hypothesis is settled
by ICP of the whole block on every placed cloud outside it at once (:class:`Scene`), which also
measures how well the block *coincides* with them; the settled placements are grouped by
agreement within the residual tolerance (:func:`clusters`) and ranked by their *support* on the
scene (:meth:`Scene.rank`): the coincidence less what the free space says against them, and the
best must have ``DECISIVE_MARGIN`` times the support of every other distinct placement to win.
For clouds in acquisition order, the placements with fewer jumps in the sensor's path rank
first (:mod:`.continuity`), and one that jumps is no rival of one that keeps the path whole.

Coincidence alone favours the wrong placement of a block that overlaps the rest a little: a
symmetric room turned by 90 degrees lays the block's walls on the rest's well-covered walls (on
round 5's fresh room 30203 scans 8-11 coincided 0.20 turned against 0.08 right). What the turn
cannot fake is the free space: the sensors of the rest saw empty the space where the turned
block's far walls land (5.1 % of the observed points there, 0 % at the right placement). The
two are weighed as the pairwise verification weighs them (:data:`FREE_SPACE_WEIGHT`).

Frames: ``poses`` (n, 4, 4) float64 ``T_0_k`` with NaN rows for clouds not placed; a block's
``chained`` maps each member to ``T_anchor_member`` (its anchor the lowest member); a placement
is ``T_0_anchor``.
"""

from __future__ import annotations

import numpy as np

from .. import negative_evidence
from ..geometry import knn
from ..transforms import apply, invert, relative_rotation_error, relative_translation_error
from .continuity import boundary_jumps
from .edges import INLIER_VOXELS
from .refine import REFINE_INLIER_VOXELS, FineClouds, fine_icp, fine_inliers, is_placed
from .result import Edge

__all__ = ["Scene", "agree", "clusters", "from_placement", "working_voxel_size", "is_placed", "support_text", "wins",
           "path_witness",
           "SETTLE_VOXELS", "DECISIVE_MARGIN", "FREE_SPACE_WEIGHT"]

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
# A placement's support is its coincidence less this times its share of observed points in
# seen-empty space: the verification's fitted log-odds per unit of each, as SCORE_MODEL's geometry
# factor weighed them when the multiway judgement was designed and measured (issue 29 rounds 5-8:
# -59.177 / 21.983). Fixed, not read from SCORE_MODEL: a refit of the pairwise score must not
# silently change the scene's judgement, which its own fresh sets measured.
FREE_SPACE_WEIGHT = 59.177 / 21.983
# The free-space test's distance, in working voxels: the pairwise verification's inlier distance.
FREE_SPACE_VOXELS = INLIER_VOXELS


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


def _sample(points, count: int = SCENE_SAMPLE):
    """About ``count`` of the points, evenly strided (deterministic)."""
    return points[:: max(1, len(points) // count)]


class Scene:
    """The placed clouds merged in cloud 0's frame (sampled, with normals), to settle and judge a
    block's placement on all of them at once.

    ``tolerance`` (degrees, distance), the residual tolerance: a start that agrees within it with
    one already settled for the same block is not settled again (the first step's capture range
    is that tolerance, so both converge to one placement; a symmetric room's edges give the same
    few turned placements many times over: an eleven-scan block had 23 hypotheses).
    """

    def __init__(self, fine: FineClouds, poses, working_voxel: float, tolerance: tuple[float, float],
                 ordered: bool = True):
        placed = [k for k in range(len(poses)) if is_placed(poses, k)]
        self.fine, self.working_voxel, self.tolerance, self.ordered = fine, working_voxel, tolerance, ordered
        self.poses, self.placed = poses, placed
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
        block = self._block(members, chained)
        T, sigma = anchor_pose, REFINE_INLIER_VOXELS * self.fine.fine_voxel
        for distance in (SCENE_SETTLE_VOXELS * self.working_voxel, SETTLE_VOXELS * self.working_voxel, sigma):
            icp = icp_point_to_plane(block, self.points, self.normals, T, inlier_threshold=distance,
                                     max_iterations=SCENE_ITERATIONS, num_threads=self.fine.num_threads)
            if not icp.converged:
                return None
            T = icp.transformation
        # both ways: a block far larger than the placed clouds (or smaller) is judged on the
        # side that must lie on the other's surfaces
        return T, max(float(icp.fitness), self._share_near(self.points, apply(T, block)))

    def _share_near(self, points, others) -> float:
        """The share of ``points`` within the fine distance of ``others`` (both in cloud 0's frame)."""
        _, distance = knn(points, others, 1)
        return float(np.mean(distance[:, 0] <= REFINE_INLIER_VOXELS * self.fine.fine_voxel))

    def coincidence(self, members, chained, anchor_pose) -> float:
        """The block's coincidence at ``anchor_pose`` as it is, not settled: as :meth:`settle`
        measures it, both ways (the block's points near the placed clouds, theirs near it)."""
        block = apply(anchor_pose, self._block(members, chained))
        return max(self._share_near(block, self.points), self._share_near(self.points, block))

    def _block(self, members, chained):
        """The block's sampled points in its anchor's frame."""
        return np.concatenate([apply(chained[m], _sample(self.fine[m][0])) for m in members])

    def free_space(self, members, chained, placements) -> list[float]:
        """For each placement ``T_0_anchor`` of the block: the share of the observed points that
        land in space a sensor saw empty, pooled over both ways (the block's points in each placed
        cloud's seen-empty space, the placed clouds' points in each block cloud's); 0 where fewer
        than ``negative_evidence.MIN_OBSERVED`` are observed. Each cloud's sensor is its frame's
        origin (:func:`gcnet.negative_evidence.sensor_viewpoint`; a cloud without one is no reference)."""
        threshold = FREE_SPACE_VOXELS * self.working_voxel
        block = _sample(self._block(members, chained), negative_evidence.FREE_SPACE_SAMPLES)
        rest = _sample(self.points, negative_evidence.FREE_SPACE_SAMPLES)  # cloud 0's frame
        counts = np.zeros((len(placements), 2))
        for k, inside in [(k, False) for k in self.placed] + [(m, True) for m in members]:
            reference = self.fine[k][0]
            viewpoint = negative_evidence.sensor_viewpoint(reference)
            if viewpoint is None:
                continue
            if inside:  # the placed clouds into block cloud k's frame: inv(T_0_anchor @ T_anchor_k)
                sets = [apply(invert(T @ chained[k]), rest) for T in placements]
            else:  # the block into placed cloud k's frame: inv(T_0_k) @ T_0_anchor
                sets = [apply(invert(self.poses[k]) @ T, block) for T in placements]
            counts += negative_evidence.free_space_counts(sets, reference, viewpoint, threshold)
        return [float(v / o) if o >= negative_evidence.MIN_OBSERVED else 0.0 for v, o in counts]

    def rank(self, groups, members, chained) -> list[tuple[tuple, dict, float, float, int]]:
        """The distinct placements of :func:`clusters`, fewest jumps in the sensor's path first
        (:mod:`.continuity`, for clouds in acquisition order), then best support: [(seed item
        with its support in place of its coincidence, {edge id: item}, coincidence, free-space
        share, jumps)]."""
        placements = [seed[2] for seed, _ in groups]
        free = self.free_space(members, chained, placements) if len(groups) > 1 else [0.0]
        jumps = (boundary_jumps(self.poses, members, chained, placements, self.tolerance[1])
                 if self.ordered else [0] * len(groups))  # one placement alone may break the path too
        ranked = [((seed[0], seed[1], seed[2], seed[3] - FREE_SPACE_WEIGHT * f), agreeing, seed[3], f, j)
                  for (seed, agreeing), f, j in zip(groups, free, jumps)]
        return sorted(ranked, key=lambda r: (r[4], -r[0][3]))


def support_text(ranked_entry) -> str:
    """A ranked placement's support on the scene, in words."""
    seed, _, coincidence, free, jumps = ranked_entry
    path = f", {jumps} jump{'s' if jumps != 1 else ''} in the sensor's path" if jumps else ""
    return (f"support {seed[3]:.2f} (coincidence {coincidence:.2f} with the other placed clouds, "
            f"{100 * free:.1f} % of the observed points in seen-empty space{path})")


def wins(ranked) -> tuple[bool, float]:
    """(whether the best placement of :meth:`Scene.rank` clearly wins, the next one's support):
    a positive support ``DECISIVE_MARGIN`` times every other's; where the best keeps the
    sensor's path whole (no jump), one that breaks it is no rival: the path says it is wrong."""
    rivals = [r[0][3] for r in ranked[1:] if ranked[0][4] > 0 or r[4] == 0]
    runner_up = max(rivals, default=0.0)
    return ranked[0][0][3] > 0 and ranked[0][0][3] >= DECISIVE_MARGIN * max(runner_up, 0.0), runner_up


def path_witness(ranked) -> bool:
    """Whether the sensor's path backs the best placement of :meth:`Scene.rank` as a second
    witness: it alone keeps the path whole (no jump), and every other distinct one breaks it."""
    return len(ranked) > 1 and ranked[0][4] == 0 and all(r[4] > 0 for r in ranked[1:])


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
    icp = fine_icp(fine, e.i, e.j, start)
    T = icp.transformation if icp.converged else start
    return T, fine_inliers(fine, e.i, e.j, T), float(icp.fitness)
