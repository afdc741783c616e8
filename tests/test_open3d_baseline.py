"""Method "open3d-fpfh": Open3D's tutorial recipe, through gcnet.methods and gcnet.register."""

from __future__ import annotations

import numpy as np
import pytest

import gcnet
import synthetic_sources
from conftest import REAL_PAIR, SOURCES, read_real_pair
from gcnet import methods
from gcnet.evaluation.metrics import inlier_ratio, transformation_errors

pytest.importorskip("open3d")


@pytest.fixture(scope="module", params=SOURCES)
def kitchen(request):
    """``(source, target, T_target_source)`` of a pair the recipe's 4 cm voxels suit: the real
    3DMatch pair 3dmatch-redkitchen-6-0 where ../shared/data is, and everywhere the synthetic
    KITTI-like LiDAR pair scaled by 4 / 30, so that its 0.3 m scan voxels become 4 cm ones.

    Why not the synthetic indoor pair: on its plain walls and boxes Open3D's FPFH matches poorly
    (measured on the generator's seeds 0-3, 40-80 % overlap: 1.4-2.8 % inliers, two of four
    pairs not registered, 20-60 s each), while the scaled street registers on every seed tried
    (0-3: within 1.3 deg and 0.031, 2.7-11 % inliers at 0.1) in about 10 s.
    """
    if request.param == "synthetic":
        return synthetic_sources.scaled(synthetic_sources.lidar_scans(), 0.04 / 0.3)[:3]
    return read_real_pair(REAL_PAIR, f"register the real 3DMatch pair {REAL_PAIR} with Open3D's recipe as well")


def test_open3d_fpfh_registers_a_pair(kitchen):
    source, target, T_gt = kitchen
    result = methods.get_method("open3d-fpfh", voxel_size=0.04, seed=1)(source, target)
    rre, rte = transformation_errors(result.transformation, T_gt)
    assert result.converged and rre < 15.0 and rte < 0.3  # 3DMatch's success rule (Open3D's RANSAC varies)
    assert set(result.timings) == {"voxelize", "normals", "fpfh", "ransac", "verify"}
    assert result.score is not None and "verification" in result.info
    # The putative correspondences, their points and the inlier mask under the estimate agree.
    corr, src_pts, tgt_pts = result.correspondences, result.info["src_corr_points"], result.info["tgt_corr_points"]
    assert corr.dtype == np.int64 and corr.shape[1] == 2 and src_pts.shape == tgt_pts.shape == (len(corr), 3)
    assert corr[:, 0].max() < result.info["source_points"] and corr[:, 1].max() < result.info["target_points"]
    assert len(np.unique(corr[:, 0])) == len(corr) == len(np.unique(corr[:, 1]))  # mutual: one-to-one
    T = result.transformation
    residual = np.linalg.norm(src_pts @ T[:3, :3].T + T[:3, 3] - tgt_pts, axis=1)
    np.testing.assert_array_equal(result.inlier_mask, residual < 1.5 * 0.04)
    assert 0.02 < inlier_ratio(src_pts, tgt_pts, T_gt) < 0.9
    # Each correspondence point is a voxel centroid, so lies within a voxel of its cloud.
    from scipy.spatial import cKDTree

    assert cKDTree(source).query(src_pts)[0].max() < 0.04 * np.sqrt(3)


def test_open3d_fpfh_through_gcnet_register_with_its_options(kitchen):
    source, target, T_gt = kitchen
    result = gcnet.register(source, target, method="open3d-fpfh", voxel_size="auto", refine=True, num_threads=1)
    rre, rte = transformation_errors(result.transformation, T_gt)
    assert result.converged and rre < 15.0 and rte < 0.3
    assert "icp" in result.timings and result.info["voxel_size"] > 0


def test_open3d_fpfh_gives_up_on_too_few_voxels(rng):
    source = rng.uniform(0, 0.01, (50, 3))
    result = methods.get_method("open3d-fpfh", voxel_size=1.0)(source, source + 0.001)
    assert not result.converged and "fewer than 3 voxels" in result.info["reason"]
    np.testing.assert_array_equal(result.transformation, np.eye(4))


def test_open3d_messages_go_to_stderr_not_into_stdout():
    """Open3D's C++ logger writes to file descriptor 1; inside the methods that call Open3D,
    descriptor 1 is stderr, so a command's table or JSON on stdout stays clean."""
    import subprocess
    import sys

    code = ("import ctypes, sys; from gcnet import _open3d\n"
            "libc = ctypes.CDLL(None)\n"
            "@_open3d.messages_to_stderr()\n"
            "def noisy():\n"
            "    libc.write(1, b'[Open3D WARNING] from C\\n', 24)\n"
            "print('before', flush=True); noisy(); print('after', flush=True)\n")
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stderr
    assert done.stdout.split() == ["before", "after"]
    assert "[Open3D WARNING] from C" in done.stderr
