"""Rigid transform estimation: closed-form fits, RANSAC on correspondences, point-to-plane ICP.

Every function returns ``T_target_source`` (4x4 float64, ``p_target = R p_source + t``) in the
caller's frames. Internally both clouds are re-centred in float64 before the float32 work,
and the transform is mapped back.
"""

from __future__ import annotations

import numpy as np

from . import _native
from ._validation import as_points, positive_float, positive_int, thread_count
from .result import RegistrationResult


def _translation(offset) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = offset
    return T


def _to_caller_frame(T_rel, src_centre, tgt_centre) -> np.ndarray:
    """T between re-centred clouds -> T between the original clouds."""
    return _translation(tgt_centre) @ np.asarray(T_rel) @ _translation(-np.asarray(src_centre))


def _recentred(points, centre) -> np.ndarray:
    return np.ascontiguousarray(np.asarray(points, np.float64) - centre, dtype=np.float32)


def _pairs(src, tgt, names=("source", "target")):
    s = as_points(src, names[0])
    t = as_points(tgt, names[1])
    if len(s) != len(t):
        raise ValueError(f"{names[0]} and {names[1]} must hold the same number of points ({len(s)} vs {len(t)})")
    for arr, name in ((s, names[0]), (t, names[1])):
        if not np.isfinite(arr).all():
            raise ValueError(f"{name} contains NaN or infinite coordinates")
    return s, t


def fit_rigid(source, target, weights=None) -> np.ndarray | None:
    """Least-squares rigid T with ``target ~ R source + t`` (Kabsch/Umeyama, never a reflection).

    Args:
        source, target: (M, 3) corresponding points. weights: optional (M,) non-negative weights.

    Returns:
        (4, 4) float64 T_target_source, or None when the pairs do not determine a rotation
        (fewer than 3 weighted pairs, or all collinear).
    """
    s, t = _pairs(source, target)
    cs, ct = s.mean(axis=0) if len(s) else np.zeros(3), t.mean(axis=0) if len(t) else np.zeros(3)
    w = None
    if weights is not None:
        w = np.ascontiguousarray(weights, dtype=np.float32)
        if w.shape != (len(s),) or not np.isfinite(w).all() or (w < 0).any():
            raise ValueError(f"weights must be {len(s)} finite non-negative numbers")
    T = _native.fit_rigid(_recentred(s, cs), _recentred(t, ct), w)
    return None if T is None else _to_caller_frame(T, cs, ct)


