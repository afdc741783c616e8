"""What a multiway registration returns: its edges and its placed clouds."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["Edge", "MultiwayResult"]


@dataclass
class Edge:
    """One registered pair of a multiway registration.

    Attributes:
        i, j: cloud indices; ``pose`` is ``T_i_j`` (4, 4) float64: cloud j's points into
            cloud i's frame (``register(clouds[j], clouds[i]).transformation``).
        score: the pairwise verification score in [0, 1]; converged: the pairwise verdict.
        information: (6, 6) float64 information matrix in the optimiser's frame, or None
            (too few inliers: no constraint).
        loop: not a neighbour in the sequence (``|i - j| != 1``): a loop closure (Open3D's
            line process treats these as uncertain).
        voxel_size: the pairwise registration's working voxel (the clouds' unit), or None.
        status: "used" (a constraint of the final graph) or "rejected"; reason: why rejected;
        registration_reason: the pairwise registration's own reason (why it did not converge),
            or None.
        residual_rotation (degrees), residual_translation (the clouds' unit): between the
            edge's pose and the optimised poses; NaN if a cloud of the edge was not placed.
        seconds: the pairwise registration's wall time.
        graph: a graph-seeded edge (:func:`gcnet.multiway.refine.graph_edges`): no registration
            of its own but point-to-plane ICP from the optimised poses; its ``score`` is that ICP's
            fitness, not a verification score.
        pairwise_pose: the pairwise registration's ``T_i_j`` when the graph-seeded refinement
            (:mod:`gcnet.multiway.refine`) or a confirmed candidate (:mod:`gcnet.multiway.candidates`)
            replaced ``pose``; else None (``pose`` is the pairwise one).
        rivals: the symmetric rivals the pairwise verification judged (``T_i_j`` each, (4, 4)
            float64, unsettled): what else the pair's scene could mean.
        candidate: an untrusted edge the graph confirmed (:mod:`gcnet.multiway.candidates`): why, else None.
        scene: the edge whose placement of a block the whole scene chose among the disagreeing
            ones (:mod:`gcnet.multiway.ambiguity`): why, else None.
        excluded: why the whole scene's judgement of a block took this trusted edge out of the
            graph (it disagrees with the placement chosen, or no placement clearly won), else None.
    """

    i: int
    j: int
    pose: np.ndarray
    score: float
    converged: bool
    information: np.ndarray | None = None
    loop: bool = False
    voxel_size: float | None = None
    status: str = "used"
    reason: str | None = None
    registration_reason: str | None = None
    residual_rotation: float = float("nan")
    residual_translation: float = float("nan")
    seconds: float = 0.0
    information_seconds: float = 0.0
    pairwise_pose: np.ndarray | None = None
    graph: bool = False
    rivals: list = field(default_factory=list)
    candidate: str | None = None
    scene: str | None = None
    excluded: str | None = None

    def to_dict(self) -> dict:
        return {"i": self.i, "j": self.j, "pose": self.pose.tolist(), "score": float(self.score),
                "converged": bool(self.converged), "loop": bool(self.loop), "status": self.status,
                "reason": self.reason, "registration_reason": self.registration_reason,
                "residual_rotation": _num(self.residual_rotation),
                "residual_translation": _num(self.residual_translation), "seconds": float(self.seconds),
                "graph": self.graph, "pairwise_pose": None if self.pairwise_pose is None else self.pairwise_pose.tolist(),
                "rivals": [np.asarray(r).tolist() for r in self.rivals], "candidate": self.candidate,
                "scene": self.scene, "excluded": self.excluded}


def _num(value: float):
    return float(value) if np.isfinite(value) else None


@dataclass
class MultiwayResult:
    """The clouds of a multiway registration in cloud 0's frame.

    Attributes:
        poses: (n, 4, 4) float64, ``poses[i] = T_0_i`` maps cloud i's points into cloud 0's
            frame; ``poses[0]`` the identity; NaN for a cloud not placed.
        placed: (n,) bool.
        edges: every registered :class:`Edge`, used and rejected (``used_edges`` /
            ``rejected_edges``), each with its score, residual and reason.
        unplaced: {cloud index: why it could not be placed}.
        timings: seconds: "pairwise" (the registrations), "information" (the edges' information
            matrices), "candidates" (judging ambiguous blocks on the whole scene, settling and
            confirming the candidate edges into unplaced clouds, when the refinement runs),
            "refinement" (the graph-seeded refinement, when run),
            "optimisation" (graph building, optimisation and edge switching; every solve), "total".
        optimizer: "gtsam" or "open3d"; min_score: the trust threshold;
        tolerance: (degrees, distance) beyond which an edge's residual switched it off.
        refined: how many edges the graph-seeded refinement replaced (0: none, or not run);
        graph_edges: how many graph-seeded edges it added.
    """

    poses: np.ndarray
    placed: np.ndarray
    edges: list = field(default_factory=list)
    unplaced: dict = field(default_factory=dict)
    timings: dict = field(default_factory=dict)
    optimizer: str = "gtsam"
    min_score: float = 0.5
    tolerance: tuple = (5.0, float("nan"))
    refined: int = 0
    graph_edges: int = 0

    @property
    def used_edges(self) -> list:
        return [e for e in self.edges if e.status == "used"]

    @property
    def confirmed_candidates(self) -> list:
        """The used edges that the pairwise verification did not trust and the graph confirmed
        (``Edge.candidate`` says why: :mod:`gcnet.multiway.candidates`)."""
        return [e for e in self.edges if e.candidate and e.status == "used"]

    @property
    def rejected_edges(self) -> list:
        return [e for e in self.edges if e.status == "rejected"]

    def __repr__(self) -> str:
        n = len(self.poses)
        return (f"MultiwayResult({int(self.placed.sum())} of {n} clouds placed, {len(self.used_edges)} edges used, "
                f"{len(self.rejected_edges)} rejected, {self.timings.get('total', float('nan')):.2f} s)")

    def to_dict(self) -> dict:
        return {"poses": [p.tolist() if np.isfinite(p).all() else None for p in self.poses],
                "placed": self.placed.tolist(), "edges": [e.to_dict() for e in self.edges],
                "unplaced": {str(k): v for k, v in self.unplaced.items()}, "timings": dict(self.timings),
                "optimizer": self.optimizer, "min_score": self.min_score, "tolerance": list(self.tolerance),
                "refined": self.refined, "graph_edges": self.graph_edges}
