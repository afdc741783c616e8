"""Descriptor matching and consistent voting across descriptor levels (GCNet's consistent voting, the paper's "GC")."""

from __future__ import annotations

from typing import Sequence

import numpy as np

from . import _native
from ._validation import as_array, as_finite_points, as_float32_offsets, positive_float, power_of_two_scale, thread_count


def checked_features(value, name: str) -> np.ndarray:
    """(N, D) finite float32/float64 descriptors, in their own dtype (see :func:`_float32_pair`)."""
    arr = as_array(value)
    if arr.dtype not in (np.float32, np.float64):
        raise TypeError(f"{name} must be a float32 or float64 array, got dtype {arr.dtype}")
    if arr.ndim != 2:
        raise ValueError(f"{name} must be a 2-D (N, D) array, got shape {arr.shape}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return arr


def _float32_pair(a: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """Two descriptor sets as C-contiguous float32, scaled together by a power of two when their
    largest magnitude is too large or too small for float32 squared distances (which would
    overflow to inf or vanish into denormals). Nearest neighbours do not change under a common
    scale, and a power of two changes no bit but the exponent. Returns (a, b, factor): the
    true distances are the scaled ones times ``factor``."""
    peak = max(float(np.abs(x).max()) if x.size else 0.0 for x in (a, b))
    exponent = power_of_two_scale(peak)
    if exponent:
        a, b = np.ldexp(a, exponent), np.ldexp(b, exponent)
    return np.ascontiguousarray(a, np.float32), np.ascontiguousarray(b, np.float32), 2.0**-exponent


def nearest_features(queries, refs, *, num_threads=None) -> tuple[np.ndarray, np.ndarray]:
    """Exact nearest neighbour of each query row among the rows of ``refs`` (any dimension D).

    Computed in float32; descriptors of any finite magnitude (float64 beyond float32's range
    included) are first scaled together by a power of two, so squared distances neither
    overflow nor underflow.

    Args:
        queries: (N, D) float descriptors; refs: (M, D). numpy arrays or torch tensors (detached).

    Returns:
        ``(indices, distances)``: int64 (N,) row of ``refs`` nearest to each query (ties to
        the lower index) and float32 (N,) Euclidean distances (inf where one exceeds float32's
        range). Memory stays O((N + M) D).
    """
    q = checked_features(queries, "queries")
    r = checked_features(refs, "refs")
    if q.shape[1] != r.shape[1]:
        raise ValueError(f"queries and refs must have the same dimension, got {q.shape[1]} and {r.shape[1]}")
    if len(r) == 0 and len(q):
        raise ValueError("refs is empty: there is nothing to match against")
    q, r, factor = _float32_pair(q, r)
    indices, sq = _native.nearest_features(q, r, thread_count(num_threads))
    distances = np.sqrt(sq)
    if factor != 1.0:
        with np.errstate(over="ignore"):  # distances beyond float32's range are inf
            distances = (distances.astype(np.float64) * factor).astype(np.float32)
    return indices, distances


def match_features(source_features, target_features, *, mutual: bool = False, num_threads=None) -> np.ndarray:
    """Putative correspondences: each source descriptor with its nearest target descriptor.

    With ``mutual=True`` only pairs that are each other's nearest neighbour are kept.

    Returns:
        int64 (M, 2) array of (source index, target index).
    """
    # Checked under the caller's names here: nearest_features would call them queries / refs.
    source_features = checked_features(source_features, "source_features")
    target_features = checked_features(target_features, "target_features")
    if source_features.shape[1] != target_features.shape[1]:
        raise ValueError(f"source_features and target_features must have the same dimension, got "
                         f"{source_features.shape[1]} and {target_features.shape[1]}")
    forward, _ = nearest_features(source_features, target_features, num_threads=num_threads)
    source = np.arange(len(forward), dtype=np.int64)
    if mutual and len(forward):
        backward, _ = nearest_features(target_features, source_features, num_threads=num_threads)
        keep = backward[forward] == source
        source, forward = source[keep], forward[keep]
    return np.stack([source, forward], axis=1)


def consistent_voting(
    source_levels: Sequence,
    target_levels: Sequence,
    source_points,
    target_points,
    voting_distance: float,
    *,
    num_threads=None,
) -> tuple[np.ndarray, np.ndarray]:
    """GCNet's consistent voting over L >= 2 descriptor levels, for any descriptors.

    Each source sample is matched to its nearest target sample in every level. Scanning the
    levels in the order given (coarsest first, as h, m, l), the first level whose match lies
    within ``voting_distance`` of the match of some later level fixes the correspondence; samples
    without such agreement are dropped as outliers. For three levels this is the released
    rule: keep_h = (h agrees with m or l), keep_m = (m agrees with l).

    Args:
        source_levels: L arrays (Ns, D_l), the source samples' descriptors per level.
        target_levels: L arrays (Nt, D_l).
        source_points: (Ns, 3) source sample positions; target_points: (Nt, 3) target positions.
        voting_distance: agreement distance in the target frame (2 x voxel size in the paper).

    Returns:
        ``(correspondences, levels)``: int64 (M, 2) (source index, target index) and int32
        (M,) the level that fixed each correspondence.
    """
    if len(source_levels) != len(target_levels):
        raise ValueError(f"source_levels and target_levels must hold the same number of levels "
                         f"({len(source_levels)} vs {len(target_levels)})")
    if len(source_levels) < 2:
        raise ValueError(f"consistent voting needs at least 2 feature levels, got {len(source_levels)}")
    src = [checked_features(f, f"source_levels[{i}]") for i, f in enumerate(source_levels)]
    tgt = [checked_features(f, f"target_levels[{i}]") for i, f in enumerate(target_levels)]
    sp = as_finite_points(source_points, "source_points")
    tp = as_finite_points(target_points, "target_points")
    for i, (s, t) in enumerate(zip(src, tgt)):
        if len(s) != len(sp) or len(t) != len(tp):
            raise ValueError(f"level {i}: source_levels must have one row per source point ({len(sp)}) and "
                             f"target_levels one per target point ({len(tp)}), got {len(s)} and {len(t)}")
        if s.shape[1] != t.shape[1]:
            raise ValueError(f"level {i}: source and target descriptors differ in dimension")
    d = positive_float(voting_distance, "voting_distance")
    if len(sp) == 0 or len(tp) == 0:
        return np.zeros((0, 2), np.int64), np.zeros(0, np.int32)
    # Agreement is a distance between target points: re-centre them for float32.
    tp32 = as_float32_offsets(tp - tp.mean(axis=0), "target_points")
    for i, (s, t) in enumerate(zip(src, tgt)):
        src[i], tgt[i], _ = _float32_pair(s, t)
    source, target, level = _native.consistent_voting(src, tgt, tp32, d, thread_count(num_threads))
    return np.stack([source, target], axis=1), level
