"""gcnet.verification against symmetric rooms, mirrored and scaled clouds and structureless
volumes: the poses that fit and still are not right (issue 25). Oracles: known transforms, a
closed-form wall, brute force."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from gcnet import estimation, negative_evidence, transforms, verification, verification_rivals
from symmetric_room import THRESHOLD, supporting_correspondences, symmetric_room_pair, turned


def _verify(src, tgt, T, rng_seed=1, **kw):
    sc, tc = supporting_correspondences(src, tgt, T, np.random.default_rng(rng_seed))
    return verification.verify_pose(src, tgt, T, sc, tc, THRESHOLD, num_tests=10_000, **kw)


def test_a_room_turned_90_degrees_is_not_converged_and_the_right_pose_is_kept():
    """A square room: turned 90 degrees about its vertical, every wall lies on a wall, and the
    correspondences fed with the turned pose all agree with it. Only the furniture along one
    wall (in space the other scan saw empty) and the turn back (which fits better) tell; the
    reason names the ambiguity. The right pose of the same pair, with its own correspondences,
    is kept."""
    src, tgt, T_gt, centre = symmetric_room_pair()
    T_turned = turned(T_gt, centre, 90.0)
    # The premise: the turned pose's surfaces coincide about as well as the right one's.
    wrong = _verify(src, tgt, T_turned)
    right = _verify(src, tgt, T_gt)
    assert wrong.evidence["settled_coincidence"] > 0.8
    assert not wrong.converged
    assert "symmetric" in wrong.reason and "degrees" in wrong.reason
    assert right.converged, right.reason
    assert right.score > wrong.score + 0.3
    # The evidence the turn cannot fake: the furniture lands in space the target saw empty.
    assert wrong.evidence["free_space"] > 0.03 > right.evidence["free_space"]
    # Every judged rival's pose is recorded (a pose graph settles them: gcnet.multiway.candidates),
    # the best one's among them, and the turn back is one of them.
    poses = wrong.evidence["symmetry_rival_poses"]
    assert len(poses) == len(wrong.evidence["symmetry_rivals"]) >= 1
    assert wrong.evidence["symmetry_rival"]["transformation"] in poses
    assert min(transforms.transformation_errors(np.array(P), T_gt)[0] for P in poses) < 5.0


def test_an_empty_square_room_is_a_coin_toss_between_its_turns():
    """Without furniture nothing tells a pose from its 90-degree turn: the right pose itself
    cannot be more than a coin toss, and the reason says why."""
    src, tgt, T_gt, _ = symmetric_room_pair(furnished=False)
    verdict = _verify(src, tgt, T_gt)
    assert verdict.score <= 0.5 + 1e-9
    if not verdict.converged:
        assert "symmetric" in verdict.reason


def test_without_the_symmetry_check_the_turned_pose_meets_no_rival():
    src, tgt, T_gt, centre = symmetric_room_pair()
    verdict = _verify(src, tgt, turned(T_gt, centre, 90.0), symmetry=False)
    assert "symmetry_rival" not in verdict.evidence


def test_the_dominant_axes_of_a_turned_room_are_its_walls_and_floor():
    """The Manhattan frame of the room's scan, turned by a known rotation, is the rotation's
    columns (up to sign and order)."""
    _, tgt, _, _ = symmetric_room_pair()
    R = Rotation.from_euler("zyx", [33, -20, 50], degrees=True).as_matrix()
    axes = verification_rivals.dominant_axes(tgt @ R.T, np.random.default_rng(0))
    cosines = np.abs(axes @ R)  # |axis_i . column_j|
    assert np.all(np.sort(cosines.max(axis=1)) > np.cos(np.radians(5)))
    assert sorted(np.argmax(cosines, axis=1)) == [0, 1, 2]


def test_free_space_counts_the_points_in_front_of_a_seen_wall():
    """Closed form: a wall at z = 2 seen from the origin; queries in front of it (z = 1) lie in
    seen-empty space, on it (z = 2) or behind it (z = 3) do not; queries off to the side where
    no ray passed are not observed."""
    g = np.arange(-0.6, 0.6001, 0.004)  # dense: a ray passes within reach of every query behind
    x, y = np.meshgrid(g, g)
    wall = np.stack([x.ravel(), y.ravel(), np.full(x.size, 2.0)], axis=1)
    rng = np.random.default_rng(0)
    front = np.stack([rng.uniform(-0.25, 0.25, 50), rng.uniform(-0.25, 0.25, 50), np.ones(50)], axis=1)
    on = wall[rng.choice(len(wall), 40, replace=False)]
    behind = front * np.array([1, 1, 3.0])
    aside = np.stack([np.full(30, 5.0), rng.uniform(-1, 1, 30), np.ones(30)], axis=1)
    queries = np.concatenate([front, on, behind, aside])
    violating, observed = negative_evidence.free_space_violation(queries, wall, np.zeros(3), 0.03, rng)
    assert violating == 50
    assert observed == 50 + 40 + 50


def test_a_mirrored_cloud_is_rejected_and_the_reason_says_mirrored():
    """A scan against its own mirror image (x -> -x, then turned): every correspondence is
    exact, yet no rigid pose explains more than a plane's worth of them."""
    _, cloud, _, _ = symmetric_room_pair()
    rng = np.random.default_rng(3)
    cloud = cloud[rng.choice(len(cloud), 4000, replace=False)]
    R = Rotation.from_euler("zyx", [40, 10, -15], degrees=True).as_matrix()
    source = (cloud * np.array([-1.0, 1.0, 1.0])) @ R.T
    pairs = np.stack([np.arange(len(cloud))] * 2, axis=1)[rng.choice(len(cloud), 600, replace=False)]
    T = estimation.ransac(source, cloud, pairs, THRESHOLD, max_iterations=20_000, seed=0).transformation
    verdict = verification.verify_pose(source, cloud, T, source[pairs[:, 0]], cloud[pairs[:, 1]], THRESHOLD,
                                       num_tests=20_000)
    assert not verdict.converged and verdict.score == 0.0
    assert verdict.evidence["mirrored"] and "mirrored" in verdict.reason


