"""Virtual range sensors that ray cast a :class:`~gcnet.data._raycast.RaycastScene` and add sensor noise.

Frames: a pinhole camera frame is OpenCV's (x right, y down, z forward); a spinning LiDAR frame
is KITTI Velodyne's (x forward, y left, z up). Poses are 4x4 ``T_world_sensor`` matrices.
Every random draw comes from the ``rng`` passed in, so a scan is a pure function of
(scene, pose, sensor, rng state).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np


def cast(scene, origin: np.ndarray, directions: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cast rays from one origin (3,) along unit ``directions`` (N, 3) against a
    :class:`~gcnet.data._raycast.RaycastScene`.

    Returns ``(t_hit (N,) float64, the range in metres, +inf for misses; unit face normals (N, 3))``.
    """
    rays = np.empty((len(directions), 6), dtype=np.float64)
    rays[:, :3] = origin
    rays[:, 3:] = directions
    hits = scene.cast(rays)
    return hits.t_hit, hits.normal


def _incidence_ok(directions: np.ndarray, normals: np.ndarray, max_incidence_deg: float) -> np.ndarray:
    # |cos|: the side of a face the ray meets does not matter (parts interpenetrate, and a sensor
    # inside one would see its inner faces).
    return np.abs(np.einsum("ij,ij->i", directions, normals)) >= np.cos(np.radians(max_incidence_deg))


@lru_cache(maxsize=8)
def _pinhole_directions(width: int, height: int, fov_deg: float) -> np.ndarray:
    """(H * W, 3) unit ray directions through the pixel centres, camera frame, row-major."""
    f = (width / 2) / np.tan(np.radians(fov_deg) / 2)
    u, v = np.meshgrid(np.arange(width) + 0.5 - width / 2, np.arange(height) + 0.5 - height / 2)
    d = np.stack([u.ravel() / f, v.ravel() / f, np.ones(width * height)], axis=1)
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    d.setflags(write=False)
    return d


@lru_cache(maxsize=8)
def _lidar_directions(beams: int, min_elevation_deg: float, max_elevation_deg: float, azimuth_steps: int) -> np.ndarray:
    """(beams * azimuth_steps, 3) unit directions, beam-major, in the sensor frame."""
    elevation = np.radians(np.linspace(min_elevation_deg, max_elevation_deg, beams))
    azimuth = np.linspace(-np.pi, np.pi, azimuth_steps, endpoint=False)
    e, a = np.meshgrid(elevation, azimuth, indexing="ij")
    d = np.stack([np.cos(e) * np.cos(a), np.cos(e) * np.sin(a), np.sin(e)], axis=-1).reshape(-1, 3)
    d.setflags(write=False)
    return d


