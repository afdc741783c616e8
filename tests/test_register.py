"""gcnet.register end to end: synthetic pairs (everywhere) and real pairs (where ../shared/data is)
against their ground truth, inputs, bad input."""

from __future__ import annotations

import functools

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import gcnet
import synthetic_sources
from conftest import read_real_pair
from gcnet import geometry


def errors(T, T_gt):
    """(rotation error in degrees, translation error) computed with scipy, not gcnet."""
    angle = np.degrees(Rotation.from_matrix(T[:3, :3] @ T_gt[:3, :3].T).magnitude())
    return angle, float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3]))


# The synthetic pairs run everywhere; the real ones (../shared/data/pairs) where the data is.
# Synthetic: tests/synthetic_sources.py, poses exact by construction. The indoor pair's source
# is put under a further random motion (indoor_pair_moved) so that registration cannot lean on
# the fragments' camera frames.


def load_pair(name, what="register the real pair {name} and compare with its ground truth"):
    """``(source, target, T_target_source)`` of a synthetic pair or of ``pairs/<name>``; without
    the shared data a real pair skips, saying ``what`` would run (``{name}``: the pair)."""
    if name == "synthetic-indoor":
        return synthetic_sources.indoor_pair_moved()[:3]
    if name == "synthetic-lidar":
        return synthetic_sources.lidar_scans()[:3]
    return read_real_pair(name, what.format(name=name))


@functools.lru_cache(maxsize=None)
def default_result(name):
    """gcnet.register(source, target) with every default, once per pair and process: several
    tests read it (register is deterministic for a seed, test_same_seed_... checks that)."""
    source, target, _ = load_pair(name)
    return gcnet.register(source, target)


# Synthetic tolerances, from the generator's seeds 0-9 (indoor: 40-80 % overlap, the source
# moved as here) and 0-7 (LiDAR): fpfh-gc stayed within 1.4 deg / 0.065 m indoors (registration
# voxels ~6 cm), 2.0 deg / 0.094 m with the target 3.7 km away (test_frames_far_from_the_origin),
# and within 0.6 deg / 0.12 m on LiDAR (0.3 m scan voxels, ~0.56 m registration voxels). The
# bounds keep a margin of 1.5x or more and are still far tighter than 3DMatch's success rule
# (15 deg, 0.3 m) that the real pairs use.
INDOOR_TOLERANCE = (3.0, 0.15)


@pytest.mark.parametrize("name, max_rre, max_rte", [
    ("synthetic-indoor", *INDOOR_TOLERANCE),
    ("synthetic-lidar", 2, 0.3),
    ("3dmatch-redkitchen-6-0", 15, 0.3),
    ("3dmatch-redkitchen-5-0", 15, 0.3),
    ("3dmatch-hotel3-15-8", 15, 0.3),
    ("lidar-outdoor-small_gicp", 15, 0.5),
    ("object-bunny-045-000", 5, 0.01),
])
def test_fpfh_gc_registers_the_pairs(name, max_rre, max_rte):
    _, _, T_gt = load_pair(name, "register the real pair {name} with fpfh-gc and compare with its ground truth")
    result = default_result(name)
    rre, rte = errors(result.transformation, T_gt)
    assert rre < max_rre and rte < max_rte, (rre, rte)
    # Whether the verification trusts the pose is its calibrated call (measured on many pairs
    # by benchmarks/bench_verification.py), not this file's; its verdict must be consistent.
    assert result.converged == (result.score >= gcnet.verification.DEFAULT_MIN_SCORE)
    assert result.converged or result.info["reason"]
    assert set(result.timings) >= {"voxelize", "normals", "fpfh", "voting", "ransac"}


def _inlier_ratio(source, target, result, T_gt, radius=0.10):
    # Correspondences index the voxelised clouds; rebuild them the same way.
    voxel = result.info["voxel_size"]
    src = geometry.grid_subsample(source, voxel).points.astype(np.float64)
    tgt = geometry.grid_subsample(target, voxel).points.astype(np.float64)
    c = result.correspondences
    moved = src[c[:, 0]] @ T_gt[:3, :3].T + T_gt[:3, 3]
    return float(np.mean(np.linalg.norm(moved - tgt[c[:, 1]], axis=1) < radius)) if len(c) else 0.0


