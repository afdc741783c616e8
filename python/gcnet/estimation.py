"""Rigid transform estimation: closed-form fits, RANSAC on correspondences, point-to-plane ICP.

Every function returns ``T_target_source`` (4x4 float64, ``p_target = R p_source + t``) in the
caller's frames. Internally both clouds are re-centred in float64 before the float32 work,
and the transform is mapped back; coordinates farther than 1e12 from their cloud's centre
(which float32 cannot square) are refused with an error naming the argument.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from . import _native
from ._validation import (
    as_array,
    as_finite_points,
    as_normals,
    as_points,
    positive_int,
    power_of_two_scale,
    radius,
    recentred_float32,
    thread_count,
    unit_interval,
)
from ._validation import seed as checked_seed
from .result import RegistrationResult
from .transforms import as_transform


@dataclass(frozen=True)
class RansacSettings:
    """The native RANSAC's settings (:func:`ransac`); its defaults are written here once (and
    once in C++, ``RansacParams`` in csrc/gcnet/registration/ransac.hpp), and every method that
    runs it takes them from here."""

    max_iterations: int = 1_000_000  # minimal sets drawn at most
    confidence: float = 0.999  # stop once an all-inlier draw is this likely to have happened
    edge_ratio: float = 0.9  # edge-length consistency of a minimal set
    polish: bool = True  # GNC polish of the least-squares refit


RANSAC_DEFAULTS = RansacSettings()


def _translation(offset) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = offset
    return T


def _to_caller_frame(T_rel, src_centre, tgt_centre) -> np.ndarray:
    """T between re-centred clouds -> T between the original clouds."""
    return _translation(tgt_centre) @ np.asarray(T_rel) @ _translation(-np.asarray(src_centre))


def _centre(points: np.ndarray) -> np.ndarray:
    return points.mean(axis=0) if len(points) else np.zeros(3)


def _pairs(src, tgt, names=("source", "target")):
    s = as_finite_points(src, names[0])
    t = as_finite_points(tgt, names[1])
    if len(s) != len(t):
        raise ValueError(f"{names[0]} and {names[1]} must hold the same number of points ({len(s)} vs {len(t)})")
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
    cs, ct = _centre(s), _centre(t)
    w = None
    if weights is not None:
        w = as_array(weights)
        if (w.shape != (len(s),) or not np.issubdtype(w.dtype, np.number) or np.iscomplexobj(w)
                or not np.isfinite(w).all() or (w < 0).any()):
            raise ValueError(f"weights must be {len(s)} finite non-negative numbers")
        # The fit does not change under a common scale: weights beyond float32's range (or so
        # small they would vanish in it) are scaled by a power of two first.
        w = w.astype(np.float64, copy=False)
        exponent = power_of_two_scale(float(w.max()) if w.size else 0.0)
        w = np.ascontiguousarray(np.ldexp(w, exponent) if exponent else w, dtype=np.float32)
    T = _native.fit_rigid(recentred_float32(s, cs, "source"), recentred_float32(t, ct, "target"), w)
    return None if T is None else _to_caller_frame(T, cs, ct)


def ransac(
    source,
    target,
    correspondences,
    inlier_threshold: float,
    *,
    max_iterations: int = RANSAC_DEFAULTS.max_iterations,
    confidence: float = RANSAC_DEFAULTS.confidence,
    edge_ratio: float = RANSAC_DEFAULTS.edge_ratio,
    seed: int = 0,
    num_threads=None,
    polish: bool = RANSAC_DEFAULTS.polish,
) -> RegistrationResult:
    """RANSAC over putative correspondences, 3-point minimal sets.

    Minimal sets failing the edge-length check or not fitting within the threshold are rejected
    before scoring. The edge-length check compares the three edges of the source triangle
    with the target's: a minimal set passes when, for every edge, the shorter of its two
    lengths is at least ``edge_ratio`` times the longer (or they differ by at most twice the
    threshold). A rigid motion keeps lengths, so true correspondences pass; ``edge_ratio`` = 1
    asks for equal lengths (within the slack), values near 0 check almost nothing. Stops once an
    all-inlier draw has happened with probability ``confidence`` given the best inlier ratio so
    far, or after ``max_iterations`` draws; the best model is refit by least squares on its
    inliers. The same seed gives the same result at any thread count.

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
        max_iterations: the most hypotheses drawn, >= 1.
        confidence: in (0, 1), see above.
        edge_ratio: in (0, 1], the edge-length check (see above).
        seed: an integer in [0, 2**63), as everywhere in gcnet.
        polish: run the GNC polish after the refit (see above).

    Returns:
        RegistrationResult with ``transformation``, ``correspondences``, ``inlier_mask``,
        ``num_iterations``, ``inlier_rmse``, ``fitness`` (inlier fraction of the
        correspondences) and ``converged`` (False when no minimal set survived).
    """
    sp = as_points(source, "source")
    tp = as_points(target, "target")
    corr = as_array(correspondences)
    if corr.ndim != 2 or corr.shape[1] != 2 or (corr.size and not np.issubdtype(corr.dtype, np.integer)):
        raise ValueError(f"correspondences must be an integer (K, 2) array, got shape {corr.shape} "
                         f"and dtype {corr.dtype}")
    if corr.size and (corr[:, 0].min() < 0 or corr[:, 0].max() >= len(sp) or corr[:, 1].min() < 0
                      or corr[:, 1].max() >= len(tp)):  # compared in their own dtype: uint64 cannot wrap
        raise ValueError("correspondences index outside source or target")
    corr = corr.astype(np.int64, copy=False)
    threshold = radius(inlier_threshold, "inlier_threshold")
    iterations = positive_int(max_iterations, "max_iterations")
    confidence = unit_interval(confidence, "confidence")
    edge_ratio = unit_interval(edge_ratio, "edge_ratio", include_one=True)
    seed = checked_seed(seed)
    s, t = _pairs(sp[corr[:, 0]], tp[corr[:, 1]], ("source", "target"))
    if len(s) < 3:
        return RegistrationResult(np.eye(4), correspondences=corr, inlier_mask=np.zeros(len(corr), bool),
                                  converged=False, info={"reason": "fewer than 3 correspondences"})
    cs, ct = s.mean(axis=0), t.mean(axis=0)
    out = _native.ransac(recentred_float32(s, cs, "source"), recentred_float32(t, ct, "target"), threshold,
                         iterations, confidence, edge_ratio, seed,
                         thread_count(num_threads), polish=bool(polish))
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
            (M, 3) their unit normals, all finite float32/float64 in the caller's frames.
        initial: rigid 4x4 starting T_target_source (None: identity); a scaled, sheared or
            mirrored matrix is refused (the same check as :func:`gcnet.transforms.as_transform`).
        inlier_threshold: correspondences farther apart than this (in the clouds' unit) are ignored.

    Returns:
        RegistrationResult: ``transformation`` (4x4 float64 T_target_source), ``fitness``
        (fraction of source points with a target point within ``inlier_threshold`` at the end),
        ``inlier_rmse`` (RMS point distance of those), ``num_iterations``, ``converged``
        (False when no source point ended within ``inlier_threshold``: the pose is then the last
        iterate, not a refinement).
    """
    s = as_finite_points(source, "source")
    t = as_finite_points(target, "target")
    n = as_normals(target_normals, len(t), "target_normals")
    T0 = np.eye(4) if initial is None else as_transform(as_array(initial), "initial")
    threshold = radius(inlier_threshold, "inlier_threshold")
    iterations = positive_int(max_iterations, "max_iterations")
    threads = thread_count(num_threads)
    cs, ct = _centre(s), _centre(t)
    T_rel = _translation(-ct) @ T0 @ _translation(cs)
    out = _native.icp_point_to_plane(recentred_float32(s, cs, "source"), recentred_float32(t, ct, "target"), n,
                                     T_rel, threshold, iterations, threads)
    fitness = float(out["fitness"])
    result = RegistrationResult(_to_caller_frame(out["transformation"], cs, ct), fitness=fitness,
                                inlier_rmse=float(out["inlier_rmse"]) if fitness > 0 else float("inf"),
                                num_iterations=int(out["iterations"]), converged=fitness > 0)
    if not result.converged:
        result.info["reason"] = f"no source point ended within inlier_threshold={inlier_threshold:g} of the target"
    return result
