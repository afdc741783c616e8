"""gcnet.model.inputs and gcnet.model.training_pairs: the GCNet batch of docs/model_interfaces.md,
checked against numpy oracles (brute-force correspondences, hand-computed percentiles) and
closed-form geometry (rigidly moved clouds, planes with a known sensor)."""

from __future__ import annotations

import math
import pickle

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree
from scipy.spatial.transform import Rotation

import oracles
from conftest import REAL_PAIR
from gcnet import geometry
from gcnet.data import PairFolder
from gcnet.model.config import get_config
from gcnet.model.inputs import MIN_POINTS, batch_to_device, calibrate_neighbor_limits, prepare_pair
from gcnet.model.training_pairs import GCNetPairs, collate_single

LIST_KEYS = ("points", "lengths", "neighbors", "subsampling", "upsampling")


def config(**changes):
    return get_config("tiny", **changes)


def rigid(rng, translation: float = 1.0) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.random(random_state=int(rng.integers(1 << 31))).as_matrix()
    T[:3, 3] = rng.uniform(-translation, translation, 3)
    return T


def move(T, points) -> np.ndarray:
    return np.asarray(points, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]


def room_cloud(rng, n: int = 6000, size: float = 1.6) -> np.ndarray:
    """Points on a floor, two walls and a ball: a small indoor-like scene, float32."""
    parts = []
    m = n // 4
    u = rng.uniform(0, size, (m, 2))
    parts.append(np.c_[u, np.zeros(m)])  # floor z = 0
    parts.append(np.c_[u[:, 0], np.zeros(m), u[:, 1]])  # wall y = 0
    parts.append(np.c_[np.zeros(m), u])  # wall x = 0
    d = rng.normal(size=(n - 3 * m, 3))
    parts.append(0.3 * d / np.linalg.norm(d, axis=1, keepdims=True) + [0.9, 0.9, 0.5])
    return (np.concatenate(parts) + rng.normal(scale=0.002, size=(n, 3))).astype(np.float32)


def lattice_surface(rng, spacing: float = 0.06, side: int = 28) -> np.ndarray:
    """A wavy height field sampled on a regular lattice: any two points are >= spacing
    apart, so at first_voxel 0.025 every point is alone in its voxel in any frame."""
    g = (np.arange(side) * spacing)
    x, y = np.meshgrid(g, g, indexing="ij")
    z = 0.15 * np.sin(2.0 * x) * np.cos(1.5 * y)
    pts = np.c_[x.ravel(), y.ravel(), z.ravel()] + rng.uniform(-0.5, 0.5, 3)
    return pts.astype(np.float64)


def overlapping_pair(rng, n: int = 6000):
    scene = room_cloud(rng, n)
    T = rigid(rng)
    source = scene[scene[:, 0] < 1.2]
    target = move(T, scene[scene[:, 0] > 0.4]).astype(np.float32)
    return source, target, T


def batch_equal(a, b) -> bool:
    if a.keys() != b.keys():
        return False
    for key in a:
        va, vb = a[key], b[key]
        if isinstance(va, list):
            if len(va) != len(vb) or not all(x.shape == y.shape and torch.equal(x, y) for x, y in zip(va, vb)):
                return False
        elif va.shape != vb.shape or not torch.equal(va, vb):
            return False
    return True


@pytest.fixture(autouse=True)
def one_thread(restore_num_threads):
    """One native thread by default: on a busy 2-core machine OpenMP teams of 2 run 10x slower.
    Tests that compare thread counts pass num_threads explicitly."""
    import gcnet

    gcnet.set_num_threads(1)


# ------------------------------------------------------------------------------ the batch layout