# The real pairs: fpfh-gc's inlier ratio averages at least 1.4x fpfh's over three 3DMatch pairs.
# One synthetic pair alone varies more: over the generator's seeds 0-9 the lift was 1.16x - 3.7x
# (2.05x on the seed used here), so the single pair must show at least 1.1x.
@pytest.mark.parametrize("names, min_lift", [
    (("synthetic-indoor",), 1.1),
    (("3dmatch-redkitchen-6-0", "3dmatch-redkitchen-5-0", "3dmatch-hotel3-15-8"), 1.4),
], ids=["synthetic", "3dmatch"])
def test_consistent_voting_lifts_the_inlier_ratio(names, min_lift):
    ratios = {"fpfh": [], "fpfh-gc": []}
    for name in names:
        source, target, T_gt = load_pair(name, "compare fpfh-gc's inlier ratio with fpfh's on three real 3DMatch "
                                               "pairs ({name}, ...)")
        ratios["fpfh"].append(_inlier_ratio(source, target, gcnet.register(source, target, method="fpfh"), T_gt))
        ratios["fpfh-gc"].append(_inlier_ratio(source, target, default_result(name), T_gt))  # fpfh-gc: the default
    assert np.mean(ratios["fpfh-gc"]) >= min_lift * np.mean(ratios["fpfh"]), ratios


@pytest.mark.parametrize("name", ["synthetic-indoor", "3dmatch-hotel3-15-8"])
def test_refine_polishes_the_pose(name):
    source, target, T_gt = load_pair(name, "check that refine=True polishes the pose of the real pair {name}")
    plain = default_result(name)
    refined = gcnet.register(source, target, refine=True)
    assert "icp" in refined.timings
    assert errors(refined.transformation, T_gt)[1] <= errors(plain.transformation, T_gt)[1] + 0.01


@pytest.mark.parametrize("name", ["synthetic-indoor", "3dmatch-redkitchen-6-0"])
def test_same_seed_same_result_at_any_thread_count(name):
    source, target, _ = load_pair(name, "register the real pair {name} with 1 and 2 threads and compare")
    one = gcnet.register(source, target, seed=3, num_threads=1)
    two = gcnet.register(source, target, seed=3, num_threads=2)
    np.testing.assert_array_equal(one.transformation, two.transformation)
    np.testing.assert_array_equal(one.correspondences, two.correspondences)


def _every_form_of(points: np.ndarray, folder) -> dict:
    """The same float32 points as every input register() takes: arrays of both dtypes, files
    of each format, an Open3D cloud (legacy and tensor) and a torch tensor where installed."""
    from gcnet import io

    forms = {"float32": points, "float64": points.astype(np.float64),
             "float64 Fortran order": np.asfortranarray(points.astype(np.float64)),
             "list": points.tolist(), "tuple": tuple(map(tuple, points.tolist()))}
    # Binary formats keep the float32 values; a text .xyz holds decimals, other numbers.
    for suffix in (".ply", ".pcd", ".npy"):
        path = folder / f"cloud{suffix}"
        io.write_points(path, points)
        forms[suffix] = str(path)
    try:
        import open3d as o3d

        forms["open3d legacy"] = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points.astype(np.float64)))
        forms["open3d tensor"] = o3d.t.geometry.PointCloud(o3d.core.Tensor(points))
    except ImportError:
        pass
    try:
        import torch

        forms["torch"] = torch.from_numpy(points.copy())
        forms["torch requires_grad"] = torch.from_numpy(points.astype(np.float64)).requires_grad_()
    except ImportError:
        pass
    return forms


@pytest.mark.parametrize("method", ["fpfh-gc", "fpfh"])
@pytest.mark.slow
def test_every_input_form_of_the_same_points_gives_the_identical_pose(tmp_path, method):
    """Same points, same answer: the front door brings every form to one canonical array, so
    poses are bit-identical (a float32 and a float64 copy used to differ by degrees)."""
    from gcnet.data.synthetic import indoor_pair

    source, target, _, _ = indoor_pair(11, (0.5, 1.0))
    reference = gcnet.register(source, target, method=method)
    forms = _every_form_of(source, tmp_path)
    assert {"float32", "float64", ".ply", ".pcd", ".npy"} <= set(forms)
    for name, form in forms.items():
        result = gcnet.register(form, target, method=method)
        assert np.array_equal(result.transformation, reference.transformation), name
        assert result.score == reference.score, name
    # The target side goes through the same door.
    result = gcnet.register(source, target.astype(np.float64), method=method)
    assert np.array_equal(result.transformation, reference.transformation)


