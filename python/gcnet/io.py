"""Reading and writing point clouds and poses.

Clouds: :func:`read_points` / :func:`write_points` by extension. Poses and benchmark ground
truth (4x4 text matrices, 3DMatch ``gt.log`` / ``gt.info`` / ``gt_overlap.log``, KITTI poses
and calibration) live in :mod:`gcnet._pose_files` and are re-exported here.

Every error names the file: a missing file raises ``FileNotFoundError``; an unknown extension,
a malformed, truncated or empty file raises :class:`~gcnet.errors.FileFormatError` (a
ValueError and a :class:`~gcnet.errors.GCNetError`), naming the line or byte where it helps; a
pickle that would run code raises :class:`~gcnet.errors.UnsafeFileError`. Readers are strict:
a file holds exactly what its header declares (a text file ends with a line break, since a
value cut short would still read as a number), and no declared size is allocated before the
file is seen to hold it. No reader executes code from a file or imports Open3D.
"""

from __future__ import annotations

import ast
import math
import os
import zipfile
import zlib
from pathlib import Path

import numpy as np

from . import _atomic, _ply_pcd, _safe_pickle
from ._pose_files import (
    InfoEntry,
    LogEntry,
    OverlapEntry,
    read_gt_info,
    read_gt_log,
    read_gt_overlap,
    read_kitti_calibration,
    read_kitti_poses,
    format_pose,
    read_pose,
    write_gt_info,
    write_gt_log,
    write_pose,
)
from ._validation import as_points as _as_points
from ._validation import as_real_array
from .errors import FileFormatError, GCNetError, UnsafeFileError

# This module parses files: whatever escapes it is a statement about a file (the CLI reports it so).
PARSES_FILES = True