def test_keys_shapes_dtypes_and_sentinels(rng):
    cfg = config(neighbor_limits=[20, None, 15, 12])
    source, target, T = overlapping_pair(rng)
    batch = prepare_pair(source, target, cfg, T_target_source=T)
    L = cfg.inputs.num_levels
    assert set(batch) == {*LIST_KEYS, "features", "normals", "T_target_source", "correspondences"}
    assert [len(batch[k]) for k in LIST_KEYS] == [L, L, L, L - 1, L - 1]

    # level 0 is each cloud voxelised in its own frame, source rows first
    grid = geometry.grid_subsample(np.concatenate([source, target]).astype(np.float64), cfg.inputs.first_voxel,
                                   [len(source), len(target)])
    np.testing.assert_allclose(batch["points"][0].numpy(), grid.points, atol=1e-6)
    np.testing.assert_array_equal(batch["lengths"][0].numpy(), grid.lengths)

    # everything equals the native pyramid of that level 0 (limits honoured, None = no limit)
    pyr = geometry.kpconv_pyramid(grid.points, grid.lengths, cfg.inputs.first_voxel, L, cfg.inputs.conv_radius,
                                  cfg.inputs.neighbor_limits)
    sizes = [len(p) for p in batch["points"]]
    for l in range(L):
        pts, lens, nb = batch["points"][l], batch["lengths"][l], batch["neighbors"][l]
        assert pts.dtype == torch.float32 and pts.shape == (sizes[l], 3)
        assert lens.dtype == torch.int64 and lens.shape == (2,) and int(lens.sum()) == sizes[l]
        assert nb.dtype == torch.int64 and nb.shape[0] == sizes[l]
        np.testing.assert_array_equal(nb.numpy(), pyr.neighbors[l])
        np.testing.assert_allclose(pts.numpy(), pyr.points[l], atol=1e-6)
        limit = cfg.inputs.neighbor_limits[l]
        assert limit is None or nb.shape[1] <= limit
        assert int(nb.max()) == sizes[l]  # the sentinel appears (rows of unequal length)
        assert int(nb.min()) >= 0
        # neighbours never cross from one cloud into the other
        n_s = int(lens[0])
        real = nb < sizes[l]
        rows_src = torch.arange(sizes[l])[:, None].expand_as(nb) < n_s
        assert torch.all((nb[real] < n_s) == rows_src[real])
        assert torch.all(nb[:, 0] == torch.arange(sizes[l]))  # nearest first: the point itself
    for l in range(L - 1):
        sub, up = batch["subsampling"][l], batch["upsampling"][l]
        assert sub.dtype == torch.int64 and sub.shape[0] == sizes[l + 1]
        assert 0 <= int(sub.min()) and int(sub.max()) <= sizes[l]
        np.testing.assert_array_equal(sub.numpy(), pyr.subsampling[l])
        assert up.dtype == torch.int64 and up.shape == (sizes[l], 1)
        assert 0 <= int(up.min()) and int(up.max()) <= sizes[l + 1]
        np.testing.assert_array_equal(up.numpy(), pyr.upsampling[l][:, :1])

    assert batch["features"].dtype == torch.float32 and batch["features"].shape == (sizes[0], 1)
    assert torch.all(batch["features"] == 1)
    n_c = sizes[-1]
    normals = batch["normals"]
    assert normals.dtype == torch.float32 and normals.shape == (n_c, 3)
    # the level-0 normals carried up level by level as plain means over each voxel (KPConv's
    # cells of the finer level, per the oracle), not renormalised
    expected = nested_normal_means(batch, cfg)
    np.testing.assert_allclose(normals.numpy(), expected, rtol=0, atol=1e-6)
    norms = np.linalg.norm(expected, axis=1)
    assert norms.max() <= 1 + 1e-6 and norms.min() < 0.99  # some superpoints are not flat

    assert batch["T_target_source"].dtype == torch.float32 and batch["T_target_source"].shape == (4, 4)
    np.testing.assert_allclose(batch["T_target_source"].numpy(), T, atol=1e-6)
    corr = batch["correspondences"]
    assert corr.dtype == torch.int64 and corr.ndim == 2 and corr.shape[1] == 2 and len(corr) > 0
    n_s0, n_t0 = (int(v) for v in batch["lengths"][0])
    assert 0 <= int(corr[:, 0].min()) and int(corr[:, 0].max()) < n_s0
    assert 0 <= int(corr[:, 1].min()) and int(corr[:, 1].max()) < n_t0


