"""The sequence protocol the benchmark datasets share: ``len``, ``ds[i]``, ``ds["name"]``, ``iter``.

Every item is a :class:`gcnet.data.pair_folder.Pair` (``source, target, T_target_source,
metadata``); ``metadata["name"]`` is the pair's unique name, the key :mod:`gcnet.evaluation.runner`
records results under.
"""

from __future__ import annotations

import numbers
from typing import Iterator

from .pair_folder import Pair

# This module parses files: whatever escapes it is a statement about a file (the CLI reports it so).
PARSES_FILES = True


class PairDataset:
    """Base class: subclasses set ``self._names`` (list of unique str) and define ``_load(i)``."""

    _names: list[str]

    @property
    def names(self) -> list[str]:
        """The pair names in dataset order (cheap: nothing is read)."""
        return list(self._names)

    def __len__(self) -> int:
        return len(self._names)

    def _index(self, key) -> int:
        if isinstance(key, str):
            if not hasattr(self, "_positions"):
                self._positions = {name: i for i, name in enumerate(self._names)}
            if key not in self._positions:
                raise KeyError(f"no pair named {key!r} in {self!r}")
            return self._positions[key]
        if isinstance(key, bool) or not isinstance(key, numbers.Integral):
            raise TypeError(f"{type(self).__name__} index must be an int or a pair name, got {type(key).__name__}")
        i = int(key)
        if not -len(self) <= i < len(self):
            raise IndexError(f"pair index {i} out of range for {len(self)} pairs")
        return i % len(self)

    def __getitem__(self, key) -> Pair:
        return self._load(self._index(key))

    def __iter__(self) -> Iterator[Pair]:
        for i in range(len(self)):
            yield self._load(i)

    def _load(self, i: int) -> Pair:  # pragma: no cover - abstract
        raise NotImplementedError