__all__ = [
    "GCNetError",
    "FileFormatError",
    "UnsafeFileError",
    "read_points",
    "write_points",
    "read_pose",
    "write_pose",
    "format_pose",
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


def _cause(exc: BaseException) -> str:
    """``zlib.error: ...``: the type (with its module unless builtin) and the message of ``exc``."""
    kind = type(exc).__qualname__ if type(exc).__module__ == "builtins" else f"{type(exc).__module__}.{type(exc).__qualname__}"
    return f"{kind}: {exc}"


def _as_cloud(path, array) -> np.ndarray:
    """An (N, 3) float32/float64 array from what a file held, converted exactly as register()
    converts an array (:func:`~gcnet._validation.as_real_array`: float16 -> float32, integers
    -> float64, an integer beyond 2**53 refused)."""
    if not isinstance(array, np.ndarray):
        raise _fail(path, f"expected a numpy array of points, found {type(array).__name__}")
    if array.ndim != 2 or array.shape[1] != 3:
        raise _fail(path, f"expected points of shape (N, 3), found shape {array.shape}")
    if array.dtype.kind not in "iuf":
        raise _fail(path, f"expected real-valued points, found dtype {array.dtype}")
    try:
        return np.ascontiguousarray(as_real_array(array, "the file"))
    except (TypeError, ValueError) as exc:
        raise _fail(path, str(exc)) from None


def _pick(path, named: dict):
    """The points array of a container: a preferred key, else its first array."""
    for key in _POINT_KEYS:
        if key in named:
            return named[key]
    arrays = [value for value in named.values() if isinstance(value, np.ndarray)]
    if not arrays:
        raise _fail(path, f"holds no array (keys: {', '.join(map(str, named)) or 'none'})")
    return arrays[0]


_NPY_MAX_HEADER = 10_000  # numpy's own limit on a header (np.lib.format, max_header_size)
# Deflate expands at most ~1032-fold (the format's limit): a member that declares more is lying.
_DEFLATE_MAX_RATIO = 1032


def _npy_dtype(where, descr) -> np.dtype:
    try:
        dtype = np.lib.format.descr_to_dtype(descr)
    except (TypeError, ValueError, KeyError, IndexError) as exc:
        raise _fail(where, f"malformed .npy header: bad descr {descr!r:.60} ({exc})") from None
    if dtype.hasobject:
        raise UnsafeFileError(f"{where}: holds pickled Python objects, which are not loaded")
    return dtype


def _npy_header(where, stream) -> tuple[np.dtype, tuple, bool, int]:
    """(dtype, shape, fortran order, header length) of the .npy data in ``stream``, checked
    strictly; numpy's own parser lets tokenize errors and huge shapes through."""
    prefix = stream.read(len(_NPY_MAGIC) + 2)
    if len(prefix) < len(_NPY_MAGIC) or prefix[: len(_NPY_MAGIC)] != _NPY_MAGIC:
        raise _fail(where, "not a .npy file (bad magic number)")
    major = prefix[len(_NPY_MAGIC)] if len(prefix) > len(_NPY_MAGIC) else None
    if major not in (1, 2, 3):
        raise _fail(where, f"unsupported .npy format version {major}")
    width = 2 if major == 1 else 4
    raw_length = stream.read(width)
    if len(raw_length) != width:
        raise _fail(where, f"truncated .npy header at byte {len(prefix) + len(raw_length)}")
    length = int.from_bytes(raw_length, "little")
    if length > _NPY_MAX_HEADER:
        raise _fail(where, f"malformed .npy header: it claims {length} bytes (at most {_NPY_MAX_HEADER})")
    text = stream.read(length)
    if len(text) != length:
        raise _fail(where, f"truncated .npy header: {length} bytes announced, {len(text)} present")
    try:
        header = ast.literal_eval(text.decode("utf8" if major == 3 else "latin1"))
    except (ValueError, SyntaxError, TypeError, MemoryError, RecursionError, UnicodeDecodeError) as exc:
        raise _fail(where, f"malformed .npy header ({type(exc).__name__})") from None
    if not isinstance(header, dict) or sorted(header) != ["descr", "fortran_order", "shape"]:
        raise _fail(where, f"malformed .npy header: {str(header)[:80]!r}")
    shape, fortran = header["shape"], header["fortran_order"]
    if not isinstance(shape, tuple) or not all(type(d) is int and d >= 0 for d in shape) or not isinstance(fortran, bool):
        raise _fail(where, f"malformed .npy header: shape {shape!r:.60}, fortran_order {fortran!r:.20}")
    return _npy_dtype(where, header["descr"]), shape, fortran, len(prefix) + width + length


def _read_npy_stream(where, stream, size: int) -> np.ndarray:
    """The array of a .npy held in ``stream`` of ``size`` bytes: the header's shape is checked
    against the bytes present before anything is allocated."""
    dtype, shape, fortran, offset = _npy_header(where, stream)
    need, have = math.prod(shape) * dtype.itemsize, size - offset
    if need != have:
        problem = "truncated" if need > have else "trailing bytes"
        raise _fail(where, f"{problem}: the header (shape {shape}, dtype {dtype}) declares {need} bytes of data "
                           f"after byte {offset}, the file holds {have}")
    array = np.empty(math.prod(shape), dtype)
    view, done = array.view(np.uint8), 0
    while done < need:
        count = stream.readinto(view[done:])
        if not count:
            raise _fail(where, f"truncated: the data ends at byte {offset + done}, {need} bytes of data were declared")
        done += count
    return array.reshape(shape, order="F" if fortran else "C")


def _read_npy(path) -> np.ndarray:
    with open(path, "rb") as f:
        return _read_npy_stream(path, f, os.fstat(f.fileno()).st_size)


def _npz_arrays(path, select=lambda names: names) -> dict:
    """{name: array} of the .npy members of a .npz archive that ``select(names)`` keeps, each
    read as strictly as a .npy file (:func:`read_points`' rules); also gcnet.data.kitti's reader.

    Raises:
        FileFormatError: not a zip archive, or a member malformed, truncated, compressed by
            anything but deflate, or declaring more bytes than its compressed size can hold.
        UnsafeFileError: a member holds pickled objects.
    """
    if not zipfile.is_zipfile(path):  # else np.load would try it as a pickle
        raise _fail(path, "not a .npz file (not a zip archive)")
    arrays = {}
    try:
        with zipfile.ZipFile(path) as archive:
            members = {info.filename[:-4]: info for info in archive.infolist() if info.filename.endswith(".npy")}
            for name in select(list(members)):
                info = members[name]
                where = f"{path} (member {info.filename})"
                if info.compress_type not in (zipfile.ZIP_STORED, zipfile.ZIP_DEFLATED):
                    raise _fail(where, f"unsupported zip compression {info.compress_type} (numpy writes stored or deflated)")
                limit = info.compress_size * (1 if info.compress_type == zipfile.ZIP_STORED else _DEFLATE_MAX_RATIO)
                if info.file_size > limit:
                    raise _fail(where, f"declares {info.file_size} bytes, more than {info.compress_size} "
                                       "compressed bytes can hold")
                with archive.open(info) as member:
                    arrays[name] = _read_npy_stream(where, member, info.file_size)
                    if member.read(1):  # also makes zipfile check the CRC
                        raise _fail(where, "the member holds more bytes than it declares")
    except (FileNotFoundError, PermissionError, IsADirectoryError):
        raise
    except (zipfile.BadZipFile, zlib.error, EOFError, NotImplementedError, RuntimeError, OSError) as exc:
        # OSError too: zipfile seeks where a damaged directory points (EINVAL before the start)
        raise _fail(path, f"malformed or truncated .npz ({_cause(exc)})") from None
    return arrays


def _read_npz(path):
    arrays = _npz_arrays(path, lambda names: ([k for k in _POINT_KEYS if k in names] or names)[:1])
    if not arrays:
        raise _fail(path, "the .npz archive holds no array")
    return next(iter(arrays.values()))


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
        raise _fail(path, f"malformed or truncated pickle ({_cause(exc)})") from None
    return _pick(path, value) if isinstance(value, dict) else value


_UTF8_BOM = b"\xef\xbb\xbf"


def _text_rows(path) -> str:
    """The text of a points file: a UTF-8 byte-order mark dropped (editors on Windows write one),
    commas read as separators (.csv, and .xyz / .txt that spreadsheets wrote)."""
    data = Path(path).read_bytes()
    if data.startswith(_UTF8_BOM):
        data = data[len(_UTF8_BOM):]
    return data.decode("latin1").replace(",", " ")


def _is_number(word: str) -> bool:
    try:
        float(word)
    except ValueError:
        return False
    return True


def _read_text(path) -> np.ndarray:
    # .xyz: "x y z [more columns]" per line. .pts: the same after an optional point-count line.
    # Parsed strictly here: Open3D skips unparsable lines without an error.
    text = _text_rows(path)
    # Many writers omit the final line break: such a last line is read when it holds as many
    # values as the lines before it; fewer is a file cut short (checked below).
    unterminated = bool(text.strip()) and not text[-1].isspace()
    rows = [line for line in text.splitlines() if line.strip()]
    header = 0
    if Path(path).suffix.lower() == ".csv" and rows and not any(_is_number(word) for word in rows[0].split()):
        header, rows = 1, rows[1:]  # a spreadsheet's column names ("x,y,z")
    expected = None
    if rows and len(rows[0].split()) == 1 and rows[0].strip().isascii() and rows[0].strip().isdigit():
        expected, rows = int(rows[0]), rows[1:]
    if expected is not None and expected != len(rows):
        raise _fail(path, f"the first line announces {expected} points but {len(rows)} lines follow")
    if not rows:
        return np.zeros((0, 3), np.float64)
    # every line has the columns of the first (two lines run together would read as one)
    first = header + (1 if expected is not None else 0)
    widths = [len(row.split()) for row in rows]
    for number, width in enumerate(widths):
        if width != widths[0]:
            line = [k for k, line in enumerate(text.splitlines(), start=1) if line.strip()][number + first]
            if unterminated and number == len(widths) - 1:
                raise _fail(path, f"line {line}: the file ends inside a value, without a line break after it, with "
                                  f"{width} values where the lines before have {widths[0]} (truncated?)")
            raise _fail(path, f"line {line}: {width} values, the first line has {widths[0]}")
    try:
        return np.loadtxt(rows, usecols=(0, 1, 2), ndmin=2, dtype=np.float64)
    except (ValueError, IndexError) as exc:
        raise _fail(path, f"malformed text points; each line needs x y z ({exc})") from None


_READERS = {
    ".ply": _ply_pcd.read_ply,
    ".pcd": _ply_pcd.read_pcd,
    ".xyz": _read_text,
    ".pts": _read_text,
    ".txt": _read_text,
    ".csv": _read_text,
    ".npy": _read_npy,
    ".npz": _read_npz,
    ".bin": _read_kitti_bin,
    ".pth": _read_pth,
}


READABLE_EXTENSIONS = tuple(_READERS)  # what read_points reads


def read_points(path) -> np.ndarray:
    """Read the (N, 3) points of a cloud file, in the file's frame and unit.

    Formats by extension (case-insensitive): ``.ply`` (ASCII or binary), ``.pcd`` (ascii,
    binary, binary_compressed), ``.xyz`` / ``.pts`` / ``.txt`` / ``.csv`` (text, x y z first on
    each line, separated by spaces, tabs or commas; a UTF-8 byte-order mark is ignored), ``.npy``,
    ``.npz`` (key "points", "xyz" or "pcd", else the first array), KITTI velodyne ``.bin``
    (float32 x, y, z, reflectance; reflectance dropped) and 3DMatch ``.pth`` fragments (pickled
    numpy arrays, plain or in either torch.save container; read without torch and without
    admitting any pickled global but numpy's array rebuilders).

    Returns:
        (N, 3) C-contiguous array, float32 where the file stores float32 (binary PLY/PCD, .npy,
        .bin), float64 where it stores float64 or text; converted exactly: float16 becomes
        float32, integers float64 (one beyond 2**53 in magnitude is refused).

    Raises:
        FileNotFoundError: ``path`` does not exist. IsADirectoryError: it is a folder.
        FileFormatError: unknown extension; malformed, truncated or empty file; not (N, 3).
        UnsafeFileError: a pickle that names anything but numpy's array rebuilders.
    """
    path = Path(os.fspath(path))
    reader = _READERS.get(path.suffix.lower())
    if reader is None:
        raise _fail(path, f"unknown point cloud extension {path.suffix!r}; readable: {', '.join(_READERS)}")
    if path.is_dir():
        raise IsADirectoryError(f"{path}: is a folder, not a point cloud file")
    if not path.is_file():
        raise FileNotFoundError(f"{path}: no such file")
    if path.stat().st_size == 0 and path.suffix.lower() in (".ply", ".pcd", ".npy", ".npz", ".pth"):
        # these formats begin with a header: an empty file is none of them (a failed copy, a full disk)
        raise _fail(path, "the file is empty (0 bytes)")
    try:
        array = reader(path)
    except (GCNetError, OSError, MemoryError):
        raise
    except Exception as exc:  # a parser's own error (numpy, zlib, ...) still names the file
        raise _fail(path, f"unreadable ({_cause(exc)})") from exc
    return _as_cloud(path, array)


def read_viewpoint(path) -> np.ndarray | None:
    """Where the sensor stood in a cloud file's frame, when the file says: the translation of a
    ``.pcd`` file's VIEWPOINT (PCL's sensor origin), as a float64 (3,) array; None for other
    formats and for the default VIEWPOINT at the origin. The FPFH methods turn their normals to
    face it (``register(path_a, path_b)`` passes it on)."""
    path = Path(os.fspath(path))
    if path.suffix.lower() != ".pcd" or not path.is_file():
        return None
    return _ply_pcd.read_pcd_viewpoint(path)


def _write_text(path, points: np.ndarray) -> None:
    # 9 / 17 significant digits give back the exact float32 / float64 values.
    digits = 9 if points.dtype == np.float32 else 17
    with _atomic.atomic_open(path, "wb") as f:
        np.savetxt(f, points, fmt=f"%.{digits}g")


def _write_npy(path, points: np.ndarray) -> None:
    with _atomic.atomic_open(path, "wb") as f:  # a file object: np.save would append .npy to other names
        np.save(f, points, allow_pickle=False)


_WRITERS = {".ply": _ply_pcd.write_ply, ".pcd": _ply_pcd.write_pcd, ".xyz": _write_text, ".npy": _write_npy}
WRITABLE_EXTENSIONS = tuple(_WRITERS)  # what write_points writes (the CLI checks outputs against it first)


def write_points(path, points) -> None:
    """Write (N, 3) float32/float64 ``points`` (an array, or an Open3D cloud) to ``.ply`` /
    ``.pcd`` (binary), ``.xyz`` or ``.npy``.

    The dtype is kept (float32 or float64 properties / fields); :func:`read_points` gives back
    exactly the same array. Parent folders must exist. The file is written atomically (a
    temporary file in its folder, synced, then renamed over ``path``): a failed write leaves
    an existing ``path`` as it was, and its OSError names ``path``.
    """
    path = Path(os.fspath(path))
    writer = _WRITERS.get(path.suffix.lower())
    if writer is None:
        raise _fail(path, f"unknown point cloud extension {path.suffix!r}; writable: {', '.join(_WRITERS)}")
    if not isinstance(points, np.ndarray) and (hasattr(points, "points") or hasattr(points, "point")):
        from ._inputs import open3d_points

        points = open3d_points(points)  # an Open3D cloud, as register() takes it
    writer(path, _as_points(points, "points"))