def test_presets_choose_their_collate():
    for name in ("3dmatch", "kitti", "mvp"):
        assert get_config(name).inputs.collate == "release"
    for name in ("small", "tiny"):
        assert get_config(name).inputs.collate == "fast"
    with pytest.raises(ValueError, match="collate"):
        get_config("tiny", collate="kpconv")


def test_release_collate_is_the_release_pyramid_of_the_voxels_in_input_order(rng):
    """collate="release": level 0 = the voxels in the order of their first points, then the
    pyramid with KPConv's row order and search, Open3D's normals averaged up its voxels, and the
    same ground truth as "fast" on the same points."""
    cfg = config(collate="release", neighbor_limits=[20, None, 15, 12])
    source, target, T = overlapping_pair(rng)
    batch = prepare_pair(source, target, cfg, T_target_source=T)
    grid = geometry.grid_subsample(np.concatenate([source, target]).astype(np.float64), cfg.inputs.first_voxel,
                                   [len(source), len(target)], order="first")
    np.testing.assert_array_equal(batch["points"][0].numpy(), grid.points.astype(np.float32))
    pyr = geometry.kpconv_pyramid(grid.points, grid.lengths, cfg.inputs.first_voxel, cfg.inputs.num_levels,
                                  cfg.inputs.conv_radius, cfg.inputs.neighbor_limits, row_order="kpconv", search="kpconv")
    for l in range(cfg.inputs.num_levels):
        np.testing.assert_array_equal(batch["points"][l].numpy(), pyr.points[l].astype(np.float32))
        np.testing.assert_array_equal(batch["lengths"][l].numpy(), pyr.lengths[l])
        np.testing.assert_array_equal(batch["neighbors"][l].numpy(), pyr.neighbors[l])
    for l in range(cfg.inputs.num_levels - 1):
        np.testing.assert_array_equal(batch["subsampling"][l].numpy(), pyr.subsampling[l])
        np.testing.assert_array_equal(batch["upsampling"][l].numpy(), pyr.upsampling[l][:, :1])
    p0, n_s = batch["points"][0].numpy(), int(batch["lengths"][0][0])
    normals = np.concatenate([
        geometry.estimate_normals(part, k=cfg.inputs.normal_max_nn, radius=cfg.inputs.normal_radius,
                                  orient_towards=cfg.inputs.normal_orient, neighborhood="open3d")
        for part in (p0[:n_s], p0[n_s:])
    ]).astype(np.float64)
    for l in range(cfg.inputs.num_levels - 1):
        m = len(pyr.points[l + 1])
        sums = np.stack([np.bincount(pyr.parents[l], weights=normals[:, c], minlength=m) for c in range(3)], axis=1)
        normals = sums / np.bincount(pyr.parents[l], minlength=m)[:, None]
    np.testing.assert_allclose(batch["normals"].numpy(), normals, rtol=0, atol=1e-6)
    expected, d = brute_force_correspondences(p0[:n_s], p0[n_s:], T, cfg.loss.pos_radius)
    got = {tuple(r) for r in batch["correspondences"].tolist()}
    near_boundary = {(a, b) for a, b in zip(*np.nonzero(np.abs(d - cfg.loss.pos_radius) < 1e-5))}
    assert got - near_boundary == expected - near_boundary and len(expected) > 100
    fast = prepare_pair(source, target, config(collate="fast", neighbor_limits=cfg.inputs.neighbor_limits),
                        T_target_source=T)
    assert [x.tolist() for x in fast["lengths"]] == [x.tolist() for x in batch["lengths"]]


