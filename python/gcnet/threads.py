"""The process-wide default thread count, shared by every native kernel."""

from __future__ import annotations

from . import _native


def set_num_threads(num_threads: int | None) -> None:
    """Set how many OpenMP threads the kernels use when a call passes ``num_threads=None``.

    ``None`` or 0 restores the default: all cores.
    """
    if num_threads is None:
        num_threads = 0
    if isinstance(num_threads, bool) or not isinstance(num_threads, int) or num_threads < 0:
        raise ValueError(f"num_threads must be a non-negative integer or None, got {num_threads!r}")
    _native.set_num_threads(num_threads)


def get_num_threads() -> int:
    """The thread count a kernel uses when none is given."""
    return _native.get_num_threads()
