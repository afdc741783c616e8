"""GCNet input batches: one scan pair turned into the KPConv pyramid and superpoint normals.

:func:`prepare_pair` produces exactly the batch of ``docs/model_interfaces.md`` (a dict of CPU
torch tensors, one pair per batch); :func:`batch_to_device` moves it; :func:`calibrate_neighbor_limits`
measures the per-level neighbour limits on a dataset. The training dataset of prepared batches
is :mod:`gcnet.model.training_pairs`.

Every geometric step is a native kernel of :mod:`gcnet.geometry`; this module only orders them
(the names below are fields of ``config.inputs``, except ``config.loss.pos_radius``):

1. each cloud is voxelised at ``first_voxel`` (:func:`~gcnet.geometry.grid_subsample`) and capped
   at ``max_points`` voxels (a random subset drawn from ``rng`` when augmenting, a fixed-seed
   subset otherwise; rows keep their order). With ``collate == "release"`` the voxels
   come in the order of their first points, so a fragment already voxelised at ``first_voxel``
   keeps its file order, which is the release's level 0; with ``"fast"`` they are sorted by voxel;
2. :func:`~gcnet.geometry.kpconv_pyramid` of the stacked pair with ``neighbor_limits`` (its
   level-0 re-gridding is idempotent on voxel barycentres; its coarser levels are KPConv's grid
   cells, so a fragment gets the levels the authors' release builds for it). ``"release"``
   builds the release's very batch: the coarser levels' rows in the order of KPConv's
   subsampling and every neighbour, pooling and upsampling list from KPConv's own search, ties
   in its order (``row_order="kpconv", search="kpconv"``); the network's ball query takes
   neighbours in index order, so only the same rows in the same order give the release's
   descriptors. ``"fast"`` sorts the rows and breaks ties by index;
3. augmentation (``augment=True``, the release's training augmentation): one cloud, chosen at random, is rotated about its
   frame's origin (by up to ``augment_rotation`` degrees; 180 = uniform over SO(3)) at every
   pyramid level, and ``T_target_source`` is updated to match; then uniform noise of
   +-``augment_noise`` is added to the level-0 points of both clouds. Rotating the built pyramid
   rather than the raw cloud keeps every neighbour list valid (distances do not change) and
   avoids re-gridding a pre-voxelised fragment in a rotated frame, which drops about a third of
   a 3DMatch fragment's points;
4. normals of the level-0 points (:func:`~gcnet.geometry.estimate_normals`, radius
   ``normal_radius``, at most ``normal_max_nn`` neighbours; Open3D's own normals with
   ``"release"``, as the release computes them, our PCA with ``"fast"``), oriented towards
   ``normal_orient`` given in each cloud's own frame (the sensor position; it moves with a
   rotated cloud), then carried up the pyramid as the release does: the normal of a level-l
   point is the plain mean of the level-(l-1) normals of its voxel (the pyramid's ``parents``),
   not renormalised, so the superpoint normals are nested averages whose length says how flat
   the superpoint is.
   The network computes its point pair features from them;
5. with a known ``T_target_source``: every (source row, target index) pair of level-0 points
   closer than ``pos_radius`` after mapping the source by T (:func:`~gcnet.geometry.radius_neighbors`).
"""

from __future__ import annotations

import math
import numbers
from typing import Any

import numpy as np
import torch

from .. import geometry
from .._validation import as_points
from ..transforms import (apply, as_transform, axis_angle, compose, from_rotation_translation, invert, random_rotation,
                          rotate)
from .config import InputsConfig, as_config

__all__ = [
    "MIN_POINTS",
    "prepare_pair",
    "batch_to_device",
    "calibrate_neighbor_limits",
]

# Fewest level-0 points (voxels) a cloud may have: a normal needs a plane through 3 points.
MIN_POINTS = 3

# Seed of the max_points subset when not augmenting: the same voxels are kept on every call.
_SUBSET_SEED = 0


# ------------------------------------------------------------------------------- arguments


