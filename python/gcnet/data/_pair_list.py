"""KPConv-style 3DMatch pair lists (``3DMatch.pkl``, ``3DLoMatch.pkl``, ``train_info.pkl``,
``val_info.pkl``), read without running code from the file.

A pair list is a pickled dict of equally long lists: ``src`` and ``tgt`` (fragment paths
relative to the data root), ``rot`` ((3, 3) arrays) and ``trans`` ((3, 1) or (3,) arrays) that
map src points into the tgt frame (``p_tgt = rot @ p_src + trans``), and ``overlap`` (floats).
The unpickler admits numpy's array rebuilders (as :mod:`gcnet._safe_pickle` does) and the
builtin containers (older protocols rebuild ``set``/``frozenset`` through a global); anything
else, torch tensors included, raises :class:`~gcnet.errors.UnsafeFileError`.
"""

from __future__ import annotations

import builtins
import os
from typing import NamedTuple

import numpy as np

from .. import _safe_pickle
from ..transforms import rigidity_problem
from ..errors import FileFormatError, UnsafeFileError

REQUIRED_KEYS = ("src", "tgt", "rot", "trans")
_CONTAINERS = {name: getattr(builtins, name) for name in ("dict", "list", "tuple", "set", "frozenset")}


class PairList(NamedTuple):
    """The entries of a pair list, one per pair, in file order."""

    src: list[str]  # fragment paths relative to the data root
    tgt: list[str]
    T_tgt_src: np.ndarray  # (P, 4, 4) float64, p_tgt = T @ p_src
    overlap: list[float | None]  # None where the file has no overlap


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


def _transform(path, k: int, rot, trans) -> np.ndarray:
    try:
        R = np.asarray(rot, dtype=np.float64)
        t = np.asarray(trans, dtype=np.float64).reshape(-1)
    except (TypeError, ValueError):
        raise _fail(path, f"entry {k}: rot/trans are not numeric arrays") from None
    if R.shape != (3, 3) or t.shape != (3,):
        raise _fail(path, f"entry {k}: rot must be (3, 3) and trans (3, 1), got {R.shape} and {np.shape(trans)}")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    problem = rigidity_problem(T)
    if problem:
        raise _fail(path, f"entry {k}: rot/trans is not a rigid transform: {problem}")
    return T


def read_pair_list(path) -> PairList:
    """Read and check a pair list; errors name the file (and the entry at fault).

    Raises:
        FileNotFoundError: no such file.
        FileFormatError: not a dict of equally long lists with src, tgt, rot, trans; a
            transform that is not rigid within 1e-3.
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
    T = np.stack([_transform(path, k, value["rot"][k], value["trans"][k]) for k in range(count)]) if count else np.zeros((0, 4, 4))
    overlap = [None if o is None else float(o) for o in value.get("overlap", [None] * count)]
    return PairList(list(value["src"]), list(value["tgt"]), T, overlap)
