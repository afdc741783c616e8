"""Datasets of scan pairs and synthetic pair generators.

* :mod:`gcnet.data.pair_folder`: :class:`PairFolder`, :func:`read_pair`, :func:`write_pair`;
* :mod:`gcnet.data.overlap`: :func:`measure_overlap`;
* :mod:`gcnet.data.dataset_spec`: :func:`open_dataset` ("3dmatch:ROOT", "kitti:ROOT", a folder, ...);
* :mod:`gcnet.data.threedmatch`, :mod:`gcnet.data.kitti`, :mod:`gcnet.data.mvp`: the public
  benchmarks in their published layouts (:class:`ThreeDMatch`, :class:`KITTIOdometry`,
  :class:`MVPRG`), loaded on first use;
* :mod:`gcnet.data.synthetic` (import it by name): ray-cast indoor, LiDAR and object pairs with
  exact ground truth, ray-cast by the native core (no Open3D).
"""

from __future__ import annotations

import importlib

from .dataset_spec import open_dataset
from .overlap import measure_overlap
from .pair_folder import Pair, PairFolder, read_pair, write_pair

_LAZY = {"ThreeDMatch": "gcnet.data.threedmatch", "KITTIOdometry": "gcnet.data.kitti", "MVPRG": "gcnet.data.mvp"}

__all__ = ["Pair", "PairFolder", "measure_overlap", "open_dataset", "read_pair", "write_pair", *_LAZY]


def __getattr__(name: str):
    if name not in _LAZY:
        raise AttributeError(f"module 'gcnet.data' has no attribute {name!r}")
    value = getattr(importlib.import_module(_LAZY[name]), name)
    globals()[name] = value
    return value
