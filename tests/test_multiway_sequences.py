"""Synthetic scan sequences (gcnet.data.sequences) and trajectory errors
(gcnet.evaluation.trajectory), issue 29.

Oracles: the sequences' poses are checked by the geometry they claim (scans mapped by their
poses into scan 0's frame lie on one another, a perturbed pose does not; each scan's origin is
its sensor); the trajectory metrics against cases computed by hand.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from gcnet.data.sequences import VOXEL_SIZE, indoor_sequence, street_sequence
from gcnet.evaluation.trajectory import RULES, trajectory_errors
from gcnet.transforms import apply, euler_zyx, from_rotation_translation, invert


@pytest.fixture(scope="module", params=["indoor", "street"])
def sequence(request):
    make = indoor_sequence if request.param == "indoor" else street_sequence
    return make(5, scans=6)


def test_consecutive_scans_coincide_in_scan_0s_frame(sequence):
    voxel = VOXEL_SIZE[sequence.kind]
    assert np.array_equal(sequence.poses[0], np.eye(4))
    for i in range(len(sequence) - 1):
        a = apply(sequence.poses[i], sequence.clouds[i])
        b = apply(sequence.poses[i + 1], sequence.clouds[i + 1])
        d, _ = cKDTree(a).query(b)
        overlap = d < 1.5 * voxel
        assert overlap.mean() > 0.2, f"scans {i}, {i + 1} barely overlap"
        assert np.median(d[overlap]) < 0.6 * voxel
        # the oracle can fail: a pose off by 3 degrees (about the sensor's y and z) puts the same
        # points visibly apart
        wrong = sequence.poses[i + 1] @ from_rotation_translation(euler_zyx(*np.radians([3, 3, 0])), (0, 0, 0))
        d_wrong, _ = cKDTree(a).query(apply(wrong, sequence.clouds[i + 1])[overlap])
        assert np.median(d_wrong) > 2 * np.median(d[overlap])


def test_each_scan_is_in_its_sensors_frame(sequence):
    for cloud in sequence.clouds:
        assert cloud.dtype == np.float32 and cloud.ndim == 2 and cloud.shape[1] == 3 and len(cloud) > 500
        if sequence.kind == "indoor":  # OpenCV camera frame: every point in front of the camera
            assert cloud[:, 2].min() > 0 and np.linalg.norm(cloud, axis=1).max() < 6.0
        else:  # the LiDAR 1.73 m above the road: the ground at z = -1.73, nothing beyond 80 m
            assert abs(np.median(cloud[cloud[:, 2] < -1.0, 2]) + 1.73) < 0.2
            assert np.linalg.norm(cloud, axis=1).max() < 81.0


def test_poses_are_rigid_and_the_sensor_moves(sequence):
    for T in sequence.poses:
        assert np.allclose(T[:3, :3].T @ T[:3, :3], np.eye(3), atol=1e-9) and np.isclose(np.linalg.det(T[:3, :3]), 1)
    steps = [np.linalg.norm((invert(a) @ b)[:3, 3]) for a, b in zip(sequence.poses[:-1], sequence.poses[1:])]
    assert min(steps) > (0.05 if sequence.kind == "indoor" else 2.0)


def test_same_seed_same_sequence_other_seed_other():
    a, b, c = indoor_sequence(3, scans=3), indoor_sequence(3, scans=3), indoor_sequence(4, scans=3)
    assert all(np.array_equal(x, y) for x, y in zip(a.clouds, b.clouds)) and np.array_equal(a.poses, b.poses)
    assert not np.array_equal(a.poses, c.poses)


@pytest.mark.parametrize("kwargs, error", [({"seed": -1}, ValueError), ({"seed": 1.5}, TypeError),
                                           ({"seed": 1, "scans": 1}, ValueError)])
def test_bad_arguments_are_named(kwargs, error):
    with pytest.raises(error, match="seed|scans"):
        indoor_sequence(**kwargs)


def test_street_step_is_checked():
    with pytest.raises(ValueError, match="step"):
        street_sequence(1, step=0)


# ----------------------------------------------------------------------------- trajectory


def _pose(yaw_deg=0.0, t=(0.0, 0.0, 0.0)):
    return from_rotation_translation(euler_zyx(np.radians(yaw_deg)), t)


def test_trajectory_errors_hand_computed():
    gt = np.stack([_pose(), _pose(0, (1, 0, 0)), _pose(90, (2, 0, 0)), _pose(90, (3, 0, 0))])
    est = gt.copy()
    est[1] = _pose(0, (1.3, 0.4, 0))  # 0.5 m off, no rotation error
    est[2] = _pose(100, (2, 0, 0))  # 10 deg off, in place
    est[3] = np.nan  # not placed
    errors = trajectory_errors(est, gt, "indoor")
    assert errors.scans == 4 and errors.placed == 2
    assert errors.ate_translation == pytest.approx(np.sqrt((0.5 ** 2 + 0.0) / 2))
    assert errors.ate_rotation == pytest.approx(np.sqrt((0.0 + 10.0 ** 2) / 2))
    # scan 1 is 0.5 m off (beyond 0.3 m), scan 2 within 15 deg / 0.3 m, scan 3 not placed
    assert errors.within == 1 and errors.share_within == pytest.approx(1 / 3)
    # RPE over (0,1) and (1,2) only: T_0_1 off by 0.5 m; T_1_2: est (0.7, -0.4) vs gt (1, 0) in 1's frame, 10 deg
    assert errors.rpe_translation == pytest.approx(np.sqrt((0.5 ** 2 + 0.5 ** 2) / 2))
    assert errors.rpe_rotation == pytest.approx(np.sqrt((0 + 10.0 ** 2) / 2))
    # the street rule (5 deg / 2 m) takes scan 1 and refuses scan 2
    street = trajectory_errors(est, gt, "street")
    assert street.within == 1 and street.rule == RULES["street"]
    assert trajectory_errors(gt, gt).ate_translation == 0.0 and trajectory_errors(gt, gt).within == 3


def test_trajectory_errors_refuse_bad_input():
    gt = np.stack([np.eye(4)] * 3)
    with pytest.raises(ValueError, match="estimated"):
        trajectory_errors(gt[:2], gt)
    with pytest.raises(ValueError, match="rule"):
        trajectory_errors(gt, gt, rule="moon")
    with pytest.raises(ValueError, match="ground_truth"):
        trajectory_errors(gt, np.eye(4))
