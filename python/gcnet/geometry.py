"""Geometry kernels: validated numpy wrappers over gcnet's native C++ core.

Conventions shared by every function here:

* Points are (N, 3) float32 or float64 arrays in any layout; C-contiguous arrays cross into C++
  without a copy. Results that are points come back in the input's dtype and frame.
* Work happens in float32 on coordinates re-centred per cloud (kilometre offsets keep their
  millimetres), with OpenMP threads: ``num_threads=None`` uses :func:`gcnet.set_num_threads`'s
  default (all cores). The GIL is released while a kernel runs.
* Batches are stacked clouds described by a ``lengths`` vector (KPConv style): the points of
  cloud ``b`` are rows ``sum(lengths[:b]) : sum(lengths[:b + 1])`` and only ever meet points of
  cloud ``b``. ``lengths=None`` means a single cloud.
* Coordinates must lie within 1e12 of their cloud's centre (``MAX_COORDINATE``; float32 squares
  them) and radii be at most 1e12; results that would take more than 4 GiB (a radius that makes
  every point a neighbour of every other) raise ``MemoryError`` before anything is allocated,
  naming the argument to change.
* Neighbour lists are int32 (N, K), nearest first (ties broken by index), indices into the
  stacked supports, padded with ``len(supports)``. The one exception is ``search="kpconv"``
  (``radius_neighbors``, ``kpconv_pyramid``): the lists of KPConv's own search, which the
  releases' batches hold, on the caller's coordinates in float32 and with ties in its order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple, Sequence

import numpy as np

from . import _native
from ._validation import (
    MAX_COORDINATE,
    as_array,
    as_lengths,
    as_normals,
    as_points,
    count_limit,
    positive_float,
    positive_int,
    radius as as_radius,
    thread_count,
)

__all__ = [
    "GridSubsampleResult",
    "KPConvPyramid",
    "PPFResult",
    "grid_subsample",
    "radius_neighbors",
    "knn",
    "point_spacing",
    "estimate_normals",
    "kpconv_pyramid",
    "ppf",
]


# The most levels kpconv_pyramid builds (gcnet::kMaxPyramidLevels): the coarsest voxel is then
# 2**31 first voxels.
MAX_LEVELS = 32


class GridSubsampleResult(NamedTuple):
    points: np.ndarray  # (M, 3), the input's dtype
    lengths: np.ndarray  # (B,) int64, voxels per cloud
    features: np.ndarray | None  # (M, F) voxel means, the features' dtype; None without features


def grid_subsample(
    points,
    voxel_size: float,
    lengths=None,
    features=None,
    *,
    cells: str = "origin",
    order: str = "sorted",
    num_threads=None,
) -> GridSubsampleResult:
    """Replace the points of every occupied voxel by their barycentre.

    With ``cells="origin"`` voxels are the cells ``floor(p / voxel_size)`` of a grid anchored at
    the origin, decided in float64, so the same point always falls in the same voxel whatever
    the rest of the cloud is. ``cells="kpconv"`` gives the cells of KPConv's grid subsampling,
    which the KPConv, Predator and GCNet releases build their pyramids with: counted from each
    cloud's corner ``floor(min / dl) * dl``, every step in float32 on the cloud's coordinates
    (``dl`` = voxel_size in float32), barycentres summed in float32 in input order and scaled by
    the float32 reciprocal of the count. The two agree in exact arithmetic; they differ for
    points on a voxel face, which millimetre-quantised scans have many of. A cloud farther than
    4096 voxels from the origin (where float32 loses millimetres) is first moved by a whole
    number of voxels, so its cells stay the exact ones and its barycentres keep their precision.

    Output rows, within each cloud, come in one of three orders (the same voxels, barycentres
    and features in each; identical for any thread count):

    * ``order="sorted"`` (default): by voxel index (z, then y, then x).
    * ``order="first"``: by each voxel's first point in the input, so a cloud that has one point
      per voxel (an already voxelised fragment) keeps its rows in its own order.
    * ``order="kpconv"`` (with ``cells="kpconv"`` only): the order KPConv's grid subsampling
      returns its voxels in, which the releases' pyramids have. It files the points in a
      ``std::unordered_map<size_t, ...>`` keyed by ``iX + NX * iY + NX * NY * iZ`` (the cell
      counted from the cloud's corner) in input order and reads the map out; that order is the
      iteration order of libstdc++'s unordered_map for that sequence of insertions, which our
      own map, filled the same way, repeats when built with g++ (as the releases' extension
      modules are). Another C++ standard library would give another permutation.

    Args:
        points: (N, 3) float32/float64.
        voxel_size: edge of a voxel, > 0, in the points' unit.
        lengths: (B,) integer point counts of a stacked batch, or None.
        features: (N, F) or (N,) float32/float64 per-point features, averaged per voxel (in float64).
        cells: ``"origin"`` or ``"kpconv"``, see above.
        order: ``"sorted"``, ``"first"`` or ``"kpconv"``, see above.
        num_threads: OpenMP threads, None for the default.

    Returns:
        ``GridSubsampleResult(points (M, 3), lengths (B,) int64, features (M, F) or None)``.

    Raises:
        ValueError: non-finite coordinates, voxel_size <= 0, lengths that do not sum to N, an
            unknown ``cells`` or ``order``, ``order="kpconv"`` without ``cells="kpconv"``, or a
            voxel_size so small that the grid overflows a 64-bit voxel key.
    """
    if cells not in ("origin", "kpconv"):
        raise ValueError(f'cells must be "origin" or "kpconv", got {cells!r}')
    if order not in ("sorted", "first", "kpconv"):
        raise ValueError(f'order must be "sorted", "first" or "kpconv", got {order!r}')
    if order == "kpconv" and cells != "kpconv":
        raise ValueError(f'order="kpconv" is the order of KPConv\'s cells and needs cells="kpconv", got {cells!r}')
    pts = as_points(points)
    voxel = positive_float(voxel_size, "voxel_size")
    if cells == "kpconv" and voxel > MAX_COORDINATE:
        raise ValueError(f'voxel_size must be at most {MAX_COORDINATE:.0e} with cells="kpconv" (its cells are '
                         f"computed in float32), got {voxel:g}")
    lens = as_lengths(lengths, len(pts))
    feats = None
    if features is not None:
        feats = as_array(features)
        if feats.dtype not in (np.float32, np.float64):
            raise TypeError(f"features must be a float32 or float64 array, got dtype {feats.dtype}")
        if feats.ndim not in (1, 2) or feats.shape[0] != len(pts):
            raise ValueError(f"features must have shape (N,) or (N, F) with N = {len(pts)}, got {feats.shape}")
        feats_in = np.ascontiguousarray(feats[:, None] if feats.ndim == 1 else feats, dtype=np.float64)
        if not np.isfinite(feats_in).all():
            raise ValueError("features contains NaN or infinite values")
    else:
        feats_in = None
    out_points, out_lengths, out_features = _native.grid_subsample(
        pts, lens, voxel, feats_in, cells == "kpconv", order, thread_count(num_threads)
    )
    if feats is not None:
        out_features = out_features.astype(feats.dtype, copy=False)
        if feats.ndim == 1:
            out_features = out_features[:, 0]
    return GridSubsampleResult(out_points, out_lengths, out_features)  # out_points has pts.dtype


def _search_inputs(queries, supports, query_lengths, support_lengths):
    q = as_points(queries, "queries")
    s = as_points(supports, "supports")
    ql = as_lengths(query_lengths, len(q), "query_lengths")
    sl = as_lengths(support_lengths, len(s), "support_lengths")
    if (ql is None) != (sl is None):
        raise ValueError("query_lengths and support_lengths must be given together")
    if ql is not None and len(ql) != len(sl):
        raise ValueError(
            f"query_lengths and support_lengths must describe the same number of clouds ({len(ql)} vs {len(sl)})"
        )
    return q, s, ql, sl


def radius_neighbors(
    queries,
    supports,
    radius: float,
    max_neighbors: int | None = None,
    query_lengths=None,
    support_lengths=None,
    *,
    return_distances: bool = False,
    search: str = "fast",
    num_threads=None,
):
    """Supports within ``radius`` of each query, nearest first.

    Two searches:

    * ``search="fast"`` (default): within ``radius`` inclusive, ties broken by index, in float32
      on coordinates re-centred per cloud.
    * ``search="kpconv"``: the lists of KPConv's ``cpp_neighbors.batch_query``, with which the
      KPConv, Predator and GCNet releases fill their batches: a nanoflann k-d tree (leaf size
      10) over each cloud's supports as float32 in their order, a radius search strictly within
      ``radius`` (squared in float32) on the caller's own coordinates in float32, the results
      put in order by ``std::sort`` on the squared distance alone. The sort is not stable, so
      points at equal distances (many, on a millimetre-quantised scan) come in the order it
      leaves the tree's visiting order in; built with g++, this is the release's order, and
      cutting at ``max_neighbors`` keeps the points the release keeps. A cloud farther than
      4096 radii from the origin is first moved by a whole number of radii (float32 would
      lose the distances' low bits there); any other gives the release's lists exactly.

    Args:
        queries: (Nq, 3) float32/float64.
        supports: (Ns, 3) float32/float64, in the same frame as the queries.
        radius: search radius, > 0.
        max_neighbors: keep only the nearest ``max_neighbors`` (K = max_neighbors); None keeps
            all, with K = the largest count (refused with ``MemoryError`` when the lists would
            take more than 4 GiB: a radius that takes in whole clouds needs a max_neighbors).
        query_lengths, support_lengths: (B,) point counts of stacked batches, given together.
        return_distances: also return the Euclidean distances.
        search: ``"fast"`` or ``"kpconv"``, see above.

    Returns:
        int32 (Nq, K) indices into ``supports``, padded with ``Ns``; with
        ``return_distances=True`` a tuple ``(indices, distances)`` where distances is float32
        (Nq, K), padded with +inf.
    """
    if search not in ("fast", "kpconv"):
        raise ValueError(f'search must be "fast" or "kpconv", got {search!r}')
    q, s, ql, sl = _search_inputs(queries, supports, query_lengths, support_lengths)
    r = as_radius(radius, "radius")
    limit = 0 if max_neighbors is None else positive_int(max_neighbors, "max_neighbors")
    native = _native.kpconv_radius_neighbors if search == "kpconv" else _native.radius_neighbors
    indices, distances = native(q, s, r, limit, ql, sl, bool(return_distances), thread_count(num_threads))
    return (indices, distances) if return_distances else indices


def knn(queries, supports, k: int, query_lengths=None, support_lengths=None, *, num_threads=None):
    """The exact ``k`` nearest supports of each query, nearest first.

    Args:
        queries: (Nq, 3) float32/float64.
        supports: (Ns, 3) float32/float64.
        k: neighbours per query, 1 <= k <= the support count of every cloud that has queries.
        query_lengths, support_lengths: (B,) point counts of stacked batches, given together.

    Returns:
        ``(indices, distances)``: int32 (Nq, k) indices into ``supports`` and float32 (Nq, k)
        Euclidean distances.
    """
    q, s, ql, sl = _search_inputs(queries, supports, query_lengths, support_lengths)
    k = positive_int(k, "k", maximum=None)
    if len(q) and k > len(s):
        raise ValueError(f"k={k} is larger than the number of supports ({len(s)})")
    return _native.knn(q, s, k, ql, sl, thread_count(num_threads))


def point_spacing(points, sample: int = 2000) -> float:
    """The median distance from a point to its nearest other point, in the points' units: an
    evenly strided subset of at most ``sample`` of the (N, 3) float32/float64 ``points`` (N >= 2)
    as queries, all points as supports."""
    points = np.asarray(points)
    queries = points[:: max(1, len(points) // sample)]
    _, distances = knn(queries, points, 2)
    return float(np.median(distances[:, 1]))


def estimate_normals(
    points,
    k: int = 30,
    radius: float | None = None,
    orient_towards=None,
    lengths=None,
    *,
    neighborhood: str = "fast",
    num_threads=None,
):
    """Unit normals by PCA of each point's neighbourhood.

    The neighbourhood is the ``k`` nearest points (the point itself included), limited to
    ``radius`` when given, as Open3D's hybrid search. Two ways to compute it:

    * ``neighborhood="fast"`` (default): the exact ``k`` nearest with ties at the last distance
      broken by index, within ``radius`` inclusive, in float32 on re-centred coordinates.
      Neighbourhoods with fewer than 3 points get (0, 0, 1).
    * ``neighborhood="open3d"``: Open3D's own normals, ``estimate_normals(
      KDTreeSearchParamHybrid(radius, max_nn=k), fast_normal_computation=False)`` then
      ``orient_normals_towards_camera_location(orient_towards)`` (``KDTreeSearchParamKNN(k)``
      without a radius). Its nanoflann k-d tree over the points as given, in float64, decides
      which of the points tied at the k-th distance enter a neighbourhood (voxelised scans have
      many), and the covariance and eigen solver are Open3D's, so the same neighbourhoods and
      normals come out (to the last bit on x86-64 builds). Neighbourhoods closer than
      ``radius`` (strictly); fewer than 3 points give Open3D's (1, 0, 0) before orientation.
      About three times the time of the default, as long as Open3D takes.

    Both give the same result at any thread count.

    Args:
        points: (N, 3) float32/float64.
        k: the most neighbours per point, >= 1 (more than a cloud holds means all of them).
        radius: optional search radius, > 0.
        orient_towards: optional viewpoint (3,) in the points' frame (e.g. the sensor origin);
            every normal is flipped to face it. Without it the sign is arbitrary.
        lengths: (B,) point counts of a stacked batch; each cloud only sees its own points.
        neighborhood: ``"fast"`` or ``"open3d"``, see above.

    Returns:
        (N, 3) unit normals in the input's dtype.
    """
    if neighborhood not in ("fast", "open3d"):
        raise ValueError(f'neighborhood must be "fast" or "open3d", got {neighborhood!r}')
    pts = as_points(points)
    k = count_limit(k, "k", len(pts))
    r = 0.0 if radius is None else as_radius(radius, "radius")
    view = None
    if orient_towards is not None:
        try:
            view = as_array(orient_towards)
            if view.dtype.kind not in "biuf":  # complex, strings, objects
                raise TypeError(f"dtype {view.dtype}")
            view = view.astype(np.float64).reshape(-1)
        except (TypeError, ValueError) as exc:
            raise TypeError(f"orient_towards must be a finite 3-vector of numbers, got {orient_towards!r}") from exc
        if view.shape != (3,) or not np.isfinite(view).all():
            raise ValueError(f"orient_towards must be a finite 3-vector, got {orient_towards!r}")
        view = view.tolist()
    lens = as_lengths(lengths, len(pts))
    native = _native.estimate_normals_open3d if neighborhood == "open3d" else _native.estimate_normals
    normals = native(pts, lens, k, r, view, thread_count(num_threads))
    return normals.astype(pts.dtype, copy=False)


@dataclass
class KPConvPyramid:
    """The KPConv input pyramid of a stacked batch (KPConv's, as the GCNet release builds it).

    For level ``l`` (0 = finest): ``points[l]`` (N_l, 3) and ``lengths[l]`` (B,);
    ``neighbors[l]`` (N_l, K) level-l neighbours within ``radii[l]``. For ``l < L - 1``:
    ``subsampling[l]`` (N_{l+1}, K) level-l neighbours of each level-(l+1) point within
    ``radii[l]`` (pooling), ``upsampling[l]`` (N_l, K') level-(l+1) neighbours of each
    level-l point within ``2 radii[l]``, nearest first (column 0 is the nearest coarse point),
    and ``parents[l]`` (N_l,) int64: the level-(l+1) row whose voxel each level-l point was
    averaged into (its barycentre's row; per-point values average onto level l+1 through it).
    Padding is the support count, as everywhere.
    """

    points: list[np.ndarray]
    lengths: list[np.ndarray]
    neighbors: list[np.ndarray]
    subsampling: list[np.ndarray]
    upsampling: list[np.ndarray]
    parents: list[np.ndarray]
    voxel_sizes: list[float]
    radii: list[float]

    @property
    def num_levels(self) -> int:
        return len(self.points)


def kpconv_pyramid(
    points,
    lengths,
    first_voxel: float,
    num_levels: int,
    conv_radius: float,
    neighbor_limits: Sequence[int | None] | None = None,
    *,
    upsample_neighbors: int = 1,
    row_order: str = "sorted",
    search: str = "fast",
    num_threads=None,
) -> KPConvPyramid:
    """Build the whole KPConv input pyramid in one native call, as the KPConv-family releases do.

    Level 0 is ``points`` grid-subsampled at ``first_voxel`` on the origin grid
    (``grid_subsample(cells="origin")``, which leaves a cloud already voxelised at
    ``first_voxel`` as it is: the releases take such a fragment's points unchanged); level
    ``l`` subsamples level ``l - 1`` at ``first_voxel * 2^l`` in KPConv's cells
    (``grid_subsample(cells="kpconv")``), so the levels of the GCNet release are reproduced
    point for point. Conv radius of level ``l``: ``first_voxel * conv_radius * 2^l``.

    ``row_order="kpconv"`` and ``search="kpconv"`` make it the very batch the releases' collate
    builds for a voxelised fragment: level 0 in the input's order (``grid_subsample(
    order="first")``, so such a fragment keeps its file order), the coarser levels in the order
    of KPConv's subsampling (``order="kpconv"``), and every neighbour, pooling and upsampling
    list from KPConv's own search (``radius_neighbors(search="kpconv")``: ties in its order,
    within the radius strictly). The GCNet network takes a ball query's first neighbours in
    index order, so the row order reaches its descriptors. The defaults sort every level by
    voxel and break ties by index, with the faster search.

    Args:
        points: (N, 3) float32/float64 stacked clouds.
        lengths: (B,) point counts, or None for one cloud.
        first_voxel: voxel of level 0, > 0.
        num_levels: number of levels, 1 to 32.
        conv_radius: conv radius in voxels (2.5 for 3DMatch).
        neighbor_limits: per level, the most conv/pooling neighbours kept (None or 0 = all).
        upsample_neighbors: columns of the upsampling lists (1 = nearest coarse point only).
        row_order: ``"sorted"`` or ``"kpconv"``, see above.
        search: ``"fast"`` or ``"kpconv"``, see above.
    """
    if row_order not in ("sorted", "kpconv"):
        raise ValueError(f'row_order must be "sorted" or "kpconv", got {row_order!r}')
    if search not in ("fast", "kpconv"):
        raise ValueError(f'search must be "fast" or "kpconv", got {search!r}')
    pts = as_points(points)
    lens = as_lengths(lengths, len(pts))
    dl = positive_float(first_voxel, "first_voxel")
    levels = positive_int(num_levels, "num_levels", maximum=MAX_LEVELS)
    radius = positive_float(conv_radius, "conv_radius")
    coarsest = dl * radius * 2 ** (levels - 1)
    if coarsest > MAX_COORDINATE:
        raise ValueError(
            f"first_voxel * conv_radius * 2**(num_levels - 1) = {coarsest:g}, the coarsest level's conv radius, must be "
            f"at most {MAX_COORDINATE:.0e} (the kernels' float32 working precision): lower first_voxel, conv_radius or "
            "num_levels"
        )
    if neighbor_limits is None:
        neighbor_limits = [None] * levels
    neighbor_limits = list(neighbor_limits)
    if len(neighbor_limits) != levels:
        raise ValueError(f"neighbor_limits must have one entry per level ({levels}), got {len(neighbor_limits)}")
    limits = [0 if v is None or v == 0 else positive_int(v, "neighbor_limits") for v in neighbor_limits]
    up = positive_int(upsample_neighbors, "upsample_neighbors")
    out = _native.kpconv_pyramid(pts, lens, dl, levels, radius, limits, up, row_order, search,
                                 thread_count(num_threads))
    return KPConvPyramid(
        points=[p.astype(pts.dtype, copy=False) for p in out["points"]],
        lengths=list(out["lengths"]),
        neighbors=list(out["neighbors"]),
        subsampling=list(out["subsampling"]),
        upsampling=list(out["upsampling"]),
        parents=list(out["parents"]),
        voxel_sizes=[dl * 2**level for level in range(levels)],
        radii=[dl * radius * 2**level for level in range(levels)],
    )


class PPFResult(NamedTuple):
    neighbors: np.ndarray  # (N, k) int32, nearest first, padded with N
    features: np.ndarray  # (N, k, 4) float32, zero where padded


def ppf(points, normals, radius: float, k: int = 64, lengths=None, *, num_threads=None) -> PPFResult:
    """Point pair features of every point with its nearest neighbours (GCNet's geometry-guided encoding).

    The GCNet network does not use this: it computes its own, the release's, from a ball query
    in index order (:mod:`gcnet.model.gge`).

    Row ``i`` lists the at most ``k`` nearest points of the same cloud within ``radius``
    (inclusive), nearest first with ties broken by index; the point itself is among them (at
    distance 0, so only exact duplicates of lower index can precede it). For each neighbour
    ``j``, with ``d = x_j - x_i``::

        features[i, c] = (angle(d, n_i), angle(d, n_j), angle(n_i, n_j), |d|)

    where ``angle(a, b) = atan2(|a x b|, a . b)`` lies in [0, pi] and is 0 for a zero vector
    (so the point itself gets ``(0, 0, 0, 0)``). Computed in float32 on per-cloud re-centred
    coordinates; the result is the same for any thread count.

    Args:
        points: (N, 3) float32/float64 stacked clouds.
        normals: (N, 3) float32/float64 unit normals, one per point (used as given, not
            re-normalised), e.g. from :func:`estimate_normals`.
        radius: neighbourhood radius, > 0 (0.8 m for 3DMatch).
        k: columns per row, >= 1; rows with fewer neighbours are padded (``MemoryError`` when
            the (N, k, 4) features would take more than 4 GiB).
        lengths: (B,) point counts of a stacked batch, or None for one cloud.

    Returns:
        ``PPFResult(neighbors, features)``: int32 (N, k) indices into ``points`` padded with
        ``N``, and float32 (N, k, 4) features, zero where padded.
    """
    pts = as_points(points)
    nrm = as_normals(normals, len(pts))
    r = as_radius(radius, "radius")
    k = positive_int(k, "k")
    lens = as_lengths(lengths, len(pts))
    neighbors, features = _native.ppf(pts, nrm, lens, r, k, thread_count(num_threads))
    return PPFResult(neighbors, features)
