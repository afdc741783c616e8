"""MVP-RG partial-to-partial object pairs from the challenge's HDF5 files (the challenge's published layout).

Keys, each with one row per pair (P pairs, 2,048 points per cloud, 16 categories):

* train file (``MVP_Train_RG.h5``): ``src``, ``tgt`` (P, 2048, 3) float32, ``cat_labels``
  (P,), and ``match_level``, ``rot_level`` where present. The two partial views are stored
  **aligned, in one common object frame**: the ground truth is the identity, and training code
  is expected to move each cloud by its own random pose (as the challenge's loader does) and
  compose the ground truth from the two poses.
* test file (``MVP_Test_RG.h5``): ``rotated_src``, ``rotated_tgt`` (P, 2048, 3) float32,
  ``transforms`` (P, 4, 4), ``cat_labels`` (P,), and ``match_level``, ``rot_level`` where
  present. ``transforms[k]`` maps ``rotated_src[k]`` into the frame of ``rotated_tgt[k]``
  (``T_target_source``).

h5py is imported on first use; the file is opened for each item (so a dataset can be handed to
worker processes), and only the rows of that item are read.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from ..transforms import rigidity_problem
from ..errors import FileFormatError
from ._pair_dataset import PairDataset
from .pair_folder import Pair

# This module parses files: whatever escapes it is a statement about a file (the CLI reports it so).
PARSES_FILES = True

KEYS = {
    "train": ("src", "tgt", None),
    "test": ("rotated_src", "rotated_tgt", "transforms"),
}
OPTIONAL = ("match_level", "rot_level")


def _h5py():
    try:
        import h5py
    except ImportError as exc:  # pragma: no cover - depends on the environment
        raise ImportError("reading MVP-RG needs h5py: pip install h5py") from exc
    return h5py


class MVPRG(PairDataset):
    """MVP-RG pairs.

    Args:
        h5_path: ``MVP_Train_RG.h5`` or ``MVP_Test_RG.h5`` (or any file with those keys).
        split: "train" (src/tgt, identity ground truth) or "test" (rotated_src/rotated_tgt/
            transforms).

    Items: ``source`` (2048, 3) / ``target`` (2048, 3) float32 in their own frames (the object
    frame for train), ``T_target_source`` (4, 4) float64 (the identity for train), and
    ``metadata`` with ``name`` ("<split>/<row 5 digits>"), ``index`` (the row), ``category``
    (int), ``match_level`` / ``rot_level`` (int, where the file has them), ``kind`` ("object"),
    ``split``.

    Raises:
        ValueError: unknown split. FileNotFoundError: no such file.
        FileFormatError: a key of the split is missing, or the rows disagree in count or shape.
    """

    def __init__(self, h5_path, split: str = "test"):
        if split not in KEYS:
            raise ValueError(f"split must be one of {', '.join(KEYS)}, got {split!r}")
        self.path = Path(h5_path)
        if not self.path.is_file():
            raise FileNotFoundError(f"{self.path}: no such file")
        self.split = split
        self._keys = KEYS[split]
        with _h5py().File(self.path, "r") as f:
            needed = [k for k in (*self._keys, "cat_labels") if k is not None]
            missing = [k for k in needed if k not in f]
            if missing:
                other = [k for name, keys in KEYS.items() if name != split for k in keys if k]
                hint = " (this looks like the other split's file)" if all(k in f for k in other) else ""
                raise FileFormatError(f"{self.path}: missing keys {', '.join(missing)} for split {split!r}; "
                                      f"found {', '.join(f.keys()) or 'none'}{hint}")
            self._optional = tuple(k for k in OPTIONAL if k in f)
            counts = {k: f[k].shape[0] for k in (*needed, *self._optional)}
            if len(set(counts.values())) != 1:
                raise FileFormatError(f"{self.path}: the keys hold different numbers of pairs: {counts}")
            for key in self._keys[:2]:
                if f[key].ndim != 3 or f[key].shape[2] != 3:
                    raise FileFormatError(f"{self.path}: {key} must be (P, N, 3), got {f[key].shape}")
            if self._keys[2] and f[self._keys[2]].shape[1:] != (4, 4):
                raise FileFormatError(f"{self.path}: {self._keys[2]} must be (P, 4, 4), got {f[self._keys[2]].shape}")
            count = counts["cat_labels"]
        self._names = [f"{split}/{k:05d}" for k in range(count)]

    def __repr__(self) -> str:
        return f"MVPRG({os.fspath(self.path)!r}, {self.split!r}, {len(self)} pairs)"

    def _load(self, k: int) -> Pair:
        src_key, tgt_key, T_key = self._keys
        with _h5py().File(self.path, "r") as f:
            source = np.ascontiguousarray(f[src_key][k], dtype=np.float32)
            target = np.ascontiguousarray(f[tgt_key][k], dtype=np.float32)
            T = np.eye(4) if T_key is None else np.asarray(f[T_key][k], dtype=np.float64)
            metadata = {"name": self._names[k], "index": k, "category": int(f["cat_labels"][k])}
            metadata.update({key: int(f[key][k]) for key in self._optional})
        problem = rigidity_problem(T)
        if problem:
            raise FileFormatError(f"{self.path}: {T_key}[{k}] is not a rigid transform: {problem}")
        metadata.update(kind="object", split=self.split)
        return Pair(source, target, T, metadata)
