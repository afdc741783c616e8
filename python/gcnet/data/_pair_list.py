"""KPConv-style 3DMatch pair lists (``3DMatch.pkl``, ``3DLoMatch.pkl``, ``train_info.pkl``,
``val_info.pkl``), read without running code from the file.

A pair list is a pickled dict of equally long lists: ``src`` and ``tgt`` (fragment paths
relative to the data root), ``rot`` ((3, 3) arrays) and ``trans`` ((3, 1) or (3,) arrays) that
map src points into the tgt frame (``p_tgt = rot @ p_src + trans``), and ``overlap`` (floats).
The unpickler admits numpy's array rebuilders (as :mod:`gcnet._safe_pickle` does) and the
builtin containers (older protocols rebuild ``set``/``frozenset`` through a global); anything
else, torch tensors included, raises :class:`~gcnet.errors.UnsafeFileError`.

The published lists hold rotations that are orthonormal only to their printed precision (146 of
the 1,623 3DMatch entries have |det R - 1| above 1e-3, up to 1.7e-3). A rotation within
:data:`PUBLISHED_ATOL` (1e-2) of orthonormal but outside :data:`gcnet.transforms.RIGID_ATOL` is
replaced by the nearest rotation (SVD), the entries so treated are listed in
``PairList.projected`` and a warning says how many; anything further from a rotation is refused.
"""

from __future__ import annotations

import builtins
import logging
import os
from typing import NamedTuple

import numpy as np

from .. import _safe_pickle
from ..errors import FileFormatError, UnsafeFileError
from ..transforms import RIGID_ATOL, rigidity_problem

# This module parses files: whatever escapes it is a statement about a file (the CLI reports it so).
PARSES_FILES = True

logger = logging.getLogger(__name__)

REQUIRED_KEYS = ("src", "tgt", "rot", "trans")
# How far from orthonormal (max |R^T R - I|, |det R - 1|) a published rotation may be and still
# be taken for a rotation at its printed precision; it is then projected onto SO(3).
PUBLISHED_ATOL = 1e-2
_CONTAINERS = {name: getattr(builtins, name) for name in ("dict", "list", "tuple", "set", "frozenset")}


class PairList(NamedTuple):
    """The entries of a pair list, one per pair, in file order."""

    src: list[str]  # fragment paths relative to the data root
    tgt: list[str]
    T_tgt_src: np.ndarray  # (P, 4, 4) float64, p_tgt = T @ p_src
    overlap: list[float | None]  # None where the file has no overlap
    projected: tuple[int, ...] = ()  # entries whose rotation was projected onto the nearest rotation


class _ContainerUnpickler(_safe_pickle._NumpyOnlyUnpickler):
    def find_class(self, module, name):
        if module in ("builtins", "__builtin__") and name in _CONTAINERS:
            return _CONTAINERS[name]
        return super().find_class(module, name)


def _fail(path, message: str) -> FileFormatError:
    return FileFormatError(f"{path}: {message}")


def _unpickle(path):
    try:
        with open(path, "rb") as stream:
            return _ContainerUnpickler(stream).load()
    except _safe_pickle.ForbiddenGlobal as exc:
        raise UnsafeFileError(f"{path}: {exc}") from None
    except Exception as exc:  # a malformed pickle can fail in any of the unpickler's steps
        raise _fail(path, f"malformed or truncated pickle ({type(exc).__name__}: {exc})") from None


def _nearest_rotation(R: np.ndarray) -> np.ndarray:
    """The rotation closest to ``R`` in the Frobenius norm (``R`` near a rotation, det > 0)."""
    U, _, Vt = np.linalg.svd(R)
    return U @ Vt


def _transform(path, k: int, rot, trans) -> tuple[np.ndarray, bool]:
    """(T_tgt_src, whether its rotation had to be projected)."""
    try:
        R = np.asarray(rot, dtype=np.float64)
        t = np.asarray(trans, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise _fail(path, f"entry {k}: rot/trans are not numeric arrays") from None
    if R.shape != (3, 3) or t.shape != (3,):
        raise _fail(path, f"entry {k}: rot must be (3, 3) and trans (3, 1), got {R.shape} and {np.shape(trans)}")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    with np.errstate(all="ignore"):  # huge entries overflow R^T R: not a rotation either way
        if rigidity_problem(T, RIGID_ATOL) is None:
            return T, False
        problem = rigidity_problem(T, PUBLISHED_ATOL)
    if problem:
        raise _fail(path, f"entry {k}: rot/trans is not a rigid transform: {problem}")
    T[:3, :3] = _nearest_rotation(R)
    return T, True


def _report_projected(path, rotations: list, count: int) -> None:
    R = np.stack([np.asarray(r, dtype=np.float64) for r in rotations])
    det = float(np.abs(np.linalg.det(R) - 1).max())
    orthogonality = float(np.abs(R.transpose(0, 2, 1) @ R - np.eye(3)).max())
    logger.warning("%s: %d of %d rotations are orthonormal only to their printed precision (|det R - 1| up to "
                   "%.2g, max |R^T R - I| up to %.2g; tolerance %g): replaced by the nearest rotation",
                   path, len(R), count, det, orthogonality, RIGID_ATOL)


def read_pair_list(path) -> PairList:
    """Read and check a pair list; errors name the file (and the entry at fault).

    Raises:
        FileNotFoundError: no such file.
        FileFormatError: not a dict of equally long lists with src, tgt, rot, trans; a
            rotation further than ``PUBLISHED_ATOL`` (1e-2) from orthonormal (one within it but
            beyond 1e-3 is projected onto the nearest rotation and listed in ``projected``).
        UnsafeFileError: the pickle names a global outside numpy's rebuilders and the builtin
            containers.
    """
    path = os.fspath(path)
    if not os.path.isfile(path):
        raise FileNotFoundError(f"{path}: no such file")
    value = _unpickle(path)
    if not isinstance(value, dict):
        raise _fail(path, f"expected a dict of lists, found {type(value).__name__}")
    missing = [key for key in REQUIRED_KEYS if key not in value]
    if missing:
        raise _fail(path, f"missing keys {', '.join(missing)} (found: {', '.join(map(str, value)) or 'none'})")
    lengths = {key: len(value[key]) for key in (*REQUIRED_KEYS, "overlap") if key in value}
    if len(set(lengths.values())) != 1:
        raise _fail(path, f"the lists differ in length: {lengths}")
    count = lengths["src"]
    for key in ("src", "tgt"):
        bad = [k for k, p in enumerate(value[key]) if not isinstance(p, str)]
        if bad:
            raise _fail(path, f"entry {bad[0]}: {key} must be a path string, got {type(value[key][bad[0]]).__name__}")
    read = [_transform(path, k, value["rot"][k], value["trans"][k]) for k in range(count)]
    T = np.stack([T for T, _ in read]) if count else np.zeros((0, 4, 4))
    projected = [k for k, (_, was) in enumerate(read) if was]
    if projected:
        _report_projected(path, [value["rot"][k] for k in projected], count)
    overlap = [None if o is None else float(o) for o in value.get("overlap", [None] * count)]
    return PairList(list(value["src"]), list(value["tgt"]), T, overlap, tuple(projected))
