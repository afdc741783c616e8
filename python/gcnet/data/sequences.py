"""Synthetic scan sequences with exact poses: what multiway registration is measured on.

Two kinds, built from the scenes and sensors of :mod:`gcnet.data.synthetic`:

* ``indoor_sequence``: a depth camera walks a circle (radius 0.3-0.5 m) about the middle of a
  procedural room (the whole circle in free floor space), looking outwards and turning
  ``yaw_step_deg`` (30 deg by default) a scan, so that 12 scans go almost all the way round and the last one sees what the first
  saw (a loop closure). Each scan fuses 3 frames of a short +-20 deg sweep (160 x 120 rays,
  60 deg FOV, the indoor pairs' noise model), in its first camera's frame (OpenCV axes),
  grid-subsampled at 4 cm.
* ``street_sequence``: a car drives along a procedural street, ``step`` metres (4 by default)
  a scan with a gentle lane change and small heading changes, a 32-beam spinning LiDAR 1.73 m up;
  each scan in its sensor frame (x forward, z up), grid-subsampled at 0.4 m.

Both return a :class:`Sequence`: ``clouds`` (n float32 (N_i, 3) arrays, each in its own
sensor frame) and ``poses`` ((n, 4, 4) float64 ``T_0_i``: scan i's points into scan 0's frame,
``poses[0]`` the identity). The scans are kept small on purpose (a few thousand points), so a
12-scan sequence registers in well under a minute on two cores.

Determinism: everything random comes from ``numpy.random.default_rng(seed)``; the same seed
gives identical arrays at any thread count (ray casting and grid subsampling are deterministic).
"""

from __future__ import annotations

import numbers
from dataclasses import dataclass, field

import numpy as np

from ..geometry import grid_subsample
from ..transforms import apply, euler_zyx, from_rotation_translation, invert
from ._sensors import DepthCamera, SpinningLidar, yaw_pitch_camera

__all__ = ["Sequence", "indoor_sequence", "street_sequence", "SEQUENCE_FUNCTIONS", "VOXEL_SIZE"]

VOXEL_SIZE = {"indoor": 0.04, "street": 0.4}
# Small sensors: a scan of a few thousand points after subsampling (speed, see the module).
SEQUENCE_CAMERA = DepthCamera(width=160, height=120)
SEQUENCE_LIDAR = SpinningLidar(beams=32, azimuth_steps=900)
_SWEEP_DEG = (-20.0, 0.0, 20.0)  # the frames fused into one indoor scan, about its heading
_CLEARANCE = 0.35  # metres between a camera and any furniture or wall
_LIDAR_HEIGHT = 1.73


@dataclass
class Sequence:
    """A synthetic scan sequence.

    Attributes:
        clouds: n float32 (N_i, 3) arrays, scan i in its own sensor frame (metres).
        poses: (n, 4, 4) float64, ``poses[i] = T_0_i`` maps scan i's points into scan 0's
            frame (``p_0 = R p_i + t``); ``poses[0]`` is the identity.
        kind: "indoor" or "street".
        seed: the seed it was generated from.
        meta: JSON-ready facts (voxel size, point counts, path length).
    """

    clouds: list
    poses: np.ndarray
    kind: str
    seed: int
    meta: dict = field(default_factory=dict)

    def __len__(self) -> int:
        return len(self.clouds)


def _check(seed, scans) -> tuple[int, int]:
    for name, value, low in (("seed", seed, 0), ("scans", scans, 2)):
        if isinstance(value, bool) or not isinstance(value, numbers.Integral):
            raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
        if value < low:
            raise ValueError(f"{name} must be >= {low}, got {value}")
    return int(seed), int(scans)


def _finish(kind: str, seed: int, clouds, T_world: list, extra: dict) -> Sequence:
    T_0_world = invert(T_world[0])
    poses = np.stack([T_0_world @ T for T in T_world])
    poses[0] = np.eye(4)  # exactly, not inv(T) @ T's rounding
    meta = {"kind": kind, "seed": seed, "scans": len(clouds), "voxel_size": VOXEL_SIZE[kind],
            "points": [int(len(c)) for c in clouds], **extra}
    return Sequence([c.astype(np.float32) for c in clouds], poses, kind, seed, meta)


# --------------------------------------------------------------------------------------------
# indoor


def _indoor_path(room, scans: int, yaw_step: float, rng):
    """(centre (2,), radius, first heading) of a circle near the room's middle (so that the
    camera looking outwards sees the room, not a wall a step away) whose every eye is free, or None."""
    W, D, _ = room.size
    for _ in range(200):
        radius = rng.uniform(0.3, 0.5)
        centre = np.array([W / 2, D / 2]) + rng.uniform(-0.6, 0.6, size=2)
        phi0 = rng.uniform(0, 2 * np.pi)
        eyes = [centre + radius * np.array([np.cos(phi0 + i * yaw_step), np.sin(phi0 + i * yaw_step)])
                for i in range(scans)]
        if all(room.is_free(e, _CLEARANCE) for e in eyes):
            return centre, radius, phi0
    return None


