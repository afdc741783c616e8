"""Independent reference implementations (numpy float64, scipy) and result checkers.

Nothing here calls gcnet: every expected value in the suite comes from these functions or from
a closed-form answer.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial import cKDTree

# --------------------------------------------------------------------------------------------
# batches


def cloud_ids(lengths, n: int) -> np.ndarray:
    """Cloud index of every stacked row (all zeros for ``lengths=None``)."""
    if lengths is None:
        return np.zeros(n, dtype=np.int64)
    lengths = np.asarray(lengths, dtype=np.int64)
    assert lengths.sum() == n
    return np.repeat(np.arange(len(lengths)), lengths)


def split(array, lengths):
    """The per-cloud slices of a stacked array."""
    if lengths is None:
        return [array]
    bounds = np.concatenate([[0], np.cumsum(np.asarray(lengths, dtype=np.int64))])
    return [array[bounds[b] : bounds[b + 1]] for b in range(len(lengths))]


# --------------------------------------------------------------------------------------------
# grid subsampling


def voxel_keys(points, voxel_size: float) -> np.ndarray:
    """int64 (N, 3) voxel coordinates floor(p / voxel_size), computed in float64."""
    return np.floor(np.asarray(points, dtype=np.float64) / voxel_size).astype(np.int64)


def near_voxel_boundary(points, voxel_size: float, tol: float = 1e-6) -> np.ndarray:
    """(N,) True where a coordinate lies within ``tol`` voxel of a voxel face."""
    scaled = np.asarray(points, dtype=np.float64) / voxel_size
    frac = scaled - np.floor(scaled)
    return (np.minimum(frac, 1.0 - frac) < tol).any(axis=1)


def _as_2d(features) -> np.ndarray:
    f = np.asarray(features, dtype=np.float64)
    return f[:, None] if f.ndim == 1 else f


def grid_subsample_cloud(points, voxel_size: float, features=None):
    """One cloud: ``(barycentres (M, 3) float64, features (M, F) float64 or None, keys (M, 3))``.

    Rows are sorted by voxel key lexicographically on (iz, iy, ix).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    feats = None if features is None else _as_2d(features)
    if len(pts) == 0:
        f = None if feats is None else np.zeros((0, feats.shape[1]))
        return np.zeros((0, 3)), f, np.zeros((0, 3), dtype=np.int64)
    keys = voxel_keys(pts, voxel_size)
    # np.unique on rows (iz, iy, ix) sorts lexicographically with z slowest.
    zyx = keys[:, ::-1]
    uniq, inverse = np.unique(zyx, axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    m = len(uniq)
    counts = np.bincount(inverse, minlength=m).astype(np.float64)
    bary = np.stack([np.bincount(inverse, weights=pts[:, d], minlength=m) for d in range(3)], axis=1)
    bary /= counts[:, None]
    out_feats = None
    if feats is not None:
        out_feats = np.stack(
            [np.bincount(inverse, weights=feats[:, c], minlength=m) for c in range(feats.shape[1])], axis=1
        ).reshape(m, feats.shape[1])
        out_feats /= counts[:, None]
    return bary, out_feats, uniq[:, ::-1].copy()


def grid_subsample_batch(points, voxel_size: float, lengths=None, features=None):
    """Stacked batch: ``(barycentres, lengths (B,), features or None)`` per the cloud oracle."""
    pts = np.asarray(points, dtype=np.float64)
    feats = None if features is None else _as_2d(features)
    out_p, out_l, out_f = [], [], []
    pieces = split(np.arange(len(pts)), lengths)
    for rows in pieces:
        bary, f, _ = grid_subsample_cloud(pts[rows], voxel_size, None if feats is None else feats[rows])
        out_p.append(bary)
        out_l.append(len(bary))
        out_f.append(f)
    features_out = None if feats is None else np.concatenate(out_f).reshape(-1, feats.shape[1])
    return np.concatenate(out_p).reshape(-1, 3), np.asarray(out_l, dtype=np.int64), features_out


# KPConv's cells compute on the cloud's own coordinates up to this many voxels from the origin,
# and move a farther cloud by a whole number of voxels first (the documented rule).
KPCONV_OWN_FRAME_VOXELS = 4096


def kpconv_grid_subsample_cloud(points, voxel_size: float, features=None):
    """One cloud in KPConv's float32 cells (``grid_subsample(cells="kpconv")``'s documented rule).

    Cells ``floor(float32(float32(p - o) / dl))`` with ``dl = float32(voxel_size)`` and the corner
    ``o = float32(floor(float32(min * float32(1 / dl))) * dl)``, all numpy float32 arithmetic;
    barycentres summed in float32 in input order (``np.add.at`` adds sequentially) and scaled
    by ``float32(1 / count)``. A cloud reaching beyond ``KPCONV_OWN_FRAME_VOXELS`` voxels is
    first moved (in float64) by ``voxel * round(box middle / voxel)``, added back in float64.

    Returns ``(barycentres (M, 3) float64, features (M, F) float64 or None, keys (M, 3) int64,
    inverse (N,) int64 row of each input point)``, rows sorted by (iz, iy, ix).
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    feats = None if features is None else _as_2d(features)
    if len(pts) == 0:
        f = None if feats is None else np.zeros((0, feats.shape[1]))
        return np.zeros((0, 3)), f, np.zeros((0, 3), dtype=np.int64), np.zeros(0, dtype=np.int64)
    shift = np.zeros(3)
    if np.abs(pts).max() > KPCONV_OWN_FRAME_VOXELS * voxel_size:
        shift = voxel_size * np.round((pts.min(axis=0) + pts.max(axis=0)) / 2 / voxel_size)
    local = (pts - shift).astype(np.float32)
    dl = np.float32(voxel_size)
    origin = np.floor(local.min(axis=0) * (np.float32(1) / dl)) * dl
    keys = np.floor((local - origin) / dl).astype(np.int64)
    uniq, inverse = np.unique(keys[:, ::-1], axis=0, return_inverse=True)
    inverse = inverse.reshape(-1)
    m = len(uniq)
    counts = np.bincount(inverse, minlength=m)
    sums = np.zeros((m, 3), dtype=np.float32)
    np.add.at(sums, inverse, local)
    bary = (sums * (1.0 / counts).astype(np.float32)[:, None]).astype(np.float64) + shift
    out_feats = None
    if feats is not None:
        out_feats = np.stack(
            [np.bincount(inverse, weights=feats[:, c], minlength=m) for c in range(feats.shape[1])], axis=1
        ).reshape(m, feats.shape[1]) / counts[:, None]
    return bary, out_feats, uniq[:, ::-1].copy(), inverse


def kpconv_grid_subsample_batch(points, voxel_size: float, lengths=None, features=None):
    """Stacked batch in KPConv's cells: ``(barycentres, lengths (B,), features or None, inverse (N,))``,
    ``inverse`` counting rows over the whole batch."""
    pts = np.asarray(points, dtype=np.float64)
    feats = None if features is None else _as_2d(features)
    out_p, out_l, out_f, out_i = [], [], [], []
    start = 0
    for rows in split(np.arange(len(pts)), lengths):
        bary, f, _, inverse = kpconv_grid_subsample_cloud(pts[rows], voxel_size, None if feats is None else feats[rows])
        out_p.append(bary)
        out_l.append(len(bary))
        out_f.append(f)
        out_i.append(inverse + start)
        start += len(bary)
    features_out = None if feats is None else np.concatenate(out_f).reshape(-1, feats.shape[1])
    inverse = np.concatenate(out_i).astype(np.int64) if out_i else np.zeros(0, dtype=np.int64)
    return np.concatenate(out_p).reshape(-1, 3), np.asarray(out_l, dtype=np.int64), features_out, inverse


def value_tolerance(values, dtype) -> float:
    """Absolute tolerance for comparing barycentres rounded to ``dtype`` with float64 means."""
    values = np.asarray(values, dtype=np.float64)
    scale = float(np.max(np.abs(values))) if values.size else 1.0
    return 4 * float(np.spacing(np.asarray(max(scale, 1.0), dtype=dtype))) + 1e-12


# --------------------------------------------------------------------------------------------
# neighbour searches


def search_eps(queries, supports, query_lengths=None, support_lengths=None, rel: float = 1e-5) -> float:
    """Distance slack for float32 kernels on per-cloud re-centred coordinates.

    The kernels compute in float32 relative to each support cloud's bounding-box centre, so
    their distance error grows with the distance from that centre, not with any global offset.
    """
    q = np.asarray(queries, dtype=np.float64)
    s = np.asarray(supports, dtype=np.float64)
    scale = 1.0
    for qb, sb in zip(split(q, query_lengths), split(s, support_lengths)):
        if len(sb) == 0:
            continue
        centre = 0.5 * (sb.min(axis=0) + sb.max(axis=0))
        scale = max(scale, float(np.abs(sb - centre).max()))
        if len(qb):
            scale = max(scale, float(np.abs(qb - centre).max()))
    return rel * 2 * scale


def _count_within(q, s, qid, sid, thresholds) -> np.ndarray:
    """Per query: the number of same-cloud supports at float64 distance <= threshold."""
    thresholds = np.asarray(thresholds, dtype=np.float64)
    counts = np.zeros(len(q), dtype=np.int64)
    if len(q) == 0 or len(s) == 0:
        return counts
    if len(q) * len(s) <= 2_000_000:  # small: brute force
        dist = np.linalg.norm(q[:, None, :] - s[None, :, :], axis=2)
        dist[qid[:, None] != sid[None, :]] = np.inf
        return (dist <= thresholds[:, None]).sum(axis=1)
    for b in np.unique(qid):
        qrows = np.flatnonzero(qid == b)
        srows = np.flatnonzero(sid == b)
        if len(srows) == 0:
            continue
        tree = cKDTree(s[srows])
        thr = thresholds[qrows]
        finite = np.isfinite(thr)
        c = np.full(len(qrows), len(srows), dtype=np.int64)
        ok = finite & (thr >= 0)
        if ok.any():
            c[ok] = tree.query_ball_point(q[qrows[ok]], r=thr[ok], return_length=True)
        c[finite & (thr < 0)] = 0
        counts[qrows] = c
    return counts


def check_neighbor_lists(
    queries,
    supports,
    indices,
    radius: float | None,
    *,
    limit: int | None = None,
    query_lengths=None,
    support_lengths=None,
    distances=None,
    eps: float | None = None,
):
    """Assert that ``indices`` are valid nearest-first neighbour lists (brute force / cKDTree).

    ``radius=None`` means a k-nearest search (``limit`` = k, rows always full). Points within
    ``eps`` of a decision boundary (the radius, or the distance of the last kept neighbour of
    a truncated row) may go either way; everything else must match exactly.
    """
    q = np.asarray(queries, dtype=np.float64).reshape(-1, 3)
    s = np.asarray(supports, dtype=np.float64).reshape(-1, 3)
    indices = np.asarray(indices)
    nq, ns = len(q), len(s)
    assert indices.dtype == np.int32, indices.dtype
    assert indices.ndim == 2 and indices.shape[0] == nq, indices.shape
    k = indices.shape[1]
    if eps is None:
        eps = search_eps(q, s, query_lengths, support_lengths)
    if limit is not None:
        assert k == limit, f"K = {k}, expected max_neighbors = {limit}"
    pad = ns
    assert ((indices >= 0) & (indices <= pad)).all(), "indices out of [0, len(supports)]"
    valid = indices != pad
    assert not (valid[:, 1:] & ~valid[:, :-1]).any(), "padding must only follow the neighbours"
    counts = valid.sum(axis=1)
    if radius is None:
        assert (counts == k).all(), "knn rows must be full"
    elif limit is None:
        assert k == (int(counts.max()) if nq else 0), f"K = {k}, but the largest count is {counts.max() if nq else 0}"

    qid, sid = cloud_ids(query_lengths, nq), cloud_ids(support_lengths, ns)
    safe = np.where(valid, indices, 0)
    if ns:
        same = sid[safe] == qid[:, None]
        assert (same | ~valid).all(), "a neighbour comes from another cloud of the batch"
    srt = np.sort(indices, axis=1)
    assert not ((srt[:, 1:] == srt[:, :-1]) & (srt[:, 1:] != pad)).any(), "duplicate neighbour in a row"

    d = np.full((nq, k), np.inf)
    if ns and k:
        d = np.linalg.norm(s[safe] - q[:, None, :], axis=2)
        d[~valid] = np.inf
    if radius is not None:
        assert (d[valid] <= radius + eps).all(), f"neighbour beyond the radius: max {d[valid].max()} > {radius}"
    if k > 1:
        with np.errstate(invalid="ignore"):
            steps = np.diff(d, axis=1)
        both = valid[:, 1:]
        assert (steps[both] >= -eps).all(), "rows are not nearest first"
    if distances is not None:
        distances = np.asarray(distances)
        assert distances.dtype == np.float32, distances.dtype
        assert distances.shape == indices.shape
        np.testing.assert_allclose(distances[valid], d[valid], rtol=0, atol=eps)
        assert np.isposinf(distances[~valid]).all(), "distance padding must be +inf"

    # Completeness: every support closer than the row's decision boundary is in the row.
    r = np.inf if radius is None else float(radius)
    full = counts == k if (limit is not None or radius is None) else np.zeros(nq, dtype=bool)
    last = d[np.arange(nq), np.maximum(counts - 1, 0)] if k else np.full(nq, np.inf)
    boundary = np.where(full & (counts > 0), np.minimum(last, r), r) - eps
    expected = _count_within(q, s, qid, sid, boundary)
    returned = ((d <= boundary[:, None]) & valid).sum(axis=1)
    bad = np.flatnonzero(expected != returned)
    assert bad.size == 0, (
        f"{bad.size} rows miss a neighbour nearer than their boundary, e.g. query {bad[0]}: "
        f"{expected[bad[0]]} supports within {boundary[bad[0]]:.6g}, {returned[bad[0]]} returned"
    )
    return d


def brute_knn(queries, supports, k: int, query_lengths=None, support_lengths=None):
    """float64 brute force: ``(indices (Nq, k), distances (Nq, k))``, ties broken by index."""
    q = np.asarray(queries, dtype=np.float64)
    s = np.asarray(supports, dtype=np.float64)
    dist = np.linalg.norm(q[:, None, :] - s[None, :, :], axis=2)
    dist[cloud_ids(query_lengths, len(q))[:, None] != cloud_ids(support_lengths, len(s))[None, :]] = np.inf
    order = np.lexsort((np.broadcast_to(np.arange(len(s)), dist.shape), dist), axis=1)[:, :k]
    return order, np.take_along_axis(dist, order, axis=1)


def unambiguous_columns(sorted_dists, eps: float, next_dists=None) -> np.ndarray:
    """(N, k) True where a sorted distance is more than eps away from its row neighbours."""
    d = np.asarray(sorted_dists, dtype=np.float64)
    n, k = d.shape
    ok = np.ones((n, k), dtype=bool)
    if k > 1:
        gap = np.diff(d, axis=1) > eps
        ok[:, 1:] &= gap
        ok[:, :-1] &= gap
    if next_dists is not None:
        ok[:, -1] &= (np.asarray(next_dists) - d[:, -1]) > eps
    return ok


# --------------------------------------------------------------------------------------------
# normals


def pca_normals(points, k: int, radius: float | None = None):
    """Open3D-style hybrid-neighbourhood PCA normals in float64, with conditioning info.

    Returns ``(normals (N, 3), ratio (N,), ambiguous (N,))``: ``ratio`` is the second smallest
    over the smallest eigenvalue (large = well defined normal), ``ambiguous`` marks points whose
    neighbourhood is not sharply defined (k-th / (k+1)-th distance tie, or a point at the radius).
    """
    pts = np.asarray(points, dtype=np.float64)
    n = len(pts)
    tree = cKDTree(pts)
    kk = min(k + 1, n)
    dist, idx = tree.query(pts, k=kk)
    dist = dist.reshape(n, kk)
    idx = idx.reshape(n, kk)
    scale = max(1.0, float(np.abs(pts - 0.5 * (pts.min(0) + pts.max(0))).max()))
    eps = 1e-5 * scale
    keep = np.zeros((n, kk), dtype=bool)
    keep[:, : min(k, n)] = True
    ambiguous = np.zeros(n, dtype=bool)
    if kk > k:
        ambiguous |= (dist[:, k] - dist[:, k - 1]) <= eps
    if radius is not None:
        keep &= dist <= radius
        ambiguous |= (np.abs(dist[:, : min(k, n)] - radius) <= eps).any(axis=1)
    normals = np.tile([0.0, 0.0, 1.0], (n, 1))
    ratio = np.full(n, np.inf)
    for i in range(n):
        nb = pts[idx[i][keep[i]]]
        if len(nb) < 3:
            continue
        centred = nb - nb.mean(axis=0)
        w, v = np.linalg.eigh(centred.T @ centred)
        normals[i] = v[:, 0]
        ratio[i] = w[1] / max(w[0], 1e-300)
    return normals, ratio, ambiguous


def ambiguous_rows(
    queries,
    supports,
    indices,
    radius: float,
    *,
    query_lengths=None,
    support_lengths=None,
    eps: float | None = None,
) -> np.ndarray:
    """(Nq,) True where float32 rounding may legitimately change a neighbour row.

    A row is ambiguous when a same-cloud support lies within ``eps`` of its decision boundary
    (the radius, or the last kept distance of a full row) or when two kept neighbours are
    within ``eps`` of each other (their order is then a float32 coin toss).
    """
    q = np.asarray(queries, dtype=np.float64).reshape(-1, 3)
    s = np.asarray(supports, dtype=np.float64).reshape(-1, 3)
    indices = np.asarray(indices)
    nq, k = indices.shape
    if eps is None:
        eps = search_eps(q, s, query_lengths, support_lengths)
    valid = indices != len(s)
    counts = valid.sum(axis=1)
    d = np.full((nq, k), np.inf)
    if len(s) and k:
        d = np.linalg.norm(s[np.where(valid, indices, 0)] - q[:, None, :], axis=2)
        d[~valid] = np.inf
    full = counts == k
    last = d[np.arange(nq), np.maximum(counts - 1, 0)] if k else np.full(nq, np.inf)
    boundary = np.where(full & (counts > 0), np.minimum(last, radius), radius)
    qid, sid = cloud_ids(query_lengths, nq), cloud_ids(support_lengths, len(s))
    lo = _count_within(q, s, qid, sid, boundary - eps)
    hi = _count_within(q, s, qid, sid, boundary + eps)
    amb = hi != lo
    if k > 1:
        with np.errstate(invalid="ignore"):
            close = np.diff(d, axis=1) <= eps
        amb |= (close & valid[:, 1:]).any(axis=1)
    return amb


def nearest_in_cloud(queries, supports, query_lengths=None, support_lengths=None):
    """float64 ``(index, distance, second distance)`` of each query's nearest same-cloud support."""
    q = np.asarray(queries, dtype=np.float64)
    s = np.asarray(supports, dtype=np.float64)
    qid, sid = cloud_ids(query_lengths, len(q)), cloud_ids(support_lengths, len(s))
    index = np.full(len(q), len(s), dtype=np.int64)
    first = np.full(len(q), np.inf)
    second = np.full(len(q), np.inf)
    for b in np.unique(qid):
        qrows, srows = np.flatnonzero(qid == b), np.flatnonzero(sid == b)
        if len(srows) == 0:
            continue
        kk = min(2, len(srows))
        dist, idx = cKDTree(s[srows]).query(q[qrows], k=kk)
        dist, idx = dist.reshape(len(qrows), kk), idx.reshape(len(qrows), kk)
        index[qrows] = srows[idx[:, 0]]
        first[qrows] = dist[:, 0]
        if kk > 1:
            second[qrows] = dist[:, 1]
    return index, first, second


# --------------------------------------------------------------------------------------------
# rigid fits


def _homogeneous(R, t) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def kabsch(src, tgt, weights=None):
    """Weighted least-squares rigid fit ``tgt ~ R src + t`` in float64 (SVD), never a reflection:
    the suite's one oracle for gcnet.estimation.fit_rigid and for the fake methods.

    Returns ``(T, T_orthogonal)``, both (4, 4) ``T_tgt_src``: the proper rigid transform and, for
    reference, the unconstrained orthogonal Procrustes solution (which may be a reflection).
    """
    s = np.asarray(src, dtype=np.float64)
    t = np.asarray(tgt, dtype=np.float64)
    w = np.ones(len(s)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / w.sum()
    cs = (w[:, None] * s).sum(axis=0)
    ct = (w[:, None] * t).sum(axis=0)
    H = ((t - ct) * w[:, None]).T @ (s - cs)
    U, _, Vt = np.linalg.svd(H)
    R_orth = U @ Vt
    D = np.diag([1.0, 1.0, np.sign(np.linalg.det(R_orth))])
    R = U @ D @ Vt
    return _homogeneous(R, ct - R @ cs), _homogeneous(R_orth, ct - R_orth @ cs)
