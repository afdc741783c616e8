"""The training dataset: a gcnet pair dataset as a ``torch.utils.data.Dataset`` of prepared batches.

:class:`GCNetPairs` wraps any sequence of ``(source, target, T_target_source, metadata)`` items
and hands out :func:`~gcnet.model.inputs.prepare_pair` batches, with per-item random draws from
``(seed, epoch, index)`` so that worker processes agree; :func:`collate_single` is its
``collate_fn`` for ``DataLoader(batch_size=1)`` (one pair per step, the releases' batch size).
"""

from __future__ import annotations

import numbers
from typing import Sequence

import numpy as np
import torch

from .config import as_config
from .inputs import prepare_pair

__all__ = ["GCNetPairs", "collate_single"]


class GCNetPairs(torch.utils.data.Dataset):
    """Prepared GCNet batches of a pair dataset, one pair per item.

    Item ``i`` is ``prepare_pair(*dataset[i][:3], config, augment=augment, rng=Generator(seed,
    epoch, i))``: the same (seed, epoch, index) gives the same batch in any worker process.
    Call :meth:`set_epoch` before each epoch for fresh augmentations (with
    ``persistent_workers=True`` the workers keep the epoch they were started with).

    Args:
        dataset: any sequence of ``(source, target, T_target_source, metadata)`` items
            (PairFolder, ThreeDMatch, KITTIOdometry, MVPRG, a list of synthetic pairs).
        config: a GCNetConfig (or a preset name).
        augment: the release's training augmentation.
        seed: non-negative integer.
        return_metadata: items become ``(batch, metadata)`` tuples (the pair's metadata dict,
            e.g. its ``"name"``); the batch itself stays exactly the documented one.
        num_threads: OpenMP threads per item in the main process (None: the process default).
            Inside a DataLoader worker items use 1 thread, except in a worker started by
            "spawn" or "forkserver" given an explicit ``num_threads``: a forked worker (Linux's
            default start method) of a process that already ran an OpenMP kernel deadlocks in
            libgomp as soon as it starts a team of more than one thread. A forked worker is
            recognised by its dataset object not having gone through pickle.
    """

    def __init__(self, dataset, config, *, augment: bool = False, seed: int = 0, return_metadata: bool = False,
                 num_threads=None):
        if isinstance(seed, bool) or not isinstance(seed, numbers.Integral) or seed < 0:
            raise ValueError(f"seed must be a non-negative integer, got {seed!r}")
        self.dataset = dataset
        self.config = as_config(config)
        self.augment = bool(augment)
        self.seed = int(seed)
        self.return_metadata = bool(return_metadata)
        self.num_threads = num_threads
        self.epoch = 0
        self._unpickled = False  # True in a spawn/forkserver worker's copy (see __getstate__)

    def __getstate__(self):
        state = self.__dict__.copy()
        state["_unpickled"] = True
        return state

    def set_epoch(self, epoch: int) -> None:
        if isinstance(epoch, bool) or not isinstance(epoch, numbers.Integral) or epoch < 0:
            raise ValueError(f"epoch must be a non-negative integer, got {epoch!r}")
        self.epoch = int(epoch)

    def __len__(self) -> int:
        return len(self.dataset)

    def item_rng(self, index: int) -> np.random.Generator:
        """The generator of item ``index`` at the current epoch."""
        return np.random.default_rng([self.seed, self.epoch, int(index)])

    def __getitem__(self, index):
        if isinstance(index, bool) or not isinstance(index, numbers.Integral):
            raise TypeError(f"GCNetPairs index must be an int, got {type(index).__name__}")
        n = len(self)
        if not -n <= index < n:
            raise IndexError(f"pair index {index} out of range for {n} pairs")
        index = int(index) % n
        source, target, T, metadata = self.dataset[index]
        threads = self.num_threads
        if torch.utils.data.get_worker_info() is not None and (threads is None or not self._unpickled):
            threads = 1  # workers run in parallel; and a forked worker cannot start an OpenMP team
        batch = prepare_pair(source, target, self.config, T_target_source=T, augment=self.augment,
                             rng=self.item_rng(index), num_threads=threads)
        return (batch, metadata) if self.return_metadata else batch


def collate_single(items: Sequence):
    """``collate_fn`` for ``DataLoader(GCNetPairs(...), batch_size=1)``: the one item, unchanged."""
    if len(items) != 1:
        raise ValueError(f"collate_single expects batch_size=1 (one pair per batch), got {len(items)} items")
    return items[0]