def nested_normal_means(batch, cfg) -> np.ndarray:
    """float64 (N_c, 3): level-0 normals (the public kernel, as prepare_pair estimates them)
    averaged onto each coarser level through the oracle's KPConv cells of the finer level."""
    p0, (n_s, _) = batch["points"][0].numpy(), batch["lengths"][0].tolist()
    normals = np.concatenate([
        geometry.estimate_normals(part, k=cfg.inputs.normal_max_nn, radius=cfg.inputs.normal_radius,
                                  orient_towards=cfg.inputs.normal_orient)
        for part in (p0[:n_s], p0[n_s:])
    ]).astype(np.float64)
    for l in range(1, cfg.inputs.num_levels):
        finer, lengths = batch["points"][l - 1].numpy(), batch["lengths"][l - 1].numpy()
        _, _, normals, _ = oracles.kpconv_grid_subsample_batch(finer, cfg.inputs.first_voxel * 2**l, lengths, normals)
    return normals


def test_without_ground_truth_no_gt_keys(rng):
    source, target, _ = overlapping_pair(rng)
    batch = prepare_pair(source, target, config())
    assert "T_target_source" not in batch and "correspondences" not in batch
    batch = prepare_pair(source, target, config(), augment=True, rng=3)
    assert "T_target_source" not in batch and "correspondences" not in batch


def test_normals_face_the_sensor(rng):
    """A plane seen from normal_orient: every smoothed normal points to the sensor's side."""
    cfg = config(normal_orient=(0.3, -0.2, 4.0))
    u = rng.uniform(-1.0, 1.0, (5000, 2))
    plane = np.c_[u, np.zeros(len(u))].astype(np.float32)
    batch = prepare_pair(plane, plane.copy(), cfg)
    np.testing.assert_allclose(batch["normals"].numpy(), np.tile([0.0, 0.0, 1.0], (len(batch["normals"]), 1)),
                               atol=1e-4)
    flipped = prepare_pair(plane, plane.copy(), cfg.replace(normal_orient=(0.0, 0.0, -4.0)))
    np.testing.assert_allclose(flipped["normals"].numpy()[:, 2], -1.0, atol=1e-4)


# ------------------------------------------------------------------------------ correspondences


def brute_force_correspondences(source, target, T, radius):
    d = np.linalg.norm(move(T, source)[:, None, :] - np.asarray(target, dtype=np.float64)[None], axis=2)
    i, j = np.nonzero(d < radius)
    return {(a, b) for a, b in zip(i.tolist(), j.tolist())}, d


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_correspondences_match_brute_force(seed):
    rng = np.random.default_rng(seed)
    cfg = config(pos_radius=0.06, safe_radius=0.1)
    source, target, T = overlapping_pair(rng, n=3000)
    for augment in (False, True):
        batch = prepare_pair(source, target, cfg, T_target_source=T, augment=augment, rng=seed)
        n_s = int(batch["lengths"][0][0])
        p0 = batch["points"][0].numpy()
        T_b = batch["T_target_source"].numpy().astype(np.float64)
        expected, d = brute_force_correspondences(p0[:n_s], p0[n_s:], T_b, cfg.loss.pos_radius)
        got = {tuple(r) for r in batch["correspondences"].tolist()}
        assert len(got) == len(batch["correspondences"])  # no duplicates
        near_boundary = {(a, b) for a, b in zip(*np.nonzero(np.abs(d - cfg.loss.pos_radius) < 1e-5))}
        assert got - near_boundary == expected - near_boundary
        assert len(expected) > 100
        # sorted by source row
        rows = batch["correspondences"][:, 0]
        assert torch.all(rows[1:] >= rows[:-1])


# ------------------------------------------------------------------------------ augmentation


