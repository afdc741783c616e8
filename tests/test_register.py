"""gcnet.register end to end: real pairs against their ground truth, inputs, bad input."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

import gcnet
from gcnet import geometry


def errors(T, T_gt):
    """(rotation error in degrees, translation error) computed with scipy, not gcnet."""
    angle = np.degrees(Rotation.from_matrix(T[:3, :3] @ T_gt[:3, :3].T).magnitude())
    return angle, float(np.linalg.norm(T[:3, 3] - T_gt[:3, 3]))


def load_pair(data_dir, name):
    folder = data_dir / "pairs" / name
    if not folder.is_dir():
        pytest.skip(f"{folder} is absent")
    return (np.load(folder / "source.npy"), np.load(folder / "target.npy"),
            np.loadtxt(folder / "T_target_source.txt"))


@pytest.mark.parametrize("name, max_rre, max_rte", [
    ("3dmatch-redkitchen-6-0", 15, 0.3),
    ("3dmatch-redkitchen-5-0", 15, 0.3),
    ("3dmatch-hotel3-15-8", 15, 0.3),
    ("lidar-outdoor-small_gicp", 15, 0.5),
    ("object-bunny-045-000", 5, 0.01),
])
def test_fpfh_gc_registers_the_real_pairs(data_dir, name, max_rre, max_rte):
    source, target, T_gt = load_pair(data_dir, name)
    result = gcnet.register(source, target)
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


def test_consistent_voting_lifts_the_inlier_ratio(data_dir):
    ratios = {"fpfh": [], "fpfh-gc": []}
    for name in ("3dmatch-redkitchen-6-0", "3dmatch-redkitchen-5-0", "3dmatch-hotel3-15-8"):
        source, target, T_gt = load_pair(data_dir, name)
        for method in ratios:
            result = gcnet.register(source, target, method=method)
            ratios[method].append(_inlier_ratio(source, target, result, T_gt))
    assert np.mean(ratios["fpfh-gc"]) >= 1.4 * np.mean(ratios["fpfh"]), ratios


def test_refine_polishes_the_pose(data_dir):
    source, target, T_gt = load_pair(data_dir, "3dmatch-hotel3-15-8")
    plain = gcnet.register(source, target)
    refined = gcnet.register(source, target, refine=True)
    assert "icp" in refined.timings
    assert errors(refined.transformation, T_gt)[1] <= errors(plain.transformation, T_gt)[1] + 0.01


def test_same_seed_same_result_at_any_thread_count(data_dir):
    source, target, _ = load_pair(data_dir, "3dmatch-redkitchen-6-0")
    one = gcnet.register(source, target, seed=3, num_threads=1)
    two = gcnet.register(source, target, seed=3, num_threads=2)
    np.testing.assert_array_equal(one.transformation, two.transformation)
    np.testing.assert_array_equal(one.correspondences, two.correspondences)


def _every_form_of(points: np.ndarray, folder) -> dict:
    """The same float32 points as every input register() takes: arrays of both dtypes, files
    of each format, an Open3D cloud (legacy and tensor) and a torch tensor where installed."""
    from gcnet import io

    forms = {"float32": points, "float64": points.astype(np.float64),
             "float64 Fortran order": np.asfortranarray(points.astype(np.float64))}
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


def test_frames_far_from_the_origin(data_dir):
    # Kilometre offsets must not cost accuracy: the pipeline re-centres before float32 work.
    source, target, T_gt = load_pair(data_dir, "3dmatch-hotel3-15-8")
    offset = np.array([3.0e3, -2.0e3, 1.0e3])
    shifted_target = target.astype(np.float64) + offset
    T_shift = np.eye(4)
    T_shift[:3, 3] = offset
    result = gcnet.register(source.astype(np.float64), shifted_target)
    rre, rte = errors(result.transformation, T_shift @ T_gt)
    assert rre < 15 and rte < 0.3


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
        gcnet.register(np.zeros((10, 3), np.int32), cloud)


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
