"""Reading and writing point clouds and poses.

Clouds: :func:`read_points` / :func:`write_points` by extension. Poses and benchmark ground
truth (4x4 text matrices, 3DMatch ``gt.log`` / ``gt.info`` / ``gt_overlap.log``, KITTI poses
and calibration) live in :mod:`gcnet._pose_files` and are re-exported here.

Every error names the file: a missing file raises ``FileNotFoundError``; an unknown extension,
a malformed, truncated or empty file raises :class:`~gcnet.errors.FileFormatError` (a
ValueError); a pickle that would run code raises :class:`~gcnet.errors.UnsafeFileError`.
No reader here executes code from a file or imports Open3D unless an exotic layout needs it.
"""

from __future__ import annotations

import os
import zipfile
from pathlib import Path

import numpy as np

from . import _ply_pcd, _safe_pickle
from ._pose_files import (
    InfoEntry,
    LogEntry,
    OverlapEntry,
    read_gt_info,
    read_gt_log,
    read_gt_overlap,
    read_kitti_calibration,
    read_kitti_poses,
    read_pose,
    write_gt_info,
    write_gt_log,
    write_pose,
)
from ._validation import as_points
from .errors import FileFormatError, UnsafeFileError

__all__ = [
    "FileFormatError",
    "UnsafeFileError",
    "read_points",
    "write_points",
    "read_pose",
    "write_pose",
    "read_gt_log",
    "write_gt_log",
    "read_gt_info",
    "write_gt_info",
    "read_gt_overlap",
    "read_kitti_poses",
    "read_kitti_calibration",
    "LogEntry",
    "InfoEntry",
    "OverlapEntry",
]

# Keys a container (.npz, pickled dict) may use for its points, in order of preference.
_POINT_KEYS = ("points", "xyz", "pcd")
_NPY_MAGIC = b"\x93NUMPY"


def _fail(path, message: str) -> FileFormatError:
    return FileFormatError(f"{path}: {message}")


def _as_cloud(path, array) -> np.ndarray:
    """An (N, 3) float32/float64 array from what a file held (other real dtypes -> float64)."""
    if not isinstance(array, np.ndarray):
        raise _fail(path, f"expected a numpy array of points, found {type(array).__name__}")
    if array.ndim != 2 or array.shape[1] != 3:
        raise _fail(path, f"expected points of shape (N, 3), found shape {array.shape}")
    if array.dtype not in (np.float32, np.float64):
        if array.dtype.kind not in "iuf":
            raise _fail(path, f"expected real-valued points, found dtype {array.dtype}")
        array = array.astype(np.float64)
    return np.ascontiguousarray(array, dtype=array.dtype.newbyteorder("="))


def _pick(path, named: dict):
    """The points array of a container: a preferred key, else its first array."""
    for key in _POINT_KEYS:
        if key in named:
            return named[key]
    arrays = [value for value in named.values() if isinstance(value, np.ndarray)]
    if not arrays:
        raise _fail(path, f"holds no array (keys: {', '.join(map(str, named)) or 'none'})")
    return arrays[0]


def _read_npy(path) -> np.ndarray:
    with open(path, "rb") as f:
        if f.read(len(_NPY_MAGIC)) != _NPY_MAGIC:
            raise _fail(path, "not a .npy file (bad magic number)")
    try:
        return np.load(path, allow_pickle=False)
    except ValueError as exc:
        if "allow_pickle" in str(exc):
            raise UnsafeFileError(f"{path}: holds pickled Python objects, which are not loaded") from None
        raise _fail(path, f"malformed or truncated .npy ({exc})") from None


def _read_npz(path):
    if not zipfile.is_zipfile(path):  # else np.load would try it as a pickle
        raise _fail(path, "not a .npz file (not a zip archive)")
    try:
        with np.load(path, allow_pickle=False) as archive:
            keys = [k for k in _POINT_KEYS if k in archive.files] or archive.files[:1]
            if not keys:
                raise _fail(path, "the .npz archive holds no array")
            return archive[keys[0]]
    except ValueError as exc:
        if isinstance(exc, FileFormatError):
            raise
        if "allow_pickle" in str(exc):
            raise UnsafeFileError(f"{path}: holds pickled Python objects, which are not loaded") from None
        raise _fail(path, f"malformed or truncated .npz ({exc})") from None
    except (zipfile.BadZipFile, EOFError, OSError) as exc:
        raise _fail(path, f"malformed or truncated .npz ({exc})") from None


