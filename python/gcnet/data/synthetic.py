"""Synthetic scan pairs with exact ground truth, ray cast from procedural scenes.

Three kinds, each mimicking a public benchmark:

* ``indoor_pair``: 3DMatch / 3DLoMatch-like fragments. A furnished room is scanned by a
  Kinect-like depth camera (320 x 240 rays, 60 deg FOV, depth noise
  sigma = 0.0012 + 0.0019 (z - 0.4)^2 m, 5 % random and grazing-angle dropouts); each fragment
  fuses 5 frames of a short handheld sweep in the first camera's frame and is grid-subsampled
  at 2.5 cm. The source fragment's frame is then turned by a random rotation (uniform on
  SO(3)) about its camera, which stays at the origin: scans come in their sensor's frame.
* ``lidar_pair``: KITTI-like scans of a procedural street by a 64-beam spinning LiDAR
  (-25..+3 deg, 1800 azimuth steps, 80 m range, 2 cm range noise) on a car 1.73 m up, the
  source scan 2-10 m further along the street with a small yaw change; sensor frames
  (x forward, z up), grid-subsampled at 0.3 m.
* ``object_pair``: MVP-RG-like partial views of a procedural object in the unit sphere, 2,048
  randomly chosen points per view, both clouds under random rotations and translations.

Every function returns ``(source, target, T_target_source, meta)``: float32 (N, 3) / (M, 3)
clouds in their own frames, a float64 4x4 with ``p_target = R @ p_source + t`` and a dict
(JSON-ready) with the kind, seed, point counts and the measured overlap. Overlap is
:func:`gcnet.data.overlap.measure_overlap` on the returned arrays, at the kind's radius
(``OVERLAP_RADIUS``: 1.5 voxels as in 3DMatch's 3.75 cm for 2.5 cm fragments; 0.04 for objects,
MVP-RG's overlap radius). Pairs are drawn until the overlap lies in the requested range; a
range that no scene reaches raises ValueError.

Determinism: everything random comes from ``numpy.random.default_rng(seed)``; the same seed
gives identical arrays at any thread count (ray casting and grid subsampling are deterministic).
Scenes are numpy meshes (:mod:`._primitives`) cast by gcnet's native ray caster
(:mod:`._raycast`): no Open3D.
"""

from __future__ import annotations

import functools

import numbers
from dataclasses import dataclass
from pathlib import Path
from typing import Callable

import numpy as np

from .._version import __version__
from ..geometry import grid_subsample
from ..transforms import apply, euler_zyx, from_rotation_translation as make_transform, invert, random_rotation
from ._sensors import DepthCamera, SpinningLidar, look_at, yaw_pitch_camera
from .overlap import measure_overlap

KINDS = ("indoor", "lidar", "object")
VOXEL_SIZE = {"indoor": 0.025, "lidar": 0.3}
OVERLAP_RADIUS = {"indoor": 0.0375, "lidar": 0.45, "object": 0.04}
DEFAULT_OVERLAP = {"indoor": (0.3, 1.0), "lidar": (0.0, 1.0), "object": (0.3, 1.0)}
OBJECT_POINTS = 2048
INDOOR_FRAMES = 5
LIDAR_HEIGHT = 1.73  # KITTI's Velodyne above the road

# Each scene (room, street, object) gets _STEPS tries of the motion between its two scans (see
# _search); a scene whose overlap cannot reach the range is replaced by a new one, _SCENES times.
_SCENES = 8
_STEPS = 8

INDOOR_CAMERA = DepthCamera()
LIDAR = SpinningLidar()
# An object 1 unit in radius seen from 3 units: a field of view that just frames it, a
# resolution that leaves well over 2,048 hits, and noise at the scale of the object.
_OBJECT_DISTANCE = 3.0
OBJECT_CAMERA = DepthCamera(
    width=160, height=160, fov_deg=float(np.degrees(2 * np.arcsin(1.1 / _OBJECT_DISTANCE))),
    min_depth=0.5, max_depth=10.0, noise_a=0.003, noise_b=0.0, dropout=0.02, max_incidence_deg=85.0,
)