@pytest.mark.parametrize("seed", range(6))
def test_augmentation_keeps_ground_truth_consistent(seed):
    rng = np.random.default_rng(100 + seed)
    source = lattice_surface(rng)
    T = rigid(rng)
    target = move(T, source)  # the same points, rigidly moved: exact correspondences
    noise = 0.004
    cfg = config(augment_noise=noise, pos_radius=0.02, safe_radius=0.05)
    for amplitude in (0.0, noise):
        batch = prepare_pair(source, target, cfg.replace(augment_noise=amplitude), T_target_source=T,
                             augment=True, rng=seed)
        n = len(source)
        assert batch["lengths"][0].tolist() == [n, n]  # one point per voxel, nothing merged
        p0 = batch["points"][0].numpy().astype(np.float64)
        T_aug = batch["T_target_source"].numpy().astype(np.float64)
        assert not np.allclose(T_aug, T, atol=1e-3)  # a rotation was applied
        mapped = move(T_aug, p0[:n])
        d = np.linalg.norm(mapped[:, None] - p0[None, n:], axis=2).min(axis=1)
        bound = 2 * math.sqrt(3) * amplitude + 1e-4
        assert d.max() < bound, (amplitude, d.max())
        # the original T no longer fits the augmented clouds
        d_old = np.linalg.norm(move(T, p0[:n])[:, None] - p0[None, n:], axis=2).min(axis=1)
        assert np.median(d_old) > 0.05
        # every source point finds exactly its partner
        corr = batch["correspondences"].numpy()
        assert len(corr) == n
        assert sorted(corr[:, 0].tolist()) == list(range(n)) and sorted(corr[:, 1].tolist()) == list(range(n))
        # the rotated cloud's coarse levels moved with it (pyramid rows stay in one frame per cloud)
        for l in range(1, cfg.inputs.num_levels):
            pts, (n_s, _) = batch["points"][l].numpy(), batch["lengths"][l].tolist()
            d_l = np.linalg.norm(move(T_aug, pts[:n_s])[:, None] - pts[None, n_s:], axis=2).min(axis=1)
            assert np.median(d_l) < cfg.inputs.first_voxel * 2**l


def rotation_angle_deg(R) -> float:
    return math.degrees(math.acos(np.clip((np.trace(R) - 1) / 2, -1, 1)))


def test_augment_rotation_is_bounded_and_zero_means_none(rng):
    source = lattice_surface(rng)
    T = rigid(rng)
    target = move(T, source)
    angles = []
    for seed in range(12):
        batch = prepare_pair(source, target, config(augment_rotation=10.0, augment_noise=0.0), T_target_source=T,
                             augment=True, rng=seed)
        T_aug = batch["T_target_source"].numpy().astype(np.float64)
        # source rotated: T_aug = T A^-1; target rotated: T_aug = A T
        angles.append(min(rotation_angle_deg((np.linalg.inv(T) @ T_aug)[:3, :3]),
                          rotation_angle_deg((T_aug @ np.linalg.inv(T))[:3, :3])))
    assert max(angles) <= 10.0 + 1e-3 and max(angles) > 1.0
    batch = prepare_pair(source, target, config(augment_rotation=0.0, augment_noise=0.0), T_target_source=T,
                         augment=True, rng=0)
    np.testing.assert_allclose(batch["T_target_source"].numpy(), T, atol=1e-6)


def test_augmented_normals_follow_the_moved_sensor(rng):
    """A plane through the origin seen from (0, 0, 4) in both frames (T = I): after rotating one
    cloud, its sensor moves with it, so the rotated cloud's normals must still face it and map
    onto the other cloud's normals by the augmented T."""
    cfg = config(normal_orient=(0.0, 0.0, 4.0), augment_noise=0.0)
    u = rng.uniform(-1.0, 1.0, (3000, 2))
    plane = np.c_[u, np.zeros(len(u))].astype(np.float32)
    would_flip = 0
    for seed in range(6):
        batch = prepare_pair(plane, plane.copy(), cfg, T_target_source=np.eye(4), augment=True, rng=seed)
        n_s = int(batch["lengths"][-1][0])
        normals = batch["normals"].numpy().astype(np.float64)
        R = batch["T_target_source"].numpy().astype(np.float64)[:3, :3]
        np.testing.assert_allclose(normals[:n_s] @ R.T, normals[n_s:], atol=1e-3)
        # one cloud kept its frame: its normals are +z
        unmoved = [np.allclose(part, [0.0, 0.0, 1.0], atol=1e-3) for part in (normals[:n_s], normals[n_s:])]
        assert any(unmoved)
        moved_normal = normals[0] if unmoved[1] else normals[n_s]
        would_flip += moved_normal[2] < 0  # an unmoved sensor would have flipped these
    assert would_flip > 0


