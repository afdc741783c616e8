"""Argument checks shared by the public wrappers: each error names the argument at fault."""

from __future__ import annotations

import math
import numbers

import numpy as np

FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))


def as_points(value, name: str = "points") -> np.ndarray:
    """Return ``value`` as a C-contiguous float32/float64 (N, 3) array, copying only if needed."""
    if not isinstance(value, np.ndarray):
        if hasattr(value, "detach") and hasattr(value, "cpu"):  # a torch tensor, without importing torch
            value = value.detach().cpu().numpy()
        else:
            value = np.asarray(value)
    if value.dtype not in FLOAT_DTYPES:
        raise TypeError(f"{name} must be a float32 or float64 array, got dtype {value.dtype}")
    if value.ndim != 2 or value.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {value.shape}")
    return np.ascontiguousarray(value)


def as_normals(value, num_points: int, name: str = "normals") -> np.ndarray:
    """(N, 3) finite normals as C-contiguous float32 (the kernels' type); never re-normalised."""
    arr = as_points(value, name)
    if len(arr) != num_points:
        raise ValueError(f"{name} must have one row per point ({num_points}), got {len(arr)}")
    if not np.isfinite(arr).all():
        raise ValueError(f"{name} contains NaN or infinite values")
    return np.ascontiguousarray(arr, dtype=np.float32)


def as_lengths(lengths, num_points: int, name: str = "lengths") -> np.ndarray | None:
    """Validate a per-cloud point count vector of a stacked batch; None means one cloud."""
    if lengths is None:
        return None
    arr = np.asarray(lengths)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of point counts, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer):
        raise TypeError(f"{name} must hold integers, got dtype {arr.dtype}")
    arr = np.ascontiguousarray(arr, dtype=np.int64)
    if (arr < 0).any():
        raise ValueError(f"{name} must be non-negative")
    if (arr > num_points).any():
        raise ValueError(f"{name} must each be at most the number of points ({num_points}), got {int(arr.max())}")
    # Summed as Python integers: an int64 sum can wrap around to the right total (2**62 * 4 + N).
    total = sum(arr.tolist())
    if total != num_points:
        raise ValueError(f"{name} must sum to the number of points ({num_points}), but sums to {total}")
    return arr


def positive_float(value, name: str) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    return value


def positive_int(value, name: str) -> int:
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")
    return int(value)


def thread_count(num_threads) -> int:
    """0 tells the native core to use the process-wide default."""
    if num_threads is None:
        return 0
    return positive_int(num_threads, "num_threads")
