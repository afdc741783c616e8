"""Pose-graph optimisation behind one small interface: GTSAM or Open3D, never a home-made solver.

``optimize(n, initial, constraints, optimizer=...)`` takes node poses ``T_0_i`` (initial
values) and constraints ``(i, j, T_i_j, information (6, 6), loop)`` and returns the optimised
(n, 4, 4) poses with node 0 held fixed. The two back ends:

* ``"gtsam"`` (the ``multiway`` extra): ``BetweenFactorPose3`` per constraint with a robust
  noise model (Cauchy kernel over the edge's Gaussian information), a prior pinning node 0,
  Levenberg-Marquardt. GTSAM's Pose3 tangent is (rotation, translation) in the body frame, so
  the information is the one of :func:`gcnet.multiway.information.information_matrix` computed
  on the points in frame j;
* ``"open3d"`` (the ``open3d`` extra): Open3D's ``PoseGraph`` and ``global_optimization`` with
  Levenberg-Marquardt and its line process on the loop closures (the multiway tutorial's
  pipeline); its edges' information is in frame i (Open3D perturbs on the left) and on the
  tutorial's scale (the plain sum over the inliers).

Each returns poses only; which constraints to trust is decided by the caller
(:mod:`gcnet.multiway.solve`), from the residuals.
"""

from __future__ import annotations

import numpy as np

__all__ = ["OPTIMIZERS", "optimize", "information_frame"]

OPTIMIZERS = ("gtsam", "open3d")
# The Cauchy kernel's scale on the whitened error: an edge's information is already scaled so
# that a right edge's whitened error is about 1 (see information.py).
CAUCHY_SCALE = 1.0


def information_frame(optimizer: str) -> str:
    """Which cloud's frame an edge's information is expressed in: "j" (GTSAM) or "i" (Open3D)."""
    return {"gtsam": "j", "open3d": "i"}[_check(optimizer)]


def _check(optimizer) -> str:
    if optimizer not in OPTIMIZERS:
        raise ValueError(f"optimizer must be one of {', '.join(OPTIMIZERS)}, got {optimizer!r}")
    return optimizer


def optimize(n: int, initial: np.ndarray, constraints, optimizer: str = "gtsam",
             nodes=None, distance: float = 1.0) -> np.ndarray:
    """Optimise a pose graph.

    Args:
        n: number of nodes (clouds).
        initial: (n, 4, 4) float64 initial ``T_0_i`` (rows of nodes not in ``nodes`` ignored).
        constraints: iterable of ``(i, j, T_i_j (4, 4), information (6, 6), loop: bool)``.
        optimizer: "gtsam" or "open3d".
        nodes: the node indices to optimise (default all); 0 must be among them.
        distance: Open3D's ``max_correspondence_distance`` (the edges' inlier distance, which
            its line process weighs residuals against, as in its tutorial); GTSAM ignores it.

    Returns:
        (n, 4, 4) float64 optimised ``T_0_i``, ``poses[0]`` the identity; rows of other nodes NaN.
    """
    _check(optimizer)
    nodes = sorted(range(n) if nodes is None else set(nodes))
    constraints = list(constraints)
    poses = np.full((n, 4, 4), np.nan)
    initial = np.asarray(initial, dtype=np.float64)
    poses[nodes] = _gtsam(nodes, initial, constraints) if optimizer == "gtsam" else \
        _open3d(nodes, initial, constraints, distance)
    poses[0] = np.eye(4)
    return poses


def _gtsam(nodes, initial, constraints) -> np.ndarray:
    from ..extras import require

    gtsam = require("multiway", "register_multiway(optimizer='gtsam')")
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for k in nodes:
        values.insert(k, gtsam.Pose3(_orthonormal(initial[k])))
    graph.add(gtsam.PriorFactorPose3(0, gtsam.Pose3(), gtsam.noiseModel.Isotropic.Sigma(6, 1e-6)))
    for i, j, T, information, _loop in constraints:
        gaussian = gtsam.noiseModel.Gaussian.Information(_symmetric(information))
        robust = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Cauchy.Create(CAUCHY_SCALE), gaussian)
        graph.add(gtsam.BetweenFactorPose3(i, j, gtsam.Pose3(_orthonormal(T)), robust))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(100)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    return np.stack([result.atPose3(k).matrix() for k in nodes])


def _open3d(nodes, initial, constraints, distance: float) -> np.ndarray:
    from ..extras import require

    o3d = require("open3d", "register_multiway(optimizer='open3d')")
    index = {k: m for m, k in enumerate(nodes)}
    graph = o3d.pipelines.registration.PoseGraph()
    for k in nodes:
        graph.nodes.append(o3d.pipelines.registration.PoseGraphNode(_orthonormal(initial[k])))
    for i, j, T, information, loop in constraints:
        # Open3D's edge (source, target, T_target_source): node j's points into node i's frame.
        graph.edges.append(o3d.pipelines.registration.PoseGraphEdge(
            index[j], index[i], _orthonormal(T), _symmetric(information), uncertain=bool(loop)))
    option = o3d.pipelines.registration.GlobalOptimizationOption(
        max_correspondence_distance=float(distance), edge_prune_threshold=0.25, preference_loop_closure=1.0, reference_node=0)
    with _quiet(o3d):
        o3d.pipelines.registration.global_optimization(
            graph, o3d.pipelines.registration.GlobalOptimizationLevenbergMarquardt(),
            o3d.pipelines.registration.GlobalOptimizationConvergenceCriteria(), option)
    return np.stack([np.asarray(graph.nodes[index[k]].pose) for k in nodes])


class _quiet:
    """Open3D's optimiser logs to stdout; library code prints nothing there."""

    def __init__(self, o3d):
        self.o3d = o3d

    def __enter__(self):
        self.level = self.o3d.utility.get_verbosity_level()
        self.o3d.utility.set_verbosity_level(self.o3d.utility.VerbosityLevel.Error)

    def __exit__(self, *exc):
        self.o3d.utility.set_verbosity_level(self.level)
        return False


def _symmetric(information) -> np.ndarray:
    information = np.asarray(information, dtype=np.float64)
    return 0.5 * (information + information.T)


def _orthonormal(T) -> np.ndarray:
    """The pose with its rotation projected onto SO(3) (GTSAM checks rotations strictly)."""
    T = np.array(T, dtype=np.float64)
    u, _, vt = np.linalg.svd(T[:3, :3])
    R = u @ vt
    if np.linalg.det(R) < 0:
        u[:, -1] *= -1
        R = u @ vt
    T[:3, :3], T[3] = R, (0.0, 0.0, 0.0, 1.0)
    return T