# ------------------------------------------------------------------------------ max_points, determinism


def test_max_points_cap(rng):
    source, target, T = overlapping_pair(rng)
    grid = geometry.grid_subsample(np.concatenate([source, target]).astype(np.float64), 0.025,
                                   [len(source), len(target)])
    counts = grid.lengths.tolist()
    cap = min(counts) - 700
    cfg = config(max_points=cap)
    runs = [prepare_pair(source, target, cfg, T_target_source=T) for _ in range(2)]
    assert runs[0]["lengths"][0].tolist() == [cap, cap]
    assert batch_equal(*runs)  # the subset without augmentation is fixed
    # the kept rows are voxels of the uncapped cloud, in the same order
    full_src = grid.points[: counts[0]].astype(np.float32)
    kept = runs[0]["points"][0][:cap].numpy()
    index = {tuple(p): i for i, p in enumerate(full_src.tolist())}
    positions = [index[tuple(p)] for p in kept.tolist()]
    assert positions == sorted(positions)
    # with augmentation the subset depends on rng
    a = prepare_pair(source, target, cfg.replace(augment_rotation=0.0, augment_noise=0.0), augment=True, rng=1)
    b = prepare_pair(source, target, cfg.replace(augment_rotation=0.0, augment_noise=0.0), augment=True, rng=2)
    assert a["lengths"][0].tolist() == [cap, cap]
    assert not torch.equal(a["points"][0], b["points"][0])
    # a cloud under the cap is untouched
    small = prepare_pair(source, target, config(max_points=max(counts) + 1))
    assert small["lengths"][0].tolist() == counts


def test_determinism_for_a_fixed_seed(rng):
    source, target, T = overlapping_pair(rng)
    cfg = config(max_points=2500)
    a = prepare_pair(source, target, cfg, T_target_source=T, augment=True, rng=7)
    b = prepare_pair(source, target, cfg, T_target_source=T, augment=True, rng=np.random.default_rng(7), num_threads=2)
    c = prepare_pair(source, target, cfg, T_target_source=T, augment=True, rng=8)
    assert batch_equal(a, b)
    assert not batch_equal(a, c)
    plain = [prepare_pair(source, target, cfg, T_target_source=T, rng=s) for s in (1, 2)]
    assert batch_equal(*plain)  # without augmentation rng changes nothing


# ------------------------------------------------------------------------------ calibration


def by_hand_limits(pairs, cfg, percentile):
    pooled = [[] for _ in range(cfg.inputs.num_levels)]
    for source, target, _, _ in pairs:
        grid = geometry.grid_subsample(np.concatenate([source, target]).astype(np.float64), cfg.inputs.first_voxel,
                                       [len(source), len(target)])
        pyr = geometry.kpconv_pyramid(grid.points, grid.lengths, cfg.inputs.first_voxel, cfg.inputs.num_levels,
                                      cfg.inputs.conv_radius)
        for l, nb in enumerate(pyr.neighbors):
            pooled[l].extend((nb < len(nb)).sum(axis=1).tolist())
    limits = []
    for counts in pooled:
        counts = sorted(counts)
        limits.append(counts[math.ceil(len(counts) * percentile / 100) - 1])
    return limits