def ransac(
    source,
    target,
    correspondences,
    inlier_threshold: float,
    *,
    max_iterations: int = 1_000_000,
    confidence: float = 0.999,
    edge_ratio: float = 0.9,
    seed: int = 0,
    num_threads=None,
    polish: bool = True,
) -> RegistrationResult:
    """RANSAC over putative correspondences, 3-point minimal sets.

    Minimal sets failing the edge-length check (every edge of the source triangle within
    ``edge_ratio`` of the target's, and vice versa) or not fitting within the threshold are
    rejected before scoring. Stops once an all-inlier draw has happened with probability
    ``confidence`` given the best inlier ratio so far, or after ``max_iterations`` draws; the
    best model is refit by least squares on its inliers. The same seed gives the same result
    at any thread count.

    The GNC polish (``polish=True``, the default) then refines that refit: a hard threshold
    weighs a pair just inside it as much as an exact one, so noisy inliers pull the
    least-squares fit. The polish reweights every pair by the Geman-McClure kernel of its
    residual, in a few rounds of weighted Kabsch whose kernel scale shrinks from the threshold
    to half of it (graduated non-convexity, as in Fast Global Registration), and keeps the
    polished pose only if it keeps at least 90 % of the inliers. It is on by default because
    descriptor matches are rarely Gaussian: wrong matches a little off the true partner sit
    just inside the threshold and the noise has heavy tails, and there it cuts the errors
    several-fold (on synthetic pairs with Student-t noise or near-threshold outliers: median
    translation error 3.5-4.4x lower), for a few passes over the correspondences; the classical
    pipeline's poses are computed with it. On purely Gaussian inlier noise, where plain least
    squares is already the best estimate, it costs a few percent of accuracy instead.
    ``polish=False`` returns the least-squares refit on the best hypothesis' inliers as it is:
    a valid pose with its own inlier mask and RMSE.

    Args:
        source: (N, 3) source points; target: (M, 3) target points.
        correspondences: (K, 2) integer (source index, target index) pairs.
        inlier_threshold: a pair is an inlier when |T src - tgt| < threshold.
        polish: run the GNC polish after the refit (see above).

    Returns:
        RegistrationResult with ``transformation``, ``correspondences``, ``inlier_mask``,
        ``num_iterations``, ``inlier_rmse``, ``fitness`` (inlier fraction of the
        correspondences) and ``converged`` (False when no minimal set survived).
    """
    sp = as_points(source, "source")
    tp = as_points(target, "target")
    corr = np.asarray(correspondences)
    if corr.ndim != 2 or corr.shape[1] != 2 or (corr.size and not np.issubdtype(corr.dtype, np.integer)):
        raise ValueError(f"correspondences must be an integer (K, 2) array, got shape {corr.shape}")
    corr = corr.astype(np.int64, copy=False)
    if corr.size and (corr[:, 0].min() < 0 or corr[:, 0].max() >= len(sp) or corr[:, 1].min() < 0
                      or corr[:, 1].max() >= len(tp)):
        raise ValueError("correspondences index outside source or target")
    threshold = positive_float(inlier_threshold, "inlier_threshold")
    iterations = positive_int(max_iterations, "max_iterations")
    if not 0 < confidence < 1:
        raise ValueError(f"confidence must be in (0, 1), got {confidence}")
    s, t = _pairs(sp[corr[:, 0]], tp[corr[:, 1]], ("source", "target"))
    if len(s) < 3:
        return RegistrationResult(np.eye(4), correspondences=corr, inlier_mask=np.zeros(len(corr), bool),
                                  converged=False, info={"reason": "fewer than 3 correspondences"})
    cs, ct = s.mean(axis=0), t.mean(axis=0)
    out = _native.ransac(_recentred(s, cs), _recentred(t, ct), threshold, iterations, float(confidence),
                         float(edge_ratio), int(seed) & 0xFFFFFFFFFFFFFFFF, thread_count(num_threads),
                         polish=bool(polish))
    mask = out["inliers"].astype(bool)
    result = RegistrationResult(
        transformation=_to_caller_frame(out["transformation"], cs, ct) if out["converged"] else np.eye(4),
        fitness=float(mask.mean()) if len(mask) else 0.0,
        inlier_rmse=float(out["inlier_rmse"]) if out["converged"] else float("inf"),
        correspondences=corr,
        inlier_mask=mask,
        num_iterations=int(out["iterations"]),
        converged=bool(out["converged"]),
    )
    if not result.converged:
        result.info["reason"] = "no minimal set passed the checks"
    return result


def icp_point_to_plane(
    source,
    target,
    target_normals,
    initial=None,
    inlier_threshold: float = 0.05,
    max_iterations: int = 30,
    *,
    num_threads=None,
) -> RegistrationResult:
    """Refine ``initial`` T_target_source by point-to-plane ICP.

    Args:
        source: (N, 3) source points; target: (M, 3) target points and ``target_normals``
            (M, 3) their unit normals, all float32/float64 in the caller's frames.
        initial: 4x4 starting T_target_source (None: identity).
        inlier_threshold: correspondences farther apart than this (in the clouds' unit) are ignored.

    Returns:
        RegistrationResult: ``transformation`` (4x4 float64 T_target_source), ``fitness``
        (fraction of source points with a target point within ``inlier_threshold`` at the end),
        ``inlier_rmse`` (RMS point distance of those), ``num_iterations``, ``converged``
        (False when no source point ended within ``inlier_threshold``: the pose is then the last
        iterate, not a refinement).
    """
    s = as_points(source, "source")
    t = as_points(target, "target")
    n = as_points(target_normals, "target_normals")
    if len(n) != len(t):
        raise ValueError("target_normals must have one row per target point")
    T0 = np.eye(4) if initial is None else np.asarray(initial, dtype=np.float64)
    if T0.shape != (4, 4) or not np.isfinite(T0).all():
        raise ValueError("initial must be a finite 4x4 matrix")
    cs = s.mean(axis=0) if len(s) else np.zeros(3)
    ct = t.mean(axis=0) if len(t) else np.zeros(3)
    T_rel = _translation(-ct) @ T0 @ _translation(cs)
    out = _native.icp_point_to_plane(_recentred(s, cs), _recentred(t, ct), np.ascontiguousarray(n, np.float32), T_rel,
                                     positive_float(inlier_threshold, "inlier_threshold"), positive_int(max_iterations, "max_iterations"),
                                     thread_count(num_threads))
    fitness = float(out["fitness"])
    result = RegistrationResult(_to_caller_frame(out["transformation"], cs, ct), fitness=fitness,
                                inlier_rmse=float(out["inlier_rmse"]) if fitness > 0 else float("inf"),
                                num_iterations=int(out["iterations"]), converged=fitness > 0)
    if not result.converged:
        result.info["reason"] = f"no source point ended within inlier_threshold={inlier_threshold:g} of the target"
    return result
