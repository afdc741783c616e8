"""Scan pairs stored one per folder (the layout of ``shared/data/pairs``).

Each pair folder holds:

* ``source.EXT``, ``target.EXT``: (N, 3) points, in the source and target frames, in any format
  :func:`gcnet.io.read_points` reads (``.npy``, ``.ply``, ``.pcd``, ``.xyz``, ``.csv``, ...; one
  file per cloud); :func:`write_pair` writes float32 ``.npy``;
* ``T_target_source.txt``: the 4x4 ground truth, ``p_target = R @ p_source + t`` (read and
  written by :func:`gcnet.io.read_pose` / :func:`gcnet.io.write_pose`, exact round trip);
* ``meta.json`` (optional): a JSON object (kind, point counts, overlap, ...).
"""

from __future__ import annotations

import json
import numbers
from pathlib import Path
from typing import Iterator, NamedTuple

import numpy as np

from .._atomic import write_text
from .._validation import as_points
from ..io import READABLE_EXTENSIONS, read_points, read_pose, write_points, write_pose
from ..transforms import as_transform

# This module parses files: whatever escapes it is a statement about a file (the CLI reports it so).
PARSES_FILES = True

POSE_FILE, META_FILE = "T_target_source.txt", "meta.json"
PAIR_FILES = ("source.npy", "target.npy", POSE_FILE, META_FILE)  # what write_pair writes


class Pair(NamedTuple):
    """One scan pair; unpacks as ``source, target, T_target_source, metadata``."""

    source: np.ndarray  # (N, 3) float32 (.npy as written) or as the file stores it, source frame
    target: np.ndarray  # (M, 3), target frame
    T_target_source: np.ndarray  # (4, 4) float64
    metadata: dict  # meta.json (if any) plus "name" (the folder name)


class PairFolder:
    """A read-only dataset over ``root/<name>/{source.EXT, target.EXT, T_target_source.txt[, meta.json]}``.

    Pairs are the non-hidden sub-folders of ``root`` in sorted name order. Every folder is
    checked for its files when the dataset is opened; the files themselves are read (and
    validated) on access.

    ``len(ds)``, ``ds[i]`` (negative indices allowed), ``ds["name"]`` and ``iter(ds)`` yield
    :class:`Pair` tuples.

    Raises:
        FileNotFoundError: ``root`` does not exist, holds no pair folders, or a pair folder
            lacks a cloud or the pose (the message names the folder and the files).
        ValueError: a pair folder holds two files for one cloud (source.npy and source.ply).
        NotADirectoryError: ``root`` is not a folder.
    """

    def __init__(self, root):
        self.root = Path(root)
        if not self.root.exists():
            raise FileNotFoundError(f"PairFolder root {self.root} does not exist")
        if not self.root.is_dir():
            raise NotADirectoryError(f"PairFolder root {self.root} is not a folder")
        folders = sorted(p for p in self.root.iterdir() if p.is_dir() and not p.name.startswith("."))
        if not folders:
            raise FileNotFoundError(f"PairFolder root {self.root} holds no pair folders")
        for folder in folders:
            missing = [f"{stem}.npy (or {stem} in another point format)" for stem in ("source", "target")
                       if _cloud_file(folder, stem) is None]
            missing += [POSE_FILE] if not (folder / POSE_FILE).is_file() else []
            if missing:
                raise FileNotFoundError(f"pair folder {folder} is missing {', '.join(missing)}")
        self.folders: list[Path] = folders
        self._index = {p.name: i for i, p in enumerate(folders)}

    @property
    def names(self) -> list[str]:
        return [p.name for p in self.folders]

    def __len__(self) -> int:
        return len(self.folders)

    def __getitem__(self, key) -> Pair:
        if isinstance(key, str):
            if key not in self._index:
                raise KeyError(f"no pair named {key!r} under {self.root}")
            return read_pair(self.folders[self._index[key]])
        if isinstance(key, bool) or not isinstance(key, numbers.Integral):
            raise TypeError(f"PairFolder index must be an int or a pair name, got {type(key).__name__}")
        i = int(key)
        if not -len(self) <= i < len(self):
            raise IndexError(f"pair index {i} out of range for {len(self)} pairs")
        return read_pair(self.folders[i])

    def __iter__(self) -> Iterator[Pair]:
        for folder in self.folders:
            yield read_pair(folder)

    def __repr__(self) -> str:
        return f"PairFolder({str(self.root)!r}, {len(self)} pairs)"


