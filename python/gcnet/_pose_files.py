"""Text files of poses: 4x4 matrices, 3DMatch benchmark ground truth, KITTI poses and calibration.

Readers check what they read (shape, finiteness, rigidity as :mod:`gcnet.transforms` defines
it) and name the file and line at fault; writers check their arguments and write every float
with ``repr`` so that reading back gives exactly the same values. Public through :mod:`gcnet.io`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from . import _atomic
from .errors import FileFormatError
from .transforms import RIGID_ATOL, _matrix, as_transform, rigidity_problem

# This module parses files: whatever escapes it is a statement about a file (the CLI reports it so).
PARSES_FILES = True


class LogEntry(NamedTuple):
    """One pair of a 3DMatch ``gt.log``: ``T`` is (4, 4) float64 ``T_i_j``, ``p_i = T @ p_j``."""

    i: int
    j: int
    n: int  # number of fragments in the scene
    T: np.ndarray


class InfoEntry(NamedTuple):
    """One pair of a 3DMatch ``gt.info``: the (6, 6) float64 information matrix of (t, q_xyz)."""

    i: int
    j: int
    n: int
    info: np.ndarray


class OverlapEntry(NamedTuple):
    """One line of a 3DMatch ``gt_overlap.log``: the overlap fraction of fragments i and j."""

    i: int
    j: int
    overlap: float


def _fail(path, message: str) -> FileFormatError:
    return FileFormatError(f"{path}: {message}")


def _lines(path, cut_ok: bool = False):
    """(line number, words) of the non-blank lines of a text file. A file whose last value is not
    followed by a line break (or other white space) may have been cut short inside that value,
    which would still read as a number: an error unless ``cut_ok``."""
    with open(path, encoding="latin1") as f:
        text = f.read()
    lines = [(number, words) for number, line in enumerate(text.split("\n"), start=1) if (words := line.split())]
    if lines and not cut_ok and not text[-1].isspace():
        raise _fail(path, f"line {lines[-1][0]}: the file ends inside a value, without a line break after it (truncated?)")
    return lines


def _floats(path, number: int, words, count: int) -> np.ndarray:
    if len(words) != count:
        raise _fail(path, f"line {number}: expected {count} numbers, found {len(words)}")
    try:
        return np.array(words, dtype=np.float64)
    except ValueError:
        raise _fail(path, f"line {number}: not numbers: {' '.join(words)[:80]!r}") from None


def _ints(path, number: int, words, count: int) -> list[int]:
    try:
        if len(words) != count:
            raise ValueError
        return [int(w) for w in words]
    except ValueError:
        raise _fail(path, f"line {number}: expected {count} integers, found {' '.join(words)[:80]!r}") from None


def _rigidity(T, atol: float) -> str | None:
    with np.errstate(all="ignore"):  # a file's huge values overflow R^T R: not rigid either way, no warning
        return rigidity_problem(T, atol)


def _fmt(row) -> str:
    return "\t".join(repr(float(v)) for v in row)  # repr: shortest text that reads back exactly


# ------------------------------------------------------------------------------- single poses


def read_pose(path, atol: float = RIGID_ATOL) -> np.ndarray:
    """A (4, 4) float64 rigid transform from a text file of 4 rows of 4 numbers (or 3 rows of 4,
    the last row [0, 0, 0, 1] implied). Which frame maps to which is the file's convention
    (e.g. ``T_target_source.txt``). Raises FileFormatError if it is not rigid within ``atol``.
    The 4-row form may end without a line break (a cut inside its last row, 0 0 0 1, shows); the
    3-row form, whose last number is a translation, may not."""
    lines = _lines(path, cut_ok=True)
    if len(lines) == 3:
        lines = _lines(path)
    if len(lines) not in (3, 4):
        raise _fail(path, f"expected a 4x4 (or 3x4) matrix, found {len(lines)} non-blank lines")
    T = np.eye(4)
    T[: len(lines)] = [_floats(path, number, words, 4) for number, words in lines]
    problem = _rigidity(T, atol)
    if problem:
        raise _fail(path, f"not a rigid transform: {problem}")
    return T


def write_pose(path, T, atol: float = RIGID_ATOL) -> None:
    """Write the (4, 4) rigid transform ``T`` as 4 lines of 4 numbers (exactly re-readable)."""
    _atomic.write_text(path, format_pose(T, atol), encoding="ascii")  # atomic: a failed write keeps the old file


def format_pose(T, atol: float = RIGID_ATOL) -> str:
    """The text of a pose file for the (4, 4) rigid ``T``: 4 lines of 4 numbers, exactly re-readable."""
    return "".join(_fmt(row) + "\n" for row in as_transform(T, "T", atol))


# ------------------------------------------------------------------------- 3DMatch benchmark


def _read_pair_blocks(path, size: int):
    """(i, j, n, header line, (size, size) matrix) per block of an ``i j n`` + matrix file."""
    lines = _lines(path)
    if len(lines) % (size + 1):
        raise _fail(path, f"truncated: {len(lines)} non-blank lines is not a whole number of {size + 1}-line blocks")
    blocks = []
    for k in range(0, len(lines), size + 1):
        number, words = lines[k]
        i, j, n = _ints(path, number, words, 3)
        matrix = np.stack([_floats(path, num, w, size) for num, w in lines[k + 1 : k + size + 1]])
        blocks.append((i, j, n, number, matrix))
    return blocks


def _write_pair_blocks(path, entries, size: int, check) -> None:
    text = []
    for index, entry in enumerate(entries):
        try:
            i, j, n, matrix = entry
        except (TypeError, ValueError):
            raise ValueError(f"entries[{index}] must be (i, j, n, matrix), got {entry!r:.80}") from None
        matrix = check(matrix, f"entries[{index}] matrix")
        text.append(f"{int(i)}\t{int(j)}\t{int(n)}\n" + "".join(_fmt(row) + "\n" for row in matrix))
    _atomic.write_text(path, "".join(text), encoding="ascii")


def read_gt_log(path, atol: float = RIGID_ATOL) -> list[LogEntry]:
    """The pairs of a 3DMatch ``gt.log``: blocks of ``i j n`` then the 4x4 ``T_i_j``
    (``p_i = T @ p_j``; n = fragments in the scene). Every matrix must be rigid within ``atol``."""
    entries = []
    for i, j, n, number, T in _read_pair_blocks(path, 4):
        problem = _rigidity(T, atol)
        if problem:
            raise _fail(path, f"the matrix of pair ({i}, {j}) after line {number} is not rigid: {problem}")
        entries.append(LogEntry(i, j, n, T))
    return entries


def write_gt_log(path, entries, atol: float = RIGID_ATOL) -> None:
    """Write ``entries`` (iterable of (i, j, n, T_i_j 4x4)) in the gt.log layout."""
    _write_pair_blocks(path, entries, 4, lambda T, name: as_transform(T, name, atol))


def _symmetry_problem(info) -> str | None:
    scale = max(float(np.abs(info).max()), 1e-300)
    asymmetry = float(np.abs(info - info.T).max()) / scale
    return None if asymmetry <= 1e-6 else f"it is not symmetric (relative asymmetry {asymmetry:.2g})"


def read_gt_info(path) -> list[InfoEntry]:
    """The pairs of a 3DMatch ``gt.info``: blocks of ``i j n`` then a symmetric 6x6 information
    matrix of the pose error xi = (t, q_xyz) (see :func:`gcnet.evaluation.metrics.registration_rmse_sq`)."""
    entries = []
    for i, j, n, number, info in _read_pair_blocks(path, 6):
        problem = "it holds NaN or infinite values" if not np.isfinite(info).all() else _symmetry_problem(info)
        if problem:
            raise _fail(path, f"the information matrix of pair ({i}, {j}) after line {number}: {problem}")
        entries.append(InfoEntry(i, j, n, info))
    return entries


def write_gt_info(path, entries) -> None:
    """Write ``entries`` (iterable of (i, j, n, info 6x6)) in the gt.info layout."""

    def check(info, name):
        info = _matrix(info, (6, 6), name)
        problem = _symmetry_problem(info)
        if problem:
            raise ValueError(f"{name}: {problem}")
        return info

    _write_pair_blocks(path, entries, 6, check)


def read_gt_overlap(path) -> list[OverlapEntry]:
    """The lines ``i,j,overlap`` of a 3DMatch ``gt_overlap.log`` (every fragment pair i < j of
    the scene, overlap a fraction in [0, 1])."""
    entries = []
    for number, words in _lines(path):
        fields = " ".join(words).replace(",", " ").split()
        i, j = _ints(path, number, fields[:2], 2)
        overlap = float(_floats(path, number, fields[2:], 1)[0])
        if not 0.0 <= overlap <= 1.0:
            raise _fail(path, f"line {number}: overlap {overlap} is not a fraction in [0, 1]")
        entries.append(OverlapEntry(i, j, overlap))
    return entries


# -------------------------------------------------------------------------------------- KITTI


def read_kitti_poses(path, atol: float = RIGID_ATOL) -> np.ndarray:
    """KITTI odometry ``poses/XX.txt``: (K, 4, 4) float64, pose k = ``T_cam0_camk`` (camera 0 of
    frame k into camera 0 of the first frame), from 12 numbers per line (3x4, row-major)."""
    lines = _lines(path)
    poses = np.tile(np.eye(4), (len(lines), 1, 1))
    for k, (number, words) in enumerate(lines):
        poses[k, :3] = _floats(path, number, words, 12).reshape(3, 4)
        problem = _rigidity(poses[k], atol)
        if problem:
            raise _fail(path, f"line {number}: not a rigid transform: {problem}")
    return poses


def read_kitti_calibration(path, atol: float = RIGID_ATOL) -> np.ndarray:
    """``T_cam_velo`` (4, 4) float64, velodyne -> camera 0, from a KITTI calibration file:
    odometry ``calib.txt`` (``Tr:``), object ``calib`` (``Tr_velo_to_cam:``), or raw
    ``calib_velo_to_cam.txt`` (``R:`` 9 numbers and ``T:`` 3 numbers)."""
    values = {}
    for number, words in _lines(path):
        key = words[0].rstrip(":")
        if key in ("Tr", "Tr_velo_to_cam", "R", "T"):
            values[key] = _floats(path, number, words[1:], {"R": 9, "T": 3}.get(key, 12))
    T = np.eye(4)
    if "Tr" in values or "Tr_velo_to_cam" in values:
        T[:3] = values.get("Tr", values.get("Tr_velo_to_cam")).reshape(3, 4)
    elif "R" in values and "T" in values:
        T[:3, :3], T[:3, 3] = values["R"].reshape(3, 3), values["T"]
    else:
        raise _fail(path, "no velodyne-to-camera transform (expected a 'Tr:', 'Tr_velo_to_cam:' or 'R:' and 'T:' line)")
    problem = _rigidity(T, atol)
    if problem:
        raise _fail(path, f"the velodyne-to-camera transform is not rigid: {problem}")
    return T