def test_calibrate_neighbor_limits_matches_hand_percentile():
    rng = np.random.default_rng(5)
    pairs = [(*overlapping_pair(rng, n=n), {"name": f"p{i}"}) for i, n in enumerate((2500, 6000))]
    cfg = config(neighbor_limits=[1, 1, 1, 1])  # ignored by the calibration
    for percentile in (80, 100):
        got = calibrate_neighbor_limits(pairs, cfg, num_pairs=10, percentile=percentile)
        assert got == by_hand_limits(pairs, cfg, percentile)
        assert all(isinstance(v, int) for v in got)
    assert got == [max(by_hand_limits([p], cfg, 100)[l] for p in pairs) for l in range(cfg.inputs.num_levels)]
    # a sample of one pair is the hand value of one of the pairs, the same for the same rng
    singles = [by_hand_limits([p], cfg, 80) for p in pairs]
    assert singles[0] != singles[1]
    picked = [calibrate_neighbor_limits(pairs, cfg, num_pairs=1, rng=seed) for seed in range(4)]
    assert all(one in singles for one in picked)
    assert picked[0] == calibrate_neighbor_limits(pairs, cfg, num_pairs=1, rng=0)
    # the limits shape the batch
    limits = by_hand_limits(pairs, cfg, 80)
    batch = prepare_pair(pairs[1][0], pairs[1][1], cfg.replace(neighbor_limits=limits))
    assert [nb.shape[1] for nb in batch["neighbors"]] == limits


# ------------------------------------------------------------------------------ bad input


def test_bad_input_raises_naming_the_argument(rng):
    source, target, T = overlapping_pair(rng, n=2000)
    cfg = config()
    cases = [
        (dict(source=np.zeros((0, 3), np.float32)), "source"),
        (dict(target=np.zeros((0, 3), np.float32)), "target"),
        (dict(source=source[:, :2]), "source"),
        (dict(target=target[None]), "target"),
        (dict(source=source[:2]), "source"),
        (dict(target=np.repeat(target[:1], 50, axis=0)), "target"),  # 50 copies of one point: 1 voxel
        (dict(source=np.where(np.arange(len(source))[:, None] == 3, np.nan, source)), "source"),
        (dict(T_target_source=np.eye(3)), "T_target_source"),
        (dict(T_target_source=2 * np.eye(4)), "T_target_source"),
    ]
    for change, name in cases:
        args = {"source": source, "target": target, "T_target_source": T, **change}
        with pytest.raises(ValueError, match=name):
            prepare_pair(args.pop("source"), args.pop("target"), cfg, **args)
    with pytest.raises(ValueError, match=str(MIN_POINTS)):
        prepare_pair(source[:2], target, cfg)
    with pytest.raises(TypeError, match="source"):
        prepare_pair(source > 0, target, cfg)  # bool: no coordinates (integers are converted)
    with pytest.raises(ValueError, match="num_pairs"):
        calibrate_neighbor_limits([(source, target, T, {})], cfg, num_pairs=0)
    with pytest.raises(ValueError, match="percentile"):
        calibrate_neighbor_limits([(source, target, T, {})], cfg, percentile=0)
    with pytest.raises(ValueError, match="dataset"):
        calibrate_neighbor_limits([], cfg)
    with pytest.raises(ValueError, match="batch_size"):
        collate_single([1, 2])


# ------------------------------------------------------------------------------ torch plumbing


def test_gcnet_pairs_reproducible_per_seed_epoch_index():
    rng = np.random.default_rng(9)
    pairs = [(*overlapping_pair(rng, n=3000), {"name": f"pair-{i}"}) for i in range(3)]
    cfg = config()
    ds = GCNetPairs(pairs, cfg, augment=True, seed=4)
    assert len(ds) == 3
    first = ds[1]
    direct = prepare_pair(pairs[1][0], pairs[1][1], cfg, T_target_source=pairs[1][2], augment=True,
                          rng=np.random.default_rng([4, 0, 1]))
    assert batch_equal(first, direct)
    assert batch_equal(ds[1], first) and batch_equal(ds[-2], first)
    ds.set_epoch(1)
    assert not batch_equal(ds[1], first)
    ds.set_epoch(0)
    assert batch_equal(ds[1], first)
    assert not batch_equal(GCNetPairs(pairs, cfg, augment=True, seed=5)[1], first)
    with pytest.raises(IndexError):
        ds[3]
    with pytest.raises(ValueError, match="seed"):
        GCNetPairs(pairs, cfg, seed=-1)

    # forked workers (the Linux default) after the parent ran the OpenMP kernels: GCNetPairs uses
    # one thread in a forked worker, which libgomp survives, even when asked for 2 threads (a
    # team of 2 deadlocks there); the timeout turns a deadlock into a failure
    threaded = GCNetPairs(pairs, cfg, augment=True, seed=4, num_threads=2)
    for dataset in (ds, threaded):
        dataset[0]  # the parent runs the kernels (with 2 threads for `threaded`) before forking
        loader = torch.utils.data.DataLoader(dataset, batch_size=1, shuffle=False, collate_fn=collate_single,
                                             num_workers=2, multiprocessing_context="fork", timeout=120)
        loaded = list(loader)
        assert len(loaded) == 3 and all(batch_equal(b, ds[i]) for i, b in enumerate(loaded))
    # a spawn / forkserver worker receives a pickled copy, which may use its num_threads
    assert not threaded._unpickled and pickle.loads(pickle.dumps(threaded))._unpickled

    with_meta = GCNetPairs(pairs, cfg, return_metadata=True)
    batch, meta = with_meta[2]
    assert meta["name"] == "pair-2" and "correspondences" in batch