Sample = tuple[np.ndarray, np.ndarray, np.ndarray, dict]


@dataclass
class _Candidate:
    source: np.ndarray  # float32 (N, 3), source frame
    target: np.ndarray  # float32 (M, 3), target frame
    T_target_source: np.ndarray  # float64 (4, 4)
    overlap: float
    extra: dict


def _random_rigid(rng: np.random.Generator, max_translation: float) -> np.ndarray:
    return make_transform(random_rotation(rng), rng.uniform(-max_translation, max_translation, size=3))


def _make_pair(source, T_world_source, target, T_world_target, *, reframe_source=None,
               reframe_target=None, extra=None) -> _Candidate:
    """Final clouds (float32) and the exact pose; ``reframe_*`` re-express a cloud in a new frame
    (``T_new_old``). The overlap is left for :func:`_search` to measure on exactly these arrays."""
    T = invert(T_world_target) @ T_world_source
    if reframe_source is not None:
        source, T = apply(reframe_source, source), T @ invert(reframe_source)
    if reframe_target is not None:
        target, T = apply(reframe_target, target), reframe_target @ T
    return _Candidate(source.astype(np.float32), target.astype(np.float32), T, float("nan"), dict(extra or {}))


# Overlap during the search is estimated on an evenly strided subset of the source (the standard
# error at this size is < 0.006) and measured exactly only once the estimate is near the range.
_ESTIMATE_POINTS = 8192
_ESTIMATE_SLACK = 0.03


