"""The process-wide default thread count, shared by every native kernel."""

from __future__ import annotations

import numbers

from . import _native
from ._validation import MAX_THREADS


def set_num_threads(num_threads: int | None) -> None:
    """Set how many OpenMP threads the kernels use when a call passes ``num_threads=None``.

    ``None`` or 0 restores the default: all cores. At most ``MAX_THREADS`` (1024, the native
    core's limit); anything else is refused with a ValueError naming ``num_threads``, before it
    reaches the native core.
    """
    if num_threads is None:
        num_threads = 0
    if isinstance(num_threads, bool) or not isinstance(num_threads, numbers.Integral):
        raise ValueError(f"num_threads must be an integer in [0, {MAX_THREADS}] (0 = all cores) or None, "
                         f"got {num_threads!r}")
    num_threads = int(num_threads)
    if not 0 <= num_threads <= MAX_THREADS:
        raise ValueError(f"num_threads must be in [0, {MAX_THREADS}] (0 = all cores) or None, got {num_threads}")
    _native.set_num_threads(num_threads)


def get_num_threads() -> int:
    """The thread count a kernel uses when none is given."""
    return _native.get_num_threads()