def _read_kitti_bin(path) -> np.ndarray:
    # KITTI velodyne scans: float32 records (x, y, z, reflectance), nothing else in the file.
    size = os.path.getsize(path)
    if size % 16:
        raise _fail(path, f"a KITTI .bin holds 16-byte records (4 x float32), but its size {size} is not a multiple of 16")
    return np.fromfile(path, dtype="<f4").reshape(-1, 4)[:, :3]


def _read_pth(path):
    try:
        value = _safe_pickle.load(path)
    except _safe_pickle.ForbiddenGlobal as exc:
        raise UnsafeFileError(f"{path}: {exc}") from None
    except Exception as exc:  # a malformed pickle can fail in any of the unpickler's steps
        raise _fail(path, f"malformed or truncated pickle ({type(exc).__name__}: {exc})") from None
    return _pick(path, value) if isinstance(value, dict) else value


def _read_text(path) -> np.ndarray:
    # .xyz: "x y z [more columns]" per line. .pts: the same after an optional point-count line.
    # Parsed strictly here: Open3D skips unparsable lines without an error.
    rows = [line for line in Path(path).read_text(encoding="latin1").splitlines() if line.strip()]
    expected = None
    if rows and len(rows[0].split()) == 1 and rows[0].strip().isdigit():
        expected, rows = int(rows[0]), rows[1:]
    if expected is not None and expected != len(rows):
        raise _fail(path, f"the first line announces {expected} points but {len(rows)} lines follow")
    if not rows:
        return np.zeros((0, 3), np.float64)
    try:
        return np.loadtxt(rows, usecols=(0, 1, 2), ndmin=2, dtype=np.float64)
    except (ValueError, IndexError) as exc:
        raise _fail(path, f"malformed text points; each line needs x y z ({exc})") from None


_READERS = {
    ".ply": _ply_pcd.read_ply,
    ".pcd": _ply_pcd.read_pcd,
    ".xyz": _read_text,
    ".pts": _read_text,
    ".npy": _read_npy,
    ".npz": _read_npz,
    ".bin": _read_kitti_bin,
    ".pth": _read_pth,
}


def read_points(path) -> np.ndarray:
    """Read the (N, 3) points of a cloud file, in the file's frame and unit.

    Formats by extension (case-insensitive): ``.ply`` (ASCII or binary), ``.pcd`` (ascii,
    binary, binary_compressed), ``.xyz`` / ``.pts`` (text, x y z first on each line), ``.npy``,
    ``.npz`` (key "points", "xyz" or "pcd", else the first array), KITTI velodyne ``.bin``
    (float32 x, y, z, reflectance; reflectance dropped) and 3DMatch ``.pth`` fragments (pickled
    numpy arrays, plain or in either torch.save container; read without torch and without
    admitting any pickled global but numpy's array rebuilders).

    Returns:
        (N, 3) C-contiguous array, float32 where the file stores float32 (binary PLY/PCD, .npy,
        .bin), float64 where it stores float64 or text; other numeric types become float64.

    Raises:
        FileNotFoundError: ``path`` does not exist.
        FileFormatError: unknown extension; malformed, truncated or empty file; not (N, 3).
        UnsafeFileError: a pickle that names anything but numpy's array rebuilders.
    """
    path = Path(os.fspath(path))
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        raise _fail(path, f"unknown point cloud extension {path.suffix!r}; readable: {', '.join(_READERS)}")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    return _as_cloud(path, reader(path))


def _write_text(path, points: np.ndarray) -> None:
    # 9 / 17 significant digits give back the exact float32 / float64 values.
    digits = 9 if points.dtype == np.float32 else 17
    np.savetxt(path, points, fmt=f"%.{digits}g")


def _write_npy(path, points: np.ndarray) -> None:
    with open(path, "wb") as f:  # a file object: np.save would append .npy to other names
        np.save(f, points, allow_pickle=False)


_WRITERS = {".ply": _ply_pcd.write_ply, ".pcd": _ply_pcd.write_pcd, ".xyz": _write_text, ".npy": _write_npy}


def write_points(path, points) -> None:
    """Write (N, 3) float32/float64 ``points`` to ``.ply`` / ``.pcd`` (binary), ``.xyz`` or ``.npy``.

    The dtype is kept (float32 or float64 properties / fields); :func:`read_points` gives back
    exactly the same array. Parent folders must exist.
    """
    path = Path(os.fspath(path))
    writer = _WRITERS.get(path.suffix.lower())
    if writer is None:
        raise _fail(path, f"unknown point cloud extension {path.suffix!r}; writable: {', '.join(_WRITERS)}")
    writer(path, as_points(points, "points"))
