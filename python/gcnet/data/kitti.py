"""KITTI odometry scan pairs (the odometry benchmark's layout).

Layout under ``root`` (the official odometry download, velodyne + poses + calibration)::

    sequences/<XX>/velodyne/<NNNNNN>.bin   float32 x, y, z, reflectance per point
    sequences/<XX>/calib.txt               ``Tr:`` velodyne -> camera 0 (T_cam_velo)
    poses/<XX>.txt                         T_world_cam0 of every frame (3x4 per line)
    kitti_icp_gt.npz                       optional: ICP-refined ground truth, see below

Splits: train 00-05, val 06-07, test 08-10.

Pairs (``pairing="published"``, the rule of D3Feat / FCGF / Predator / GeoTransformer, 555 test
pairs): walk each sequence from its first frame t; among frames t .. t+99 find the first one
whose camera centre is more than ``min_distance`` (10 m) from t's; its predecessor p is t's
partner (so the pair is at most 10 m apart, usually 9-10 m); go on from p + 1. When no frame
within 100 is far enough, go on from t + 1. The pair (08, 15, 58), whose published ground
truth is wrong, is left out of the test split. ``pairing="at-least"`` takes the far frame
itself as partner (pairs at least ``min_distance`` apart) and goes on after it.

Ground truth: ``T_target_source`` maps the source scan (frame t) into the target scan's
velodyne frame, ``Tr^-1 P_target^-1 P_source Tr`` (P = T_world_cam0 from the poses, Tr =
T_cam_velo). The published benchmarks refine it by ICP; such refined poses are read from the
npz cache ``icp_cache`` when it exists, one (4, 4) float64 ``T_target_source`` per pair under
the key ``"<XX>_<source frame 6 digits>_<target frame 6 digits>"`` (e.g. ``08_000000_000010``);
pairs not in the cache fall back to the poses (``metadata["gt_source"]`` says which).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from .. import io
from ..transforms import rigidity_problem
from ..errors import FileFormatError
from ._pair_dataset import PairDataset
from .pair_folder import Pair

# This module parses files: whatever escapes it is a statement about a file (the CLI reports it so).
PARSES_FILES = True

SPLITS = {"train": (0, 1, 2, 3, 4, 5), "val": (6, 7), "test": (8, 9, 10)}
PAIRINGS = ("published", "at-least")
# (sequence, source frame, target frame) of published pairs with a wrong ground truth.
EXCLUDED = {"test": {(8, 15, 58)}}
WINDOW = 100  # frames looked ahead for a partner
ICP_CACHE_NAME = "kitti_icp_gt.npz"


def cache_key(sequence: int, source_frame: int, target_frame: int) -> str:
    """The npz key of a pair in the ICP ground-truth cache."""
    return f"{sequence:02d}_{source_frame:06d}_{target_frame:06d}"


def walk_pairs(frames, positions: np.ndarray, min_distance: float = 10.0, pairing: str = "published") -> list[tuple[int, int]]:
    """The (source frame, target frame) pairs of one sequence.

    Args:
        frames: sorted frame numbers that have a scan.
        positions: (K, 3) float64 camera centres of frames 0..K-1 (K > max(frames)).
        min_distance: metres; pairing: "published" or "at-least" (see the module docstring).
    """
    if pairing not in PAIRINGS:
        raise ValueError(f"pairing must be one of {', '.join(PAIRINGS)}, got {pairing!r}")
    present = set(int(f) for f in frames)
    pairs = []
    t = min(present) if present else 0
    while t in present:
        ahead = positions[t : t + WINDOW]
        far = np.flatnonzero(np.linalg.norm(ahead - positions[t], axis=1) > min_distance)
        if len(far) == 0:
            t += 1
            continue
        partner = t + int(far[0]) - (1 if pairing == "published" else 0)
        if partner in present and partner != t:
            pairs.append((t, partner))
            t = partner + 1
        else:
            t += 1
    return pairs


class KITTIOdometry(PairDataset):
    """KITTI odometry LiDAR scan pairs with ground truth in the velodyne frames.

    Args:
        root: the odometry root (layout in the module docstring).
        split: "train" (00-05), "val" (06-07) or "test" (08-10).
        sequences: override the split's sequence numbers.
        min_distance: pair distance in metres (10 on the benchmark).
        pairing: "published" (the benchmark's 555 test pairs) or "at-least".
        icp_cache: npz of refined ground truth; default ``root/kitti_icp_gt.npz``, used when
            the file exists. None or a missing file: poses only.

    Items: ``source`` (N, 3) / ``target`` (M, 3) float32 scans in their velodyne frames
    (reflectance dropped), ``T_target_source`` (4, 4) float64, and ``metadata`` with ``name``
    ("<XX>/<source frame>-<target frame>"), ``sequence``, ``source_frame``, ``target_frame``,
    ``distance`` (metres between the camera centres), ``gt_source`` ("icp-cache" or
    "poses"), ``kind`` ("outdoor-lidar"), ``split``, ``source_path``, ``target_path``.

    Raises:
        ValueError: unknown split or pairing.
        FileNotFoundError: a sequence folder, its poses or calib.txt is missing.
        FileFormatError: malformed poses or calibration; fewer poses than scans; a cached
            transform that is not rigid.
    """

    def __init__(self, root, split: str = "test", *, sequences=None, min_distance: float = 10.0,
                 pairing: str = "published", icp_cache="default"):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        if pairing not in PAIRINGS:
            raise ValueError(f"pairing must be one of {', '.join(PAIRINGS)}, got {pairing!r}")
        self.root = Path(root)
        self.split = split
        self.sequences = tuple(int(s) for s in (SPLITS[split] if sequences is None else sequences))
        cache_path = self.root / ICP_CACHE_NAME if icp_cache == "default" else icp_cache
        self.icp_cache_path = Path(cache_path) if cache_path is not None and Path(cache_path).is_file() else None
        self._cache = self._read_cache(self.icp_cache_path) if self.icp_cache_path else {}
        excluded = EXCLUDED.get(split, set()) if pairing == "published" else set()
        self._pairs = []  # (sequence, source frame, target frame, T_target_source, distance)
        for sequence in self.sequences:
            frames, poses, Tr = self._read_sequence(sequence)
            positions = poses[:, :3, 3]
            for t0, t1 in walk_pairs(frames, positions, min_distance, pairing):
                if (sequence, t0, t1) in excluded:
                    continue
                T = np.linalg.inv(Tr) @ np.linalg.inv(poses[t1]) @ poses[t0] @ Tr
                distance = float(np.linalg.norm(positions[t1] - positions[t0]))
                self._pairs.append((sequence, t0, t1, T, distance))
        self._names = [f"{s:02d}/{t0:06d}-{t1:06d}" for s, t0, t1, _, _ in self._pairs]

    def __repr__(self) -> str:
        return f"KITTIOdometry({str(self.root)!r}, {self.split!r}, {len(self)} pairs)"

    def _scan_path(self, sequence: int, frame: int) -> Path:
        return self.root / "sequences" / f"{sequence:02d}" / "velodyne" / f"{frame:06d}.bin"

    def _read_sequence(self, sequence: int):
        folder = self.root / "sequences" / f"{sequence:02d}"
        velodyne = folder / "velodyne"
        if not velodyne.is_dir():
            raise FileNotFoundError(f"KITTI sequence {sequence:02d}: no folder {velodyne}")
        frames = sorted(int(p.stem) for p in velodyne.glob("*.bin") if p.stem.isdigit())
        poses_path, calib_path = self.root / "poses" / f"{sequence:02d}.txt", folder / "calib.txt"
        for path in (poses_path, calib_path):
            if not path.is_file():
                raise FileNotFoundError(f"KITTI sequence {sequence:02d}: no file {path}")
        poses = io.read_kitti_poses(poses_path)
        if frames and frames[-1] >= len(poses):
            raise FileFormatError(f"{poses_path}: {len(poses)} poses, but {velodyne} has scan {frames[-1]:06d}")
        return frames, poses, io.read_kitti_calibration(calib_path)

    @staticmethod
    def _read_cache(path: Path) -> dict:
        cache = {key: np.asarray(T, dtype=np.float64) for key, T in io._npz_arrays(path).items()}
        for key, T in cache.items():
            problem = "its shape is not (4, 4)" if T.shape != (4, 4) else rigidity_problem(T)
            if problem:
                raise FileFormatError(f"{path}: the transform under {key!r} is not rigid: {problem}")
        return cache

    def _load(self, k: int) -> Pair:
        sequence, t0, t1, T, distance = self._pairs[k]
        cached = self._cache.get(cache_key(sequence, t0, t1))
        source_path, target_path = self._scan_path(sequence, t0), self._scan_path(sequence, t1)
        metadata = {
            "name": self._names[k],
            "sequence": sequence,
            "source_frame": t0,
            "target_frame": t1,
            "distance": distance,
            "gt_source": "poses" if cached is None else "icp-cache",
            "kind": "outdoor-lidar",
            "split": self.split,
            "source_path": os.fspath(source_path),
            "target_path": os.fspath(target_path),
        }
        T = T.copy() if cached is None else cached.copy()
        return Pair(io.read_points(source_path), io.read_points(target_path), T, metadata)