def test_integer_coordinates_give_the_pose_of_their_float_values(tmp_path):
    """Integer coordinates (millimetres, as a scanner's quantised output) are converted exactly:
    int32 / int64 / uint16 arrays, a list of ints and an integer .npy give bit for bit the pose
    of the same values as float64 (the oracle) and float32 (exact below 2**24)."""
    from gcnet.data.synthetic import indoor_pair

    source, target, _, _ = indoor_pair(11, (0.5, 1.0))
    mm = np.round((source - source.min(axis=0)) * 1000).astype(np.int64)  # non-negative, < 2**16
    target_mm = np.round((target - source.min(axis=0)) * 1000)
    assert mm.max() < 2**16
    reference = gcnet.register(mm.astype(np.float64), target_mm, method="fpfh")
    np.save(tmp_path / "mm.npy", mm.astype(np.int32))
    forms = {"float32": mm.astype(np.float32), "int32": mm.astype(np.int32), "int64": mm, "uint16": mm.astype(np.uint16),
             "list of ints": mm.tolist(), "int32 .npy": str(tmp_path / "mm.npy")}
    for name, form in forms.items():
        result = gcnet.register(form, target_mm, method="fpfh")
        assert np.array_equal(result.transformation, reference.transformation), name
        assert result.score == reference.score, name
    result = gcnet.register(mm, target_mm.astype(np.int32), method="fpfh")  # the target side too
    assert np.array_equal(result.transformation, reference.transformation)


def test_what_float64_cannot_hold_is_refused_naming_the_argument():
    cloud = np.random.default_rng(0).random((500, 3))
    huge = np.zeros((500, 3), np.int64)
    huge[7, 2] = 2**53 + 1
    with pytest.raises(ValueError, match=r"source.*2\*\*53"):
        gcnet.register(huge, cloud)
    with pytest.raises(ValueError, match=r"target.*2\*\*53"):
        gcnet.register(cloud, huge.tolist())
    mixed = cloud.tolist()
    mixed[3][0] = 2**60 + 1  # numpy would round it silently among floats
    with pytest.raises(ValueError, match="source"):
        gcnet.register(mixed, cloud)
    for dtype in (np.bool_, np.complex128, object, "U8"):
        with pytest.raises(TypeError, match="target"):
            gcnet.register(cloud, cloud.astype(dtype) if dtype != "U8" else cloud.astype(str))


@pytest.mark.parametrize("name, max_rre, max_rte", [("synthetic-indoor", *INDOOR_TOLERANCE), ("3dmatch-hotel3-15-8", 15, 0.3)])
def test_frames_far_from_the_origin(name, max_rre, max_rte):
    # Kilometre offsets must not cost accuracy: the pipeline re-centres before float32 work.
    source, target, T_gt = load_pair(name, "register the real pair {name} with its target 3.7 km from the origin")
    offset = np.array([3.0e3, -2.0e3, 1.0e3])
    shifted_target = target.astype(np.float64) + offset
    T_shift = np.eye(4)
    T_shift[:3, 3] = offset
    result = gcnet.register(source.astype(np.float64), shifted_target)
    rre, rte = errors(result.transformation, T_shift @ T_gt)
    assert rre < max_rre and rte < max_rte, (rre, rte)


def test_bad_input_is_refused_clearly():
    rng = np.random.default_rng(0)
    cloud = rng.random((500, 3))
    with pytest.raises(ValueError, match="source"):
        gcnet.register(cloud[:2], cloud)
    bad = cloud.copy()
    bad[3, 1] = np.nan
    with pytest.raises(ValueError, match="target"):
        gcnet.register(cloud, bad)
    with pytest.raises(ValueError, match="method"):
        gcnet.register(cloud, cloud, method="no-such-method")
    with pytest.raises(ValueError, match="voxel_size"):
        gcnet.register(cloud, cloud, voxel_size=-1.0)
    with pytest.raises(TypeError, match="source"):
        gcnet.register(np.zeros((10, 3), np.bool_), cloud)
    with pytest.raises(ValueError, match="source"):  # a ragged list
        gcnet.register([[0.0, 1.0, 2.0], [3.0, 4.0]], cloud)


@pytest.mark.parametrize("shape", ["collinear", "coplanar"])
def test_degenerate_geometry_is_not_claimed_as_converged(shape):
    rng = np.random.default_rng(1)
    t = rng.random((3000, 1))
    if shape == "collinear":
        cloud = t * np.array([[1.0, 2.0, 0.5]])
    else:
        cloud = np.c_[rng.random((3000, 2)), np.zeros(3000)]
    R = Rotation.from_euler("xyz", [10, 20, 30], degrees=True).as_matrix()
    result = gcnet.register(cloud @ R.T, cloud)
    assert not result.converged
    assert "degenerate" in result.info["reason"]


def test_clouds_of_wildly_different_scale_do_not_crash():
    rng = np.random.default_rng(2)
    small = rng.random((2000, 3)) * 0.01
    large = rng.random((2000, 3)) * 100.0
    result = gcnet.register(small, large)
    assert result.transformation.shape == (4, 4)
    if result.converged:  # whatever it claims must at least be a rigid transform
        R = result.transformation[:3, :3]
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-6)