@dataclass(frozen=True)
class DepthCamera:
    """A structured-light depth camera (Kinect v1-like by default).

    ``fov_deg`` is the horizontal field of view. Depth noise is Gaussian along the ray with
    sigma(z) = noise_a + noise_b * (z - noise_z0)^2 in metres (Nguyen et al. 2012), z the depth
    along the optical axis. Returns go missing outside [min_depth, max_depth], at incidence
    angles beyond ``max_incidence_deg`` and, at random, with probability ``dropout``.
    """

    width: int = 320
    height: int = 240
    fov_deg: float = 60.0
    min_depth: float = 0.4
    max_depth: float = 4.0
    noise_a: float = 0.0012
    noise_b: float = 0.0019
    noise_z0: float = 0.4
    dropout: float = 0.05
    max_incidence_deg: float = 78.0

    def capture(self, scene, T_world_camera: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One depth frame as points (M, 3) float64 in the camera frame."""
        d_cam = _pinhole_directions(self.width, self.height, self.fov_deg)
        d_world = d_cam @ T_world_camera[:3, :3].T
        t_hit, normals = cast(scene, T_world_camera[:3, 3], d_world)
        z = t_hit * d_cam[:, 2]
        keep = np.isfinite(t_hit) & (z >= self.min_depth) & (z <= self.max_depth)
        keep &= _incidence_ok(d_world, normals, self.max_incidence_deg)
        keep &= rng.random(len(keep)) >= self.dropout
        z = z[keep]
        z_noisy = z + rng.normal(size=len(z)) * (self.noise_a + self.noise_b * (z - self.noise_z0) ** 2)
        # A depth camera measures z per pixel: the noisy point stays on the pixel's ray.
        return d_cam[keep] * (z_noisy / d_cam[keep, 2])[:, None]


@dataclass(frozen=True)
class SpinningLidar:
    """A multi-beam spinning LiDAR (Velodyne HDL-64E-like by default).

    Beams are evenly spaced in elevation over [min_elevation_deg, max_elevation_deg]; one
    revolution has ``azimuth_steps`` firings per beam. Range noise is Gaussian with sigma
    ``range_noise`` metres; returns beyond ``max_range`` or closer than ``min_range`` are lost,
    and any return is lost with probability ``dropout``.
    """

    beams: int = 64
    min_elevation_deg: float = -25.0
    max_elevation_deg: float = 3.0
    azimuth_steps: int = 1800
    min_range: float = 2.0
    max_range: float = 80.0
    range_noise: float = 0.02
    dropout: float = 0.02
    max_incidence_deg: float = 88.0

    def directions(self) -> np.ndarray:
        """(beams * azimuth_steps, 3) unit directions in the sensor frame (read-only)."""
        return _lidar_directions(self.beams, self.min_elevation_deg, self.max_elevation_deg, self.azimuth_steps)

    def capture(self, scene, T_world_sensor: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """One revolution as points (M, 3) float64 in the sensor frame (no motion distortion)."""
        d_sensor = self.directions()
        d_world = d_sensor @ T_world_sensor[:3, :3].T
        t_hit, normals = cast(scene, T_world_sensor[:3, 3], d_world)
        keep = np.isfinite(t_hit) & (t_hit >= self.min_range) & (t_hit <= self.max_range)
        keep &= _incidence_ok(d_world, normals, self.max_incidence_deg)
        keep &= rng.random(len(keep)) >= self.dropout
        r = t_hit[keep] + rng.normal(scale=self.range_noise, size=int(keep.sum()))
        return d_sensor[keep] * r[:, None]


def look_at(eye, target, up=(0.0, 0.0, 1.0), roll: float = 0.0) -> np.ndarray:
    """``T_world_camera`` (4, 4) of an OpenCV camera at ``eye`` looking at ``target``.

    ``roll`` (radians) turns the image about the optical axis. When the view is parallel to
    ``up`` another up vector is used, so any direction works.
    """
    eye = np.asarray(eye, dtype=np.float64)
    forward = np.asarray(target, dtype=np.float64) - eye
    forward /= np.linalg.norm(forward)
    up = np.asarray(up, dtype=np.float64)
    if abs(forward @ up) > 0.99 * np.linalg.norm(up):
        up = np.array([1.0, 0.0, 0.0]) if abs(forward[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    right = np.cross(forward, up)
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    c, s = np.cos(roll), np.sin(roll)
    right, down = c * right + s * down, -s * right + c * down
    T = np.eye(4)
    T[:3, :3] = np.stack([right, down, forward], axis=1)
    T[:3, 3] = eye
    return T


def yaw_pitch_camera(eye, yaw: float, pitch: float, roll: float = 0.0) -> np.ndarray:
    """``T_world_camera`` of a camera at ``eye`` (z-up world) with heading ``yaw`` and ``pitch``
    (radians, negative looks down)."""
    forward = np.array([np.cos(pitch) * np.cos(yaw), np.cos(pitch) * np.sin(yaw), np.sin(pitch)])
    return look_at(eye, np.asarray(eye, dtype=np.float64) + forward, roll=roll)