def read_pair(folder) -> Pair:
    """Read and validate one pair folder; errors name the file at fault."""
    folder = Path(folder)
    clouds = []
    for stem in ("source", "target"):
        path = _cloud_file(folder, stem)
        if path is None:
            raise FileNotFoundError(f"pair folder {folder} has no {stem} cloud ({stem}.npy, {stem}.ply, ...)")
        clouds.append(_read_points(path))
    source, target = clouds
    T = read_pose(folder / POSE_FILE)
    meta_path = folder / META_FILE
    if not meta_path.exists():
        return Pair(source, target, T, {"name": folder.name})
    try:
        metadata = json.loads(meta_path.read_text())
    except json.JSONDecodeError as exc:
        raise ValueError(f"{meta_path}: not valid JSON ({exc})") from exc
    if not isinstance(metadata, dict):
        raise ValueError(f"{meta_path}: must hold a JSON object, got {type(metadata).__name__}")
    metadata["name"] = folder.name
    return Pair(source, target, T, metadata)


def write_pair(folder, source, target, T_target_source, meta: dict | None = None) -> Path:
    """Write one pair in the PairFolder layout, creating ``folder`` (and parents) if needed.

    Existing files of the same names are overwritten.

    Args:
        folder: the pair folder to write.
        source, target: (N, 3) / (M, 3) float32/float64 points, stored as float32.
        T_target_source: 4x4 rigid transform mapping source into target.
        meta: JSON-serialisable dict (numpy scalars and arrays are converted).

    Returns:
        The folder as a Path.
    """
    src = _finite_points(source, "source")
    tgt = _finite_points(target, "target")
    T = as_transform(T_target_source, "T_target_source")
    meta = {} if meta is None else meta
    if not isinstance(meta, dict):
        raise TypeError(f"meta must be a dict, got {type(meta).__name__}")
    text = json.dumps(meta, indent=1, default=_json_default)
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_points(folder / "source.npy", src.astype(np.float32, copy=False))  # each file atomically
    write_points(folder / "target.npy", tgt.astype(np.float32, copy=False))
    write_pose(folder / "T_target_source.txt", T)
    write_text(folder / "meta.json", text + "\n")
    return folder


def _cloud_file(folder: Path, stem: str) -> Path | None:
    """``folder/stem.EXT`` for the one readable point extension present (None: none is)."""
    found = [folder / f"{stem}{ext}" for ext in READABLE_EXTENSIONS if (folder / f"{stem}{ext}").is_file()]
    if len(found) > 1:
        raise ValueError(f"pair folder {folder} holds {', '.join(p.name for p in found)}: keep one file per cloud")
    return found[0] if found else None


def _read_points(path: Path) -> np.ndarray:
    if path.suffix == ".npy":  # numpy's reader; the values then follow the points rule (as_points)
        try:
            points = np.load(path, allow_pickle=False)
        except ValueError as exc:  # a pickled or corrupt file
            raise ValueError(f"{path}: not a plain .npy array ({exc})") from exc
    else:
        points = read_points(path)  # gcnet.io's strict readers; their errors name the file
    try:
        return _finite_points(points, path.name)
    except (TypeError, ValueError) as exc:
        raise type(exc)(f"{path}: {exc}") from exc


def _finite_points(points, name: str) -> np.ndarray:
    pts = as_points(points, name)
    if not np.isfinite(pts).all():
        raise ValueError(f"{name} contains NaN or infinite coordinates")
    return pts


def _json_default(value):
    if isinstance(value, np.generic):
        return value.item()
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, Path):
        return str(value)
    raise TypeError(f"meta value of type {type(value).__name__} is not JSON-serialisable")