def _search(kind: str, candidate: Callable[[float], _Candidate | None], lo: float, hi: float, rng):
    """Find a motion scale s in [0, 1] whose pair has its overlap in [lo, hi].

    Overlap falls as the motion between the scans grows; the search aims at a random goal in
    the range by regula falsi between the bracket ends, taking s = 0 as full overlap and s = 1
    as none until measured. ``candidate(s)`` returns None when the view is unusable (too few
    points); the scene is then given up.
    """
    radius = OVERLAP_RADIUS[kind]
    goal = rng.uniform(lo, hi)
    a, ov_a, b, ov_b = 0.0, 1.0, 1.0, 0.0
    for _ in range(_STEPS):
        w = (ov_a - goal) / (ov_a - ov_b) if ov_a > ov_b else 0.5
        s = a + (b - a) * float(np.clip(w, 0.1, 0.9))
        found = candidate(s)
        if found is None:
            return None
        stride = max(1, len(found.source) // _ESTIMATE_POINTS)
        overlap = measure_overlap(found.source[::stride], found.target, found.T_target_source, radius)
        if stride > 1 and lo - _ESTIMATE_SLACK <= overlap <= hi + _ESTIMATE_SLACK:
            overlap = measure_overlap(found.source, found.target, found.T_target_source, radius)
        if lo <= overlap <= hi:
            found.overlap = overlap
            return found
        if overlap > hi:
            a, ov_a = s, overlap
        else:
            b, ov_b = s, overlap
    return None


def _finish(kind: str, seed: int, found: _Candidate, overlap_range, label: str) -> Sample:
    radius = OVERLAP_RADIUS[kind]
    meta = {
        "kind": kind,
        "benchmark": label,
        "origin": f"gcnet {__version__} gcnet.data.synthetic.{kind}_pair(seed={seed})",
        "seed": seed,
        "source_points": len(found.source),
        "target_points": len(found.target),
        "overlap": found.overlap,
        "overlap_at": radius,
        "overlap_after_gt": found.overlap,
        "overlap_at_identity": measure_overlap(found.source, found.target, np.eye(4), radius),
        "overlap_range": [float(overlap_range[0]), float(overlap_range[1])],
        **found.extra,
    }
    return found.source, found.target, found.T_target_source, meta


def _draw(kind: str, scene_candidates, lo: float, hi: float, rng) -> _Candidate:
    """Draw scenes until one yields a pair in range. ``scene_candidates(rng)`` builds a scene
    and its first scan and returns ``candidate(s)`` (see :func:`_search`), or None."""
    for _ in range(_SCENES):
        candidate = scene_candidates(rng)
        if candidate is not None:
            found = _search(kind, candidate, lo, hi, rng)
            if found is not None:
                return found
    # A ValueError: the overlap argument asks for what these scenes do not give.
    raise ValueError(f"no {kind} pair with overlap in [{lo}, {hi}] after {_SCENES} scenes; widen the overlap range")


# --------------------------------------------------------------------------------------------
# indoor


def _indoor_sweep(rng) -> tuple[np.ndarray, float]:
    """The handheld motion within one fragment: (drift (3,) metres, yaw sweep radians)."""
    heading = rng.uniform(0, 2 * np.pi)
    drift = rng.uniform(0.05, 0.25) * np.array([np.cos(heading), np.sin(heading), rng.uniform(-0.1, 0.1)])
    return drift, np.radians(rng.uniform(-25, 25))


def _indoor_fragment(room, eye, yaw, pitch, sweep, rng) -> tuple[np.ndarray, np.ndarray]:
    """Fuse ``INDOOR_FRAMES`` depth frames along a sweep, as 3DMatch fuses 50 into a fragment.

    Returns ``(points (N, 3) float64 in the first camera's frame, T_world_fragment)``.
    """
    drift, turn = sweep
    frames, T_world_fragment = [], None
    for i in range(INDOOR_FRAMES):
        u = i / (INDOOR_FRAMES - 1)
        jitter = np.radians(rng.normal(0, 1.0, size=2))  # hand shake in pitch and roll
        T_world_camera = yaw_pitch_camera(eye + u * drift, yaw + u * turn, pitch + jitter[0], jitter[1])
        if T_world_fragment is None:
            T_world_fragment = T_world_camera
        frames.append(apply(T_world_camera, INDOOR_CAMERA.capture(room.scene, T_world_camera, rng)))
    points = apply(invert(T_world_fragment), np.concatenate(frames))
    return grid_subsample(points, VOXEL_SIZE["indoor"]).points, T_world_fragment


# A fragment's sweep drifts up to 0.25 m; cameras keep this far from furniture and walls.
_CAMERA_CLEARANCE = 0.3


def _indoor_view(room, rng, near=None, min_turn: float = 0.0):
    """(eye (3,), yaw, pitch) of a camera in free floor space looking across the room (at a
    point >= 1.5 m away), or None. With ``near`` = (eye, yaw): the eye within 2.5 m of that
    eye and the heading at least ``min_turn`` radians from that yaw."""
    W, D, _ = room.size
    for _ in range(100):
        if near is None:
            xy = rng.uniform((0.5, 0.5), (W - 0.5, D - 0.5))
        else:
            xy = near[0][:2] + rng.uniform(-2.5, 2.5, size=2)
        if not room.is_free(xy, _CAMERA_CLEARANCE + 0.05):
            continue
        look = rng.uniform((0.0, 0.0), (W, D))
        if np.hypot(*(look - xy)) < 1.5:
            continue
        yaw = np.arctan2(look[1] - xy[1], look[0] - xy[0])
        if near is not None and abs(_wrap(yaw - near[1])) < min_turn:
            continue
        return np.array([xy[0], xy[1], rng.uniform(1.2, 1.7)]), yaw, np.radians(rng.uniform(-35, -10))
    return None


def _wrap(angle: float) -> float:
    """The angle in (-pi, pi]."""
    return float(np.pi - (np.pi - angle) % (2 * np.pi))


def _free_path(room, a: np.ndarray, b: np.ndarray) -> bool:
    return all(room.is_free(a[:2] + s * (b[:2] - a[:2]), _CAMERA_CLEARANCE) for s in np.linspace(0, 1, 11))


def _indoor_candidates(rng, camera_frames: bool = False):
    from ._room import make_room

    room = make_room(rng)
    start = _indoor_view(room, rng)
    if start is None:
        return None
    # The source camera walks from the target's start pose (s = 0, full overlap) towards an
    # end pose that also looks across the room (s = 1, little overlap) on a free path, so every
    # s gives a plausible fragment.
    for _ in range(20):
        end = _indoor_view(room, rng, near=start[:2], min_turn=np.radians(60))
        if end is not None and _free_path(room, start[0], end[0]):
            break
    else:
        return None
    target, T_world_target = _indoor_fragment(room, *start, _indoor_sweep(rng), rng)
    sweep = _indoor_sweep(rng)  # fixed for every s, so overlap varies smoothly with s
    turn = _wrap(end[1] - start[1])

    def candidate(s):
        eye = start[0] + s * (end[0] - start[0])
        pitch = start[2] + s * (end[2] - start[2])
        source, T_world_source = _indoor_fragment(room, eye, start[1] + s * turn, pitch, sweep, rng)
        extra = {"voxel_size": VOXEL_SIZE["indoor"], "frames_per_fragment": INDOOR_FRAMES,
                 "room_size": room.size.round(3).tolist(),
                 "camera_baseline": float(np.linalg.norm(T_world_source[:3, 3] - T_world_target[:3, 3]))}
        # The random frame is drawn even for camera frames, so both variants of a seed share the
        # scene. It turns the source about its camera and keeps the camera at the origin: a scan
        # comes in its sensor's frame (what a normal orientation towards the viewpoint relies on),
        # only not upright, so a registration cannot lean on the pair starting near identity.
        reframe = _random_rigid(rng, 1.0)
        reframe[:3, 3] = 0.0
        return _make_pair(source, T_world_source, target, T_world_target,
                          reframe_source=None if camera_frames else reframe, extra=extra)

    return candidate


def indoor_pair(seed: int, overlap=DEFAULT_OVERLAP["indoor"], *, camera_frames: bool = False) -> Sample:
    """A 3DMatch-like pair of fused RGB-D fragments of a procedural room.

    Args:
        seed: non-negative integer; the same seed gives the same pair.
        overlap: (low, high) range for the overlap at 3.75 cm (3DMatch: (0.3, 1.0);
            3DLoMatch: (0.1, 0.3)).
        camera_frames: keep the source in its first camera's frame too (3DMatch's own
            convention: the relative pose is then the camera motion, mostly a turn about the
            vertical axis) instead of a frame turned uniformly at random about that camera.

    Returns:
        ``(source (N, 3) float32, target (M, 3) float32, T_target_source (4, 4) float64, meta)``;
        the target is in its first camera's frame (OpenCV axes), the source in its first
        camera's frame turned by a uniformly random rotation about the camera (or not turned,
        with ``camera_frames``): either way each cloud's origin is its sensor's position.
    """
    lo, hi = _overlap_range(overlap)
    candidates = functools.partial(_indoor_candidates, camera_frames=bool(camera_frames))
    found = _draw("indoor", candidates, lo, hi, _rng(seed))
    label = "synthetic 3DMatch-like" if found.overlap >= 0.3 else "synthetic 3DLoMatch-like"
    sample = _finish("indoor", seed, found, (lo, hi), label)
    sample[3]["camera_frames"] = bool(camera_frames)
    return sample


# --------------------------------------------------------------------------------------------
# outdoor LiDAR


def _lidar_pose(x, y, yaw, rng) -> np.ndarray:
    tilt = np.radians(rng.normal(0, 0.5, size=2))  # suspension pitch and roll
    return make_transform(euler_zyx(yaw, tilt[0], tilt[1]), (x, y, LIDAR_HEIGHT))


def _lidar_scan(street, T_world_sensor, rng) -> np.ndarray:
    return grid_subsample(LIDAR.capture(street.scene, T_world_sensor, rng), VOXEL_SIZE["lidar"]).points


def _lidar_candidates(rng):
    from ._street import make_street

    street = make_street(rng)
    lane = street.lane_half_width
    x0, y0, yaw0 = rng.uniform(-40, 40), rng.uniform(-1, 1) * lane, np.radians(rng.normal(0, 3))
    T_world_target = _lidar_pose(x0, y0, yaw0, rng)
    target = _lidar_scan(street, T_world_target, rng)
    lateral, turn = rng.uniform(-1, 1), np.radians(rng.uniform(-10, 10))

    def candidate(s):
        distance = 2.0 + 8.0 * s  # KITTI-like: the car drove 2-10 m on
        y = float(np.clip(y0 + s * lateral, -lane, lane))
        T_world_source = _lidar_pose(x0 + distance * np.cos(yaw0), y, yaw0 + s * turn, rng)
        source = _lidar_scan(street, T_world_source, rng)
        extra = {"voxel_size": VOXEL_SIZE["lidar"], "beams": LIDAR.beams,
                 "sensor_distance": float(np.linalg.norm(T_world_source[:3, 3] - T_world_target[:3, 3]))}
        return _make_pair(source, T_world_source, target, T_world_target, extra=extra)

    return candidate


def lidar_pair(seed: int, overlap=DEFAULT_OVERLAP["lidar"]) -> Sample:
    """A KITTI-like pair of LiDAR scans 2-10 m apart along a procedural street.

    Args:
        seed: non-negative integer.
        overlap: (low, high) range for the overlap at 0.45 m; the default accepts any.

    Returns:
        ``(source, target, T_target_source, meta)``, both clouds in their sensor frames
        (x forward, y left, z up).
    """
    lo, hi = _overlap_range(overlap)
    found = _draw("lidar", _lidar_candidates, lo, hi, _rng(seed))
    return _finish("lidar", seed, found, (lo, hi), "synthetic KITTI-like")


# --------------------------------------------------------------------------------------------
# object-centric


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.linalg.norm(v)


def _object_view(scene, direction, rng) -> np.ndarray | None:
    """``OBJECT_POINTS`` random points of the view from ``direction``, object frame, or None."""
    T_world_camera = look_at(_OBJECT_DISTANCE * direction, (0.0, 0.0, 0.0), up=rng.normal(size=3))
    points = apply(T_world_camera, OBJECT_CAMERA.capture(scene, T_world_camera, rng))
    if len(points) < OBJECT_POINTS:
        return None
    return points[rng.choice(len(points), OBJECT_POINTS, replace=False)]


def _object_candidates(rng):
    from ._shapes import make_object

    scene, parts = make_object(rng)
    view = _unit(rng.normal(size=3))
    target = _object_view(scene, view, rng)
    if target is None:
        return None
    axis = _unit(np.cross(view, _unit(rng.normal(size=3))))  # perpendicular to the view

    def candidate(s):
        angle = s * np.pi
        source = _object_view(scene, np.cos(angle) * view + np.sin(angle) * np.cross(axis, view), rng)
        if source is None:
            return None
        extra = {"points_per_cloud": OBJECT_POINTS, "parts": int(parts), "view_angle_deg": float(np.degrees(angle))}
        return _make_pair(source, np.eye(4), target, np.eye(4), extra=extra,
                          reframe_source=_random_rigid(rng, 0.5), reframe_target=_random_rigid(rng, 0.5))

    return candidate


def object_pair(seed: int, overlap=DEFAULT_OVERLAP["object"]) -> Sample:
    """An MVP-RG-like pair of partial views of a procedural object (2,048 points each).

    The object fits the unit sphere; the two views look at it from 3 units away, the source's
    direction turned from the target's by 0-180 deg.

    Args:
        seed: non-negative integer.
        overlap: (low, high) range for the overlap at 0.04.

    Returns:
        ``(source, target, T_target_source, meta)``, each cloud in its own random frame.
    """
    lo, hi = _overlap_range(overlap)
    found = _draw("object", _object_candidates, lo, hi, _rng(seed))
    return _finish("object", seed, found, (lo, hi), "synthetic MVP-RG-like")


# --------------------------------------------------------------------------------------------
# datasets


PAIR_FUNCTIONS = {"indoor": indoor_pair, "lidar": lidar_pair, "object": object_pair}


def pair_seed(seed: int, index: int) -> int:
    """The seed of pair ``index`` of a dataset generated with ``seed``: independent streams, so
    datasets of different seeds share no pairs."""
    return int(np.random.SeedSequence([_check_seed(seed), int(index)]).generate_state(1, np.uint64)[0])


def generate(kind: str, pairs: int, overlap, seed: int, out_dir, progress: bool = True, *,
             camera_frames: bool = False) -> list[Path]:
    """Write ``pairs`` synthetic pairs of ``kind`` in the PairFolder layout under ``out_dir``.

    Pair ``i`` goes to ``out_dir/<kind>-s<seed>-<i:05d>`` and is ``<kind>_pair(pair_seed(seed, i),
    overlap)``; its meta.json records that seed, so any pair can be regenerated alone.

    Args:
        kind: "indoor", "lidar" or "object".
        pairs: number of pairs, >= 1.
        overlap: (low, high) overlap range, or None for the kind's default.
        seed: non-negative integer.
        out_dir: folder to write into (created if needed).
        progress: show a tqdm progress bar (on stderr).
        camera_frames: indoor only: both fragments stay in their cameras' frames.

    Returns:
        The pair folders written, in order.
    """
    from tqdm import tqdm

    from .pair_folder import write_pair

    if kind not in PAIR_FUNCTIONS:
        raise ValueError(f"kind must be one of {', '.join(KINDS)}, got {kind!r}")
    if isinstance(pairs, bool) or not isinstance(pairs, numbers.Integral) or pairs < 1:
        raise ValueError(f"pairs must be a positive integer, got {pairs!r}")
    overlap = DEFAULT_OVERLAP[kind] if overlap is None else _overlap_range(overlap)
    _check_seed(seed)
    if camera_frames and kind != "indoor":
        raise ValueError("camera_frames applies to indoor pairs only")
    options = {"camera_frames": True} if camera_frames else {}
    out_dir = Path(out_dir)
    folders = []
    for i in tqdm(range(pairs), desc=f"gcnet synth {kind}", unit="pair", disable=not progress):
        source, target, T, meta = PAIR_FUNCTIONS[kind](pair_seed(seed, i), overlap, **options)
        meta["dataset_seed"], meta["index"] = seed, i
        folders.append(write_pair(out_dir / f"{kind}-s{seed}-{i:05d}", source, target, T, meta))
    return folders


def _check_seed(seed) -> int:
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise TypeError(f"seed must be an integer, got {type(seed).__name__}")
    if seed < 0:
        raise ValueError(f"seed must be >= 0, got {seed}")
    return int(seed)


def _rng(seed) -> np.random.Generator:
    return np.random.default_rng(_check_seed(seed))


def _overlap_range(overlap) -> tuple[float, float]:
    try:
        lo, hi = (float(v) for v in overlap)
    except (TypeError, ValueError) as exc:
        raise TypeError(f"overlap must be a (low, high) pair of numbers, got {overlap!r}") from exc
    if not (0.0 <= lo <= hi <= 1.0):
        raise ValueError(f"overlap must satisfy 0 <= low <= high <= 1, got ({lo}, {hi})")
    return lo, hi