@pytest.mark.parametrize("factor", [1.25, 1.5, 2.4])
def test_a_scaled_copy_is_rejected_and_the_reason_gives_the_scale(factor):
    """A scan against a copy scaled by a known factor (and turned): the reason says the source
    is about that many times the target's scale."""
    _, cloud, _, _ = symmetric_room_pair()
    rng = np.random.default_rng(4)
    cloud = cloud[rng.choice(len(cloud), 4000, replace=False)]
    R = Rotation.from_euler("zyx", [-70, 5, 20], degrees=True).as_matrix()
    source = (cloud * factor) @ R.T
    pairs = np.stack([np.arange(len(cloud))] * 2, axis=1)[rng.choice(len(cloud), 600, replace=False)]
    T = estimation.ransac(source, cloud, pairs, THRESHOLD, max_iterations=20_000, seed=0).transformation
    verdict = verification.verify_pose(source, cloud, T, source[pairs[:, 0]], cloud[pairs[:, 1]], THRESHOLD,
                                       num_tests=20_000)
    assert not verdict.converged
    assert verdict.evidence["scaled"]
    assert verdict.evidence["scale"] == pytest.approx(factor, rel=0.06)
    assert f"about {verdict.evidence['scale']:.2g}x the target's scale" in verdict.reason


def test_random_volumes_have_no_structure_to_verify_with():
    """Two independent uniform volumes, an inlier threshold above their point spacing: at any
    pose every point has a neighbour, and correspondences made to agree with a pose do not make
    it right."""
    rng = np.random.default_rng(5)
    source, target = rng.uniform(-1, 1, (20_000, 3)), rng.uniform(-1, 1, (20_000, 3))
    T = transforms.from_rotation_translation(Rotation.from_euler("z", 30, degrees=True).as_matrix(), [0.1, 0, 0])
    sc = source[rng.choice(len(source), 300, replace=False)]
    tc = transforms.apply(T, sc) + rng.normal(scale=0.01, size=sc.shape)
    verdict = verification.verify_pose(source, target, T, sc, tc, 0.15, num_tests=1000)
    assert not verdict.converged and verdict.score == 0.0
    assert "no structure" in verdict.reason
    assert verdict.evidence["chance_coincidence"] > 0.8


def test_the_new_arguments_are_checked():
    src, tgt, T_gt, _ = symmetric_room_pair()
    sc, tc = supporting_correspondences(src, tgt, T_gt, np.random.default_rng(0), count=20, outliers=0)
    args = (src, tgt, T_gt, sc, tc, THRESHOLD)
    with pytest.raises(ValueError, match="viewpoints"):
        verification.verify_pose(*args, viewpoints=(np.zeros(3),))
    with pytest.raises(ValueError, match="viewpoints"):
        verification.verify_pose(*args, viewpoints=(np.zeros(2), None))
    with pytest.raises(ValueError, match="viewpoints"):
        verification.verify_pose(*args, viewpoints=(None, [0.0, np.nan, 0.0]))
    with pytest.raises(TypeError, match="viewpoints"):
        verification.verify_pose(*args, viewpoints=3.0)
    with pytest.raises(TypeError, match="symmetry"):
        verification.verify_pose(*args, symmetry="yes")
    with pytest.raises(ValueError, match="correspondence_pose"):
        verification.verify_pose(*args, correspondence_pose=np.ones((4, 4)))


def test_a_given_viewpoint_is_where_the_free_space_test_looks_from():
    """The same pair with both clouds shifted so that their sensors sit at known points off
    the origin: given those points, the free-space evidence is the same as at the origin."""
    src, tgt, T_gt, centre = symmetric_room_pair()
    T = turned(T_gt, centre, 90.0)
    shift_s, shift_t = np.array([0.4, -1.0, 0.3]), np.array([-0.7, 0.2, 0.5])
    sc, tc = supporting_correspondences(src, tgt, T, np.random.default_rng(1))
    moved_T = transforms.from_rotation_translation(np.eye(3), shift_t) @ T @ \
        transforms.from_rotation_translation(np.eye(3), -shift_s)
    at_origin = verification.verify_pose(src, tgt, T, sc, tc, THRESHOLD, num_tests=10_000, symmetry=False)
    shifted = verification.verify_pose(src + shift_s, tgt + shift_t, moved_T, sc + shift_s, tc + shift_t, THRESHOLD,
                                       num_tests=10_000, symmetry=False, viewpoints=(shift_s, shift_t))
    assert shifted.evidence["free_space"] == pytest.approx(at_origin.evidence["free_space"], abs=0.02)
    assert at_origin.evidence["free_space"] > 0.03
