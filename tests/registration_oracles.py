"""Independent numpy / scipy references for the registration tests (FPFH, matching, estimation).

Every expected value comes from float64 numpy or a closed form, never from gcnet. Only the test
inputs come from gcnet: random rotations and transforms are built by gcnet.transforms (checked
on their own in test_transforms.py), re-exported here under the names the tests use.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from gcnet.transforms import from_rotation_translation as make_T  # noqa: F401 (re-exported)
from gcnet.transforms import random_rotation  # noqa: F401 (re-exported)
from oracles import kabsch  # noqa: F401 (re-exported; the suite's one rigid-fit oracle)

# --------------------------------------------------------------------------------------------
# poses


def scipy_rigid(seed, translation: float = 1.0) -> np.ndarray:
    """A (4, 4) rigid transform from scipy's uniform rotation and a translation uniform in
    [-translation, translation]^3: for the tests of gcnet.transforms and the pose files, which
    must not draw their inputs with the code they check."""
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=rng).as_matrix()
    T[:3, 3] = rng.uniform(-translation, translation, 3)
    return T


def apply(T, points) -> np.ndarray:
    """T (4, 4) applied to (N, 3) points in float64."""
    T = np.asarray(T, dtype=np.float64)
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def rre_deg(R_est, R_gt) -> float:
    """Relative rotation error in degrees (the benchmarks' RRE)."""
    c = (np.trace(np.asarray(R_gt).T @ np.asarray(R_est)) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def rotation_angle(R_est, R_gt) -> float:
    """Angle in radians of R_est R_gt^T, accurate for tiny angles too (unlike arccos)."""
    M = np.asarray(R_est, dtype=np.float64) @ np.asarray(R_gt, dtype=np.float64).T
    # |axis * sin(angle)| from the antisymmetric part, cos(angle) from the trace
    s = 0.5 * np.linalg.norm([M[2, 1] - M[1, 2], M[0, 2] - M[2, 0], M[1, 0] - M[0, 1]])
    c = 0.5 * (np.trace(M) - 1.0)
    return float(np.arctan2(s, c))


def rte(t_est, t_gt) -> float:
    return float(np.linalg.norm(np.asarray(t_est) - np.asarray(t_gt)))


# --------------------------------------------------------------------------------------------
# descriptor matching


def squared_distances(queries, refs) -> np.ndarray:
    """(N, M) squared Euclidean distances in float64 (direct differences, no expansion)."""
    q = np.asarray(queries, dtype=np.float64)
    r = np.asarray(refs, dtype=np.float64)
    if q.shape[0] * r.shape[0] * max(q.shape[1], 1) <= 30_000_000:
        return ((q[:, None, :] - r[None, :, :]) ** 2).sum(axis=2)
    # large: the expansion in float64 is accurate enough for float32-level comparisons
    d = (q**2).sum(1)[:, None] + (r**2).sum(1)[None, :] - 2.0 * q @ r.T
    return np.maximum(d, 0.0)


def nearest(queries, refs) -> tuple[np.ndarray, np.ndarray]:
    """Brute-force nearest ref of every query: (indices, squared distances); ties -> lower index."""
    d2 = squared_distances(queries, refs)
    idx = np.argmin(d2, axis=1)  # argmin returns the first (lowest) index of the minimum
    return idx, d2[np.arange(len(idx)), idx]


def float32_sq_tolerance(queries, refs) -> np.ndarray:
    """Per-query slack on a squared distance computed in float32 as |q|^2 + |r|^2 - 2 q.r."""
    q = np.asarray(queries, dtype=np.float64)
    r = np.asarray(refs, dtype=np.float64)
    qn = (q**2).sum(axis=1)
    rn = float((r**2).sum(axis=1).max()) if len(r) else 0.0
    dim = max(q.shape[1], 1)
    return 4.0 * dim * np.finfo(np.float32).eps * (qn + rn) + 1e-30


def mutual_matches(src_features, tgt_features) -> np.ndarray:
    """(M, 2) pairs (i, j) with j the nearest target of i and i the nearest source of j."""
    fwd, _ = nearest(src_features, tgt_features)
    bwd, _ = nearest(tgt_features, src_features)
    i = np.arange(len(fwd))
    keep = bwd[fwd] == i
    return np.stack([i[keep], fwd[keep]], axis=1).astype(np.int64)


# --------------------------------------------------------------------------------------------
# consistent voting (GCNet's)


def consistent_voting(src_levels, tgt_levels, tgt_points, distance):
    """GCNet's voting rule for any L >= 2 levels, in float64.

    For every source sample and level l, y_l is its nearest target in level l's feature space.
    Scanning a = 0, 1, ..., L - 2: the first a for which some later level b > a has
    |p(y_a) - p(y_b)| < distance fixes (i, y_a) with level a; otherwise i is dropped.

    Returns ``(correspondences (M, 2) int64, levels (M,) int32, matches (L, Ns))``.
    """
    p = np.asarray(tgt_points, dtype=np.float64)
    matches = np.stack([nearest(s, t)[0] for s, t in zip(src_levels, tgt_levels)])
    L, ns = matches.shape
    corr, lev = [], []
    for i in range(ns):
        for a in range(L - 1):
            ya = matches[a, i]
            if any(np.linalg.norm(p[ya] - p[matches[b, i]]) < distance for b in range(a + 1, L)):
                corr.append((i, ya))
                lev.append(a)
                break
    return (
        np.asarray(corr, dtype=np.int64).reshape(-1, 2),
        np.asarray(lev, dtype=np.int32),
        matches,
    )


def three_level_rule(y_h, y_m, y_l, tgt_points, distance):
    """The voting rule's steps 2-3 literally: keep_h / keep_m, target from h unless only keep_m."""
    p = np.asarray(tgt_points, dtype=np.float64)

    def close(a, b):
        return np.linalg.norm(p[a] - p[b], axis=1) < distance

    keep_h = close(y_h, y_m) | close(y_h, y_l)
    keep_m = close(y_m, y_l)
    kept = keep_h | keep_m
    target = np.where(keep_h, y_h, y_m)
    level = np.where(keep_h, 0, 1)
    src = np.flatnonzero(kept)
    return np.stack([src, target[kept]], axis=1).astype(np.int64), level[kept].astype(np.int32)
