"""3DMatch / 3DLoMatch in the layout distributed for KPConv-style methods (the layout their releases share).

Layout under ``root``::

    train/<scene>/cloud_bin_<k>.pth      fragments of the train and val scenes
    test/<scene>/cloud_bin_<k>.pth       fragments of the 8 test scenes
    3DMatch.pkl, 3DLoMatch.pkl           test pair lists (also looked for in metadata/,
    train_info.pkl, val_info.pkl         configs/ and configs/indoor/, where Predator keeps them)
    benchmarks/<benchmark>/<scene>/gt.log, gt.info    official ground truth of the test pairs

Fragments are (N, 3) point arrays in metres, each in its own frame, read with
:func:`gcnet.io.read_points` (pickles admitted only for numpy arrays). A pair list's ``src``
and ``tgt`` paths are relative to ``root`` (``test/7-scenes-redkitchen/cloud_bin_1.pth``) or to
the split folder; ``rot``/``trans`` map src into the tgt frame, so ``T_target_source`` is
``[rot | trans]`` with source = src and target = tgt.

The benchmark ground truth pairs fragments (i, j) with ``T_i_j`` (``p_i = T p_j``) and a 6x6
information matrix for the RMSE-based registration recall. A pair list entry is matched to its
gt.log entry by scene and fragment numbers, in either orientation: ``metadata["gt_log_inverse"]``
is False when source = fragment j and target = fragment i (the gt.log direction, what the
published pair lists hold), True when the entry is the reverse pair (then ``T_target_source`` is
``T_i_j^-1`` and the information matrix applies to the inverse of the estimate).
"""

from __future__ import annotations

import logging
import re
from pathlib import Path

import numpy as np

from .. import io
from ._pair_dataset import PairDataset
from ._pair_list import read_pair_list
from .pair_folder import Pair

# This module parses files: whatever escapes it is a statement about a file (the CLI reports it so).
PARSES_FILES = True

logger = logging.getLogger(__name__)

BENCHMARKS = ("3DMatch", "3DLoMatch")
SPLITS = ("train", "val", "test")
_LIST_NAMES = {"train": "train_info.pkl", "val": "val_info.pkl"}
_LIST_FOLDERS = (".", "metadata", "configs", "configs/indoor")
_FRAGMENT = re.compile(r"cloud_bin_(\d+)$")


def _fragment_number(path: Path) -> int | None:
    match = _FRAGMENT.search(path.stem)
    return int(match.group(1)) if match else None


