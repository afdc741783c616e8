"""Datasets named by one string, as ``gcnet eval --data`` and ``gcnet train --data`` take them.

The dataset modules load only when their kind is asked for (MVP's reader needs h5py).
"""

from __future__ import annotations

# This module parses files: whatever escapes it is a statement about a file (the CLI reports it so).
PARSES_FILES = True

# spec prefix -> what it opens; a spec without a known prefix is a PairFolder path.
SPEC_PREFIXES = ("3dmatch", "3dlomatch", "kitti", "mvp", "pairs")


def open_dataset(spec: str, split: str | None = None, gt_root=None):
    """The dataset named by ``spec``: "3dmatch:ROOT" / "3dlomatch:ROOT" (:class:`ThreeDMatch`),
    "kitti:ROOT" (:class:`KITTIOdometry`), "mvp:FILE" (:class:`MVPRG`), "pairs:DIR" or a plain
    folder (:class:`PairFolder`; ``split`` and ``gt_root`` do not apply). The prefix is
    case-insensitive. ``split`` defaults to "test"; ``gt_root`` is ThreeDMatch's ground-truth
    folder (default: ROOT/benchmarks)."""
    prefix, sep, path = spec.partition(":")
    if not sep or prefix.lower() not in SPEC_PREFIXES:
        prefix, path = "pairs", spec
    prefix = prefix.lower()
    split = split or "test"
    if prefix in ("3dmatch", "3dlomatch"):
        from .threedmatch import ThreeDMatch

        return ThreeDMatch(path, split, "3DMatch" if prefix == "3dmatch" else "3DLoMatch", gt_root=gt_root)
    if prefix == "kitti":
        from .kitti import KITTIOdometry

        return KITTIOdometry(path, split)
    if prefix == "mvp":
        from .mvp import MVPRG

        return MVPRG(path, split)
    from .pair_folder import PairFolder

    return PairFolder(path)