def _indoor_scan(room, eye: np.ndarray, yaw: float, pitch: float, rng) -> tuple[np.ndarray, np.ndarray]:
    """Fuse the sweep's frames; (points float64 in the first camera's frame, T_world_scan)."""
    frames, T_world_scan = [], None
    for k, offset in enumerate(_SWEEP_DEG):
        jitter = np.radians(rng.normal(0, 1.0, size=2))  # hand shake in pitch and roll
        T_world_camera = yaw_pitch_camera(eye, yaw + np.radians(offset), pitch + jitter[0], jitter[1])
        if k == 0:
            T_world_scan = T_world_camera
        frames.append(apply(T_world_camera, SEQUENCE_CAMERA.capture(room.scene, T_world_camera, rng)))
    points = apply(invert(T_world_scan), np.concatenate(frames))
    return grid_subsample(points, VOXEL_SIZE["indoor"]).points, T_world_scan


def indoor_sequence(seed: int, scans: int = 12, *, yaw_step_deg: float = 30.0) -> Sequence:
    """A depth camera's loop through a procedural room (see the module).

    Args:
        seed: non-negative integer; the same seed gives the same sequence.
        scans: number of scans, >= 2.
        yaw_step_deg: the turn between consecutive scans (the camera also moves along its circle).

    Returns:
        A :class:`Sequence` of ``scans`` float32 clouds in their cameras' frames and their exact
        poses in scan 0's frame.
    """
    from ._room import make_room

    seed, scans = _check(seed, scans)
    rng = np.random.default_rng(seed)
    yaw_step = np.radians(float(yaw_step_deg))
    for _ in range(20):  # a room without a free circle is replaced by a new one
        room = make_room(rng)
        path = _indoor_path(room, scans, yaw_step, rng)
        if path is not None:
            break
    else:
        raise ValueError(f"no room of seed {seed} has a free camera circle; try another seed")
    centre, radius, phi0 = path
    height = rng.uniform(1.3, 1.6)
    clouds, T_world = [], []
    for i in range(scans):
        phi = phi0 + i * yaw_step
        eye = np.array([*(centre + radius * np.array([np.cos(phi), np.sin(phi)])), height + rng.normal(0, 0.03)])
        # Heading outwards (a little off the radius, at random) and looking down: walls and furniture.
        points, T = _indoor_scan(room, eye, phi + np.radians(rng.normal(0, 5)), np.radians(rng.uniform(-30, -15)), rng)
        clouds.append(points)
        T_world.append(T)
    return _finish("indoor", seed, clouds, T_world, {
        "room_size": room.size.round(3).tolist(), "circle_radius": float(radius), "yaw_step_deg": float(yaw_step_deg),
        "frames_per_scan": len(_SWEEP_DEG)})


# --------------------------------------------------------------------------------------------
# street


def street_sequence(seed: int, scans: int = 12, *, step: float = 4.0) -> Sequence:
    """A car's drive along a procedural street (see the module).

    Args:
        seed: non-negative integer.
        scans: number of scans, >= 2.
        step: metres driven between consecutive scans (on average; +-25 % at random).

    Returns:
        A :class:`Sequence` of LiDAR scans in their sensor frames (x forward, y left, z up).
    """
    from ._street import make_street

    seed, scans = _check(seed, scans)
    if not 0.0 < float(step) <= 10.0:
        raise ValueError(f"step must be in (0, 10] metres, got {step}")
    rng = np.random.default_rng(seed)
    street = make_street(rng)
    lane = street.lane_half_width
    length = float(step) * (scans - 1) * 1.25
    x = rng.uniform(-street.length / 2 + 20, street.length / 2 - 20 - length)
    y, y_goal, yaw = rng.uniform(-1, 1) * lane, rng.uniform(-1, 1) * lane, np.radians(rng.normal(0, 2))
    clouds, T_world = [], []
    for _ in range(scans):
        tilt = np.radians(rng.normal(0, 0.5, size=2))  # suspension pitch and roll
        T = from_rotation_translation(euler_zyx(yaw, tilt[0], tilt[1]), (x, y, _LIDAR_HEIGHT))
        clouds.append(grid_subsample(SEQUENCE_LIDAR.capture(street.scene, T, rng), VOXEL_SIZE["street"]).points)
        T_world.append(T)
        # Drive on: towards a lane goal (a lane change over the sequence), heading along the road.
        d = float(step) * rng.uniform(0.75, 1.25)
        y = float(np.clip(y + (y_goal - y) * 0.3, -lane, lane))
        yaw = float(np.clip(yaw + np.radians(rng.normal(0, 2)), -np.radians(6), np.radians(6)))
        x += d
    return _finish("street", seed, clouds, T_world, {"beams": SEQUENCE_LIDAR.beams, "step": float(step)})


SEQUENCE_FUNCTIONS = {"indoor": indoor_sequence, "street": street_sequence}
