"""A symmetric room scanned twice (tests' scene): a square room whose 90-degree turn puts every
wall on a wall, with a wardrobe and a desk along one wall that no turn puts back, and a spinning range sensor
inside at each scan's frame origin."""

from __future__ import annotations

import functools

import numpy as np

from gcnet import geometry, transforms
from gcnet.data._meshes import MeshBuilder
from gcnet.data._sensors import SpinningLidar

ROOM = (4.0, 4.0, 2.6)  # square: a 90-degree turn about the vertical maps walls onto walls
VOXEL = 0.05
THRESHOLD = 1.5 * VOXEL
SENSOR = SpinningLidar(beams=48, min_elevation_deg=-50.0, max_elevation_deg=50.0, azimuth_steps=900,
                       min_range=0.3, max_range=10.0, range_noise=0.005, dropout=0.0)


def _sensor_pose(x: float, y: float, yaw_deg: float) -> np.ndarray:
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:3, :3] = [[c, -s, 0], [s, c, 0], [0, 0, 1]]
    T[:3, 3] = [x, y, 1.2]
    return T


@functools.lru_cache(maxsize=2)
def _pair(furnished: bool):
    builder = MeshBuilder()
    builder.add_box(ROOM, (0.0, 0.0, ROOM[2] / 2))
    if furnished:  # on one wall only: no turn of the room puts them back on themselves
        builder.add_box((1.2, 0.6, 2.0), (1.3, 1.65, 1.0))  # a wardrobe
        builder.add_box((1.0, 0.7, 0.75), (-1.2, 1.4, 0.375))  # a desk on the same wall
    scene = builder.scene()
    rng = np.random.default_rng(7)
    T_world_target, T_world_source = _sensor_pose(0.0, 0.0, 0.0), _sensor_pose(0.35, -0.3, 25.0)
    clouds = [geometry.grid_subsample(SENSOR.capture(scene, T, rng), VOXEL).points.astype(np.float64)
              for T in (T_world_source, T_world_target)]
    T_gt = transforms.invert(T_world_target) @ T_world_source
    # The room's centre in the target's frame: the turn's pivot.
    centre = transforms.apply(transforms.invert(T_world_target), np.array([[0.0, 0.0, ROOM[2] / 2]]))[0]
    return clouds[0], clouds[1], T_gt, centre


def symmetric_room_pair(furnished: bool = True):
    """``(source, target, T_target_source, room_centre)``: float64 clouds in their sensors'
    frames (5 cm voxels), the exact pose, and the room's centre in the target frame."""
    return tuple(np.copy(x) for x in _pair(furnished))


def turned(T: np.ndarray, centre: np.ndarray, degrees: float) -> np.ndarray:
    """``T`` turned by ``degrees`` about the vertical through ``centre`` (target frame)."""
    a = np.radians(degrees)
    turn = np.eye(4)
    turn[:3, :3] = [[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]]
    turn[:3, 3] = centre - turn[:3, :3] @ centre
    return turn @ T


def supporting_correspondences(src, tgt, T, rng, count: int = 300, outliers: int = 300):
    """(source points, target points): ``count`` pairs that agree with ``T`` (each sampled
    source point and its nearest target point at ``T``, where within the threshold) and
    ``outliers`` random pairs, as a descriptor matcher would hand RANSAC."""
    moved = transforms.apply(T, src)
    index, dist = geometry.knn(moved, tgt, 1)
    near = np.flatnonzero(dist[:, 0] < 0.5 * THRESHOLD)
    chosen = rng.choice(near, min(count, len(near)), replace=False)
    wild_s, wild_t = rng.integers(0, len(src), outliers), rng.integers(0, len(tgt), outliers)
    return (np.concatenate([src[chosen], src[wild_s]]), np.concatenate([tgt[index[chosen, 0]], tgt[wild_t]]))