class ThreeDMatch(PairDataset):
    """3DMatch / 3DLoMatch fragment pairs with their ground truth.

    Args:
        root: the data root (layout in the module docstring).
        split: "train", "val" (pair lists train_info.pkl / val_info.pkl) or "test" (the
            benchmark: ``<benchmark>.pkl``).
        benchmark: "3DMatch" or "3DLoMatch"; chooses the test pair list and ground truth.
        gt_root: folder holding ``<benchmark>/<scene>/gt.log`` and ``gt.info`` (laid out like
            ``shared/data/3dmatch-benchmark-gt``); default ``root/benchmarks``.
        pair_list: path of the pair list, overriding the search in root.

    Attributes:
        projected_pairs: indices of the pairs whose published rotation is orthonormal only to its
            printed precision (beyond 1e-3, within 1e-2) and was replaced by the nearest rotation
            (a warning at opening says how many; the official 3DMatch list has 146 entries with
            |det R - 1| > 1e-3).

    Items are :class:`~gcnet.data.pair_folder.Pair` tuples: ``source`` (N, 3) and ``target``
    (M, 3) float arrays (dtype as stored, float64 for the published fragments) in their own
    frames, ``T_target_source`` (4, 4) float64, and ``metadata`` with ``name``
    ("<scene>/<src k>-<tgt k>"), ``scene``, ``split``, ``benchmark``, ``kind`` ("indoor-rgbd"),
    ``source_path``, ``target_path``, ``overlap`` and, for test pairs found in gt.log, ``i``,
    ``j``, ``n`` (fragments in the scene), ``gt_log_inverse`` and ``info`` ((6, 6) float64,
    when gt.info is present).

    Raises:
        ValueError: unknown split or benchmark.
        FileNotFoundError: no pair list, or a fragment it names is missing (checked at opening).
        FileFormatError / UnsafeFileError: a malformed or unsafe pair list or ground truth file.
    """

    def __init__(self, root, split: str = "test", benchmark: str = "3DMatch", *, gt_root=None, pair_list=None):
        if split not in SPLITS:
            raise ValueError(f"split must be one of {', '.join(SPLITS)}, got {split!r}")
        if benchmark not in BENCHMARKS:
            raise ValueError(f"benchmark must be one of {', '.join(BENCHMARKS)}, got {benchmark!r}")
        self.root = Path(root)
        if not self.root.is_dir():
            raise FileNotFoundError(f"3DMatch root {self.root} is not a folder")
        self.split, self.benchmark = split, benchmark
        self.pair_list_path = Path(pair_list) if pair_list is not None else self._find_pair_list()
        entries = read_pair_list(self.pair_list_path)
        self._T = entries.T_tgt_src
        self.projected_pairs = entries.projected
        self._overlap = entries.overlap
        self._src = [self._resolve(p) for p in entries.src]
        self._tgt = [self._resolve(p) for p in entries.tgt]
        missing = [p for p in (*self._src, *self._tgt) if not p.is_file()]
        if missing:
            raise FileNotFoundError(
                f"{self.pair_list_path} names {len(set(missing))} fragment files that do not exist under "
                f"{self.root}, e.g. {missing[0]}"
            )
        gt_folder = Path(gt_root) if gt_root is not None else self.root / "benchmarks"
        self.gt_folder = gt_folder / benchmark
        self._gt = self._match_ground_truth() if split == "test" else [{} for _ in self._src]
        self._names = self._pair_names()

    def __repr__(self) -> str:
        return f"ThreeDMatch({str(self.root)!r}, {self.split!r}, {self.benchmark!r}, {len(self)} pairs)"

    # ----------------------------------------------------------------------------- opening

    def _find_pair_list(self) -> Path:
        name = _LIST_NAMES.get(self.split, f"{self.benchmark}.pkl")
        candidates = [self.root / folder / name for folder in _LIST_FOLDERS]
        for path in candidates:
            if path.is_file():
                return path
        raise FileNotFoundError(f"no {name} for split {self.split!r}; looked in " + ", ".join(str(p.parent) for p in candidates))

    def _resolve(self, relative: str) -> Path:
        folder = "test" if self.split == "test" else "train"
        for path in (self.root / relative, self.root / folder / relative):
            if path.is_file():
                return path
        return self.root / relative  # reported as missing by the caller

    def _scene_ground_truth(self, scene: str, cache: dict):
        if scene not in cache:
            log_path, info_path = self.gt_folder / scene / "gt.log", self.gt_folder / scene / "gt.info"
            log = {(e.i, e.j): e for e in io.read_gt_log(log_path)} if log_path.is_file() else None
            info = {(e.i, e.j): e.info for e in io.read_gt_info(info_path)} if info_path.is_file() else {}
            if log is None:
                logger.warning("no ground truth %s: pairs of scene %s carry no gt.log/gt.info", log_path, scene)
            cache[scene] = (log, info)
        return cache[scene]

    def _match_ground_truth(self) -> list[dict]:
        cache: dict = {}
        found = []
        for src, tgt in zip(self._src, self._tgt):
            extra: dict = {}
            log, info = self._scene_ground_truth(src.parent.name, cache)
            ks, kt = _fragment_number(src), _fragment_number(tgt)
            if log is not None and ks is not None and kt is not None:
                for (i, j), inverse in (((kt, ks), False), ((ks, kt), True)):
                    if (i, j) in log:
                        extra = {"i": i, "j": j, "n": log[(i, j)].n, "gt_log_inverse": inverse}
                        if (i, j) in info:
                            extra["info"] = info[(i, j)]
                        break
            found.append(extra)
        return found

    def _pair_names(self) -> list[str]:
        names, seen = [], {}
        for src, tgt in zip(self._src, self._tgt):
            ks, kt = _fragment_number(src), _fragment_number(tgt)
            numbered = ks is not None and kt is not None
            name = f"{src.parent.name}/{ks}-{kt}" if numbered else f"{src.parent.name}/{src.stem}-{tgt.stem}"
            seen[name] = seen.get(name, 0) + 1
            names.append(name if seen[name] == 1 else f"{name}#{seen[name]}")
        return names

    # ----------------------------------------------------------------------------- access

    def _load(self, k: int) -> Pair:
        metadata = {
            "name": self._names[k],
            "scene": self._src[k].parent.name,
            "split": self.split,
            "benchmark": self.benchmark if self.split == "test" else "3DMatch",
            "kind": "indoor-rgbd",
            "source_path": str(self._src[k]),
            "target_path": str(self._tgt[k]),
            "overlap": self._overlap[k],
            **{key: (value.copy() if isinstance(value, np.ndarray) else value) for key, value in self._gt[k].items()},
        }
        return Pair(io.read_points(self._src[k]), io.read_points(self._tgt[k]), self._T[k].copy(), metadata)
