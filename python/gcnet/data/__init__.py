"""Datasets of scan pairs and synthetic pair generators.

* :mod:`gcnet.data.pair_folder`: :class:`PairFolder`, :func:`read_pair`, :func:`write_pair`;
* :mod:`gcnet.data.overlap`: :func:`measure_overlap`;
* :mod:`gcnet.data.synthetic` (import it by name): ray-cast indoor, LiDAR and object pairs with
  exact ground truth. Open3D loads only when a generator runs.
"""

from __future__ import annotations

from .overlap import measure_overlap
from .pair_folder import Pair, PairFolder, read_pair, write_pair

__all__ = ["Pair", "PairFolder", "measure_overlap", "read_pair", "write_pair"]