def test_batch_to_device():
    rng = np.random.default_rng(11)
    source, target, T = overlapping_pair(rng, n=2000)
    batch = prepare_pair(source, target, config(), T_target_source=T)
    moved = batch_to_device(batch, torch.device("meta"))
    assert moved.keys() == batch.keys()
    for key, value in moved.items():
        values = value if isinstance(value, list) else [value]
        originals = batch[key] if isinstance(value, list) else [batch[key]]
        assert isinstance(value, type(batch[key]))
        for v, o in zip(values, originals):
            assert v.device.type == "meta" and v.shape == o.shape and v.dtype == o.dtype
    assert batch["points"][0].device.type == "cpu"  # the input is left alone
    with pytest.raises(TypeError, match="batch"):
        batch_to_device([batch], "cpu")


# -------------------------------------------------------------------------- a 3DMatch-like pair


def test_a_3dmatch_like_pair(pair_folder):
    """The 3DMatch configuration on a pair of 2.5 cm fragments read by PairFolder (conftest's
    `pair_folder`: the synthetic indoor pair everywhere, the real redkitchen 6 -> 0 where
    ../shared/data is); correspondences against scipy's cKDTree."""
    root, truth = pair_folder
    source, target, T, _ = PairFolder(root)[REAL_PAIR if truth is None else truth.indoor]
    cfg = get_config("3dmatch")
    batch = prepare_pair(source, target, cfg, T_target_source=T)
    # fragments are voxelised at 2.5 cm already: every point is kept, up to max_points (30,000;
    # the synthetic source has more, the real fragments fewer)
    kept = [min(len(source), cfg.inputs.max_points), min(len(target), cfg.inputs.max_points)]
    assert batch["lengths"][0].tolist() == kept
    assert [nb.shape[1] for nb in batch["neighbors"]] == cfg.inputs.neighbor_limits
    corr = batch["correspondences"].numpy()
    n_s = kept[0]
    p0 = batch["points"][0].numpy()
    d = np.linalg.norm(move(T, p0[corr[:, 0]]) - p0[n_s + corr[:, 1]], axis=1)
    assert d.max() < cfg.loss.pos_radius
    overlap = len(np.unique(corr[:, 0])) / n_s
    assert 0.3 < overlap < 0.8  # meta.json: 52 % at 10 cm; the synthetic pair: 40 - 80 % at 3.75 cm
    # every source point with a target point within pos_radius has a correspondence (scipy)
    nearest, _ = cKDTree(p0[n_s:].astype(np.float64)).query(move(T, p0[:n_s]))
    assert overlap == pytest.approx(np.mean(nearest < cfg.loss.pos_radius), abs=1e-3)
    aug = prepare_pair(source, target, cfg, T_target_source=T, augment=True, rng=0)
    assert aug["lengths"][0].tolist() == kept  # no points lost to a rotated re-gridding