def _rng(rng) -> np.random.Generator:
    """A Generator from a Generator, a non-negative int seed, or None (seed 0)."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None:
        return np.random.default_rng(0)
    if isinstance(rng, bool) or not isinstance(rng, numbers.Integral) or rng < 0:
        raise TypeError(f"rng must be a numpy Generator, a non-negative int seed or None, got {rng!r}")
    return np.random.default_rng(int(rng))


def _cloud(value, name: str) -> np.ndarray:
    if value is None:
        raise ValueError(f"{name} must be an (N, 3) point array, got None")
    pts = as_points(value, name)
    if len(pts) == 0:
        raise ValueError(f"{name} is empty: a cloud needs at least {MIN_POINTS} points")
    if not np.isfinite(pts).all():
        raise ValueError(f"{name} contains NaN or infinite coordinates")
    return pts


def _augment_rotation(rng: np.random.Generator, max_degrees: float) -> np.ndarray:
    """A random rotation of at most ``max_degrees``: uniform over SO(3) from 180 degrees on, else
    a uniform random axis and an angle uniform in [0, max_degrees]."""
    if max_degrees >= 180.0:
        return random_rotation(rng)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    return axis_angle(axis, math.radians(rng.uniform(0.0, max_degrees)))


# ------------------------------------------------------------------------------- level 0


def _level0(source: np.ndarray, target: np.ndarray, inputs: InputsConfig, rng: np.random.Generator | None,
            num_threads) -> tuple[np.ndarray, np.ndarray]:
    """Voxelised, capped stacked pair: ``(points (n_s + n_t, 3) float64, lengths (2,) int64)``.

    ``rng`` draws the max_points subsets; None uses the fixed seed ``_SUBSET_SEED``.
    """
    stacked = np.concatenate([source.astype(np.float64, copy=False), target.astype(np.float64, copy=False)])
    order = "first" if inputs.collate == "release" else "sorted"
    grid = geometry.grid_subsample(stacked, inputs.first_voxel, [len(source), len(target)], order=order,
                                   num_threads=num_threads)
    pick = rng if rng is not None else np.random.default_rng(_SUBSET_SEED)
    clouds, lengths = [], []
    start = 0
    for name, n in zip(("source", "target"), grid.lengths.tolist()):
        cloud = grid.points[start : start + n]
        start += n
        if n < MIN_POINTS:
            raise ValueError(
                f"{name} has {n} point(s) after voxelisation at inputs.first_voxel={inputs.first_voxel}: "
                f"at least {MIN_POINTS} are needed"
            )
        if n > inputs.max_points:
            keep = np.sort(pick.choice(n, size=inputs.max_points, replace=False))
            cloud = cloud[keep]
        clouds.append(cloud)
        lengths.append(len(cloud))
    return np.concatenate(clouds), np.asarray(lengths, dtype=np.int64)


def _pyramid(points: np.ndarray, lengths: np.ndarray, inputs: InputsConfig, limits,
             num_threads) -> geometry.KPConvPyramid:
    release = inputs.collate == "release"
    return geometry.kpconv_pyramid(
        points, lengths, inputs.first_voxel, inputs.num_levels, inputs.conv_radius, limits,
        upsample_neighbors=1, row_order="kpconv" if release else "sorted", search="kpconv" if release else "fast",
        num_threads=num_threads,
    )


def _cell_means(values: np.ndarray, parents: np.ndarray, num_cells: int) -> np.ndarray:
    """float64 (num_cells, F): the mean of the rows of ``values`` (N, F) that ``parents`` (N,)
    sends to each cell (every cell of a pyramid level has at least one member)."""
    counts = np.bincount(parents, minlength=num_cells)
    sums = [np.bincount(parents, weights=values[:, c], minlength=num_cells) for c in range(values.shape[1])]
    return np.stack(sums, axis=1) / counts[:, None]


def _rows(lengths: np.ndarray) -> tuple[slice, slice]:
    n_s = int(lengths[0])
    return slice(0, n_s), slice(n_s, n_s + int(lengths[1]))


# astype, not ascontiguousarray(dtype=...): the latter converts int32 -> int64 some 20x slower.
def _index_tensor(array: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(array.astype(np.int64, copy=False)))


def _float_tensor(array: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(np.ascontiguousarray(array.astype(np.float32, copy=False)))


# ------------------------------------------------------------------------------- the batch


def prepare_pair(
    source,
    target,
    config,
    *,
    T_target_source=None,
    augment: bool = False,
    rng=None,
    num_threads=None,
) -> dict[str, Any]:
    """The GCNet batch of one pair (``docs/model_interfaces.md``), as CPU torch tensors.

    Args:
        source: (N, 3) float32/float64 points (array or tensor) in the source frame.
        target: (M, 3) float32/float64 points in the target frame.
        config: a :class:`~gcnet.model.config.GCNetConfig` (or a preset name / anything
            :func:`~gcnet.model.config.get_config` accepts).
        T_target_source: optional 4x4 ground truth mapping source points into the target frame;
            given, the batch carries ``"T_target_source"`` and ``"correspondences"``.
        augment: apply the release's training augmentation (random rotation of one cloud, uniform
            noise, random max_points subset); the returned ``"T_target_source"`` accounts for it.
        rng: numpy Generator or int seed for every random draw (None: seed 0); with
            ``augment=False`` nothing random happens and the max_points subset has a fixed seed.
        num_threads: OpenMP threads of the native kernels (None: the process default).

    Returns:
        dict with "points", "lengths", "neighbors", "subsampling", "upsampling" (lists over
        levels), "features", "normals" ((N_c, 3) unnormalised nested means at the coarsest
        level), and with T also "T_target_source" and "correspondences". Index tensors are
        int64, float tensors float32.

    Raises:
        ValueError: an empty cloud, a cloud with fewer than ``MIN_POINTS`` voxels, a cloud not of
            shape (N, 3) or with non-finite coordinates, or a T_target_source that is not a 4x4
            rigid transform (each message names the argument).
        TypeError: a cloud that is not floating point.
    """
    config = as_config(config)
    inputs = config.inputs
    src = _cloud(source, "source")
    tgt = _cloud(target, "target")
    T = None if T_target_source is None else as_transform(T_target_source, "T_target_source")
    generator = _rng(rng) if augment else None

    points0, lengths0 = _level0(src, tgt, inputs, generator, num_threads)
    pyr = _pyramid(points0, lengths0, inputs, inputs.neighbor_limits, num_threads)
    levels = [np.array(p, dtype=np.float64) for p in pyr.points]  # caller's frame, own copies
    lengths = [np.asarray(l, dtype=np.int64) for l in pyr.lengths]

    # Sensor position (normal orientation) of each cloud, in that cloud's frame.
    views = [np.asarray(inputs.normal_orient, dtype=np.float64)] * 2
    if augment:
        if inputs.augment_rotation > 0:
            moved = int(generator.integers(2))  # 0: rotate the source, 1: the target
            R = _augment_rotation(generator, float(inputs.augment_rotation))
            for pts, lens in zip(levels, lengths):
                rows = _rows(lens)[moved]
                pts[rows] = rotate(R, pts[rows])
            views[moved] = R @ views[moved]
            A = from_rotation_translation(R, np.zeros(3))
            if T is not None:
                T = compose(T, invert(A)) if moved == 0 else compose(A, T)
        if inputs.augment_noise > 0:
            levels[0] += generator.uniform(-inputs.augment_noise, inputs.augment_noise, size=levels[0].shape)
    levels = [p.astype(np.float32) for p in levels]  # what the batch holds; everything below uses it

    c = inputs.num_levels - 1
    p0, l0 = levels[0], lengths[0]
    neighborhood = "open3d" if inputs.collate == "release" else "fast"
    normals0 = np.concatenate([
        geometry.estimate_normals(p0[rows], k=inputs.normal_max_nn, radius=inputs.normal_radius,
                                  orient_towards=view, neighborhood=neighborhood, num_threads=num_threads)
        for rows, view in zip(_rows(l0), views)
    ])
    normals_c = normals0
    for level in range(c):
        normals_c = _cell_means(normals_c, pyr.parents[level], len(levels[level + 1]))

    batch: dict[str, Any] = {
        "points": [torch.from_numpy(p) for p in levels],
        "lengths": [torch.from_numpy(l.copy()) for l in lengths],
        "neighbors": [_index_tensor(n) for n in pyr.neighbors],
        "subsampling": [_index_tensor(n) for n in pyr.subsampling],
        "upsampling": [_index_tensor(n[:, :1]) for n in pyr.upsampling],
        "features": torch.ones((len(p0), 1), dtype=torch.float32),
        "normals": _float_tensor(normals_c),
    }
    if T is not None:
        src_rows, tgt_rows = _rows(l0)
        batch["T_target_source"] = _float_tensor(T)
        batch["correspondences"] = torch.from_numpy(
            _correspondences(p0[src_rows], p0[tgt_rows], T, config.loss.pos_radius, num_threads)
        )
    return batch


def _correspondences(source: np.ndarray, target: np.ndarray, T: np.ndarray, radius: float, num_threads) -> np.ndarray:
    """int64 (C, 2) (source row, target row) with |T x_i - y_j| < radius, by source row then distance."""
    idx, dist = geometry.radius_neighbors(apply(T, source), target.astype(np.float64), radius,
                                          return_distances=True, num_threads=num_threads)
    hit = (idx < len(target)) & (dist < radius)
    rows, cols = np.nonzero(hit)
    return np.stack([rows.astype(np.int64), idx[rows, cols].astype(np.int64)], axis=1)


def batch_to_device(batch: dict[str, Any], device, *, non_blocking: bool = False) -> dict[str, Any]:
    """A copy of ``batch`` with every tensor (also inside lists / tuples / dicts) on ``device``;
    other values are kept as they are."""

    def move(value):
        if isinstance(value, torch.Tensor):
            return value.to(device, non_blocking=non_blocking)
        if isinstance(value, (list, tuple)):
            return type(value)(move(v) for v in value)
        if isinstance(value, dict):
            return {k: move(v) for k, v in value.items()}
        return value

    if not isinstance(batch, dict):
        raise TypeError(f"batch must be a dict from prepare_pair, got {type(batch).__name__}")
    return move(batch)


# ------------------------------------------------------------------------------- calibration


def calibrate_neighbor_limits(
    dataset,
    config,
    *,
    num_pairs: int = 100,
    percentile: float = 80,
    rng=None,
    num_threads=None,
) -> list[int]:
    """Per-level conv neighbour limits measured on the data (the KPConv / Predator calibration).

    Builds the pyramid of ``num_pairs`` pairs drawn from ``dataset`` without replacement (all
    of them when it has fewer), voxelised and capped as :func:`prepare_pair` does without
    augmentation (rotation does not change neighbour counts, since the pyramid is rotated after
    it is built) and without neighbour limits, counts every level-l point's conv neighbours
    (itself included), and returns per level the smallest count ``v`` such that at least
    ``percentile`` % of the points, pooled over the pairs, have at most ``v`` neighbours (the
    release's cumulative-histogram rule). ``config.inputs.neighbor_limits`` is ignored; store the
    result there (and in the checkpoint).

    Args:
        dataset: a sequence of ``(source, target, T_target_source, metadata)`` items (any gcnet
            pair dataset, or a list).
        config: a GCNetConfig (or a preset name).
        num_pairs: pairs to sample, >= 1.
        percentile: in (0, 100].
        rng: numpy Generator or int seed choosing the pairs and their max_points subsets (None: seed 0).

    Returns:
        ``num_levels`` ints, each >= 1.
    """
    inputs = as_config(config).inputs
    if isinstance(num_pairs, bool) or not isinstance(num_pairs, numbers.Integral) or num_pairs < 1:
        raise ValueError(f"num_pairs must be a positive integer, got {num_pairs!r}")
    if isinstance(percentile, bool) or not isinstance(percentile, numbers.Real) or not 0 < percentile <= 100:
        raise ValueError(f"percentile must be a number in (0, 100], got {percentile!r}")
    n = len(dataset)
    if n == 0:
        raise ValueError("dataset is empty: calibrate_neighbor_limits needs at least one pair")
    generator = _rng(rng)
    chosen = np.arange(n) if num_pairs >= n else np.sort(generator.choice(n, size=num_pairs, replace=False))
    histograms: list[np.ndarray] = [np.zeros(1, dtype=np.int64) for _ in range(inputs.num_levels)]
    for i in chosen.tolist():
        item = dataset[i]
        src, tgt = _cloud(item[0], "source"), _cloud(item[1], "target")
        points0, lengths0 = _level0(src, tgt, inputs, None, num_threads)
        pyr = _pyramid(points0, lengths0, inputs, None, num_threads)
        for level, nb in enumerate(pyr.neighbors):
            counts = (nb < len(nb)).sum(axis=1)
            hist = np.bincount(counts)
            if len(hist) > len(histograms[level]):
                hist[: len(histograms[level])] += histograms[level]
                histograms[level] = hist
            else:
                histograms[level][: len(hist)] += hist
    limits = []
    for hist in histograms:
        cumulative = np.cumsum(hist)
        # smallest v with cumulative[v] >= percentile % of all points
        v = int(np.searchsorted(cumulative, percentile / 100.0 * cumulative[-1], side="left"))
        limits.append(max(v, 1))
    return limits
