"""Argument checks shared by the public wrappers: each error names the argument at fault."""

from __future__ import annotations

import math
import numbers

import numpy as np

FLOAT_DTYPES = (np.dtype(np.float32), np.dtype(np.float64))  # what the kernels take as they are

# The largest coordinate (after re-centring) and radius the kernels' float32 working precision
# holds: squared distances, and sums of them over 2**31 points, stay far below float32's
# 3.4e38. The native core refuses the same (gcnet::kMaxCoordinate).
MAX_COORDINATE = 1e12

# The most threads a call may ask for (gcnet::kMaxThreads): more than any machine's cores,
# fewer than would exhaust the process (OpenMP aborts when it cannot create a thread).
MAX_THREADS = 1024

# What a native int64 argument holds.
INT64_MAX = 2**63 - 1


def as_array(value) -> np.ndarray:
    """``value`` as a numpy array; a torch tensor is detached and moved to the CPU first (a
    tensor that requires grad cannot be viewed by numpy), without importing torch."""
    if isinstance(value, np.ndarray):
        return value
    if hasattr(value, "detach") and hasattr(value, "cpu"):
        return value.detach().cpu().numpy()
    return np.asarray(value)


# The largest integer magnitude below which every integer is a float64 (its 53-bit significand).
EXACT_INTEGER = 2**53


def _beyond_exact(name: str, peak) -> ValueError:
    return ValueError(f"{name} holds the integer {peak}, beyond the 2**53 up to which float64 holds every integer "
                      "exactly; coordinates are converted exactly or refused (rescale them, another unit)")


def _exact_list_values(value, arr: np.ndarray, name: str) -> np.ndarray:
    """``arr``, numpy's reading of the nested list / tuple ``value``, checked exact: numpy rounds
    a Python int beyond 2**53 mixed with floats, and keeps ints beyond int64 as objects."""
    if arr.dtype == object or (arr.dtype.kind == "f" and arr.size and float(np.abs(arr).max()) >= EXACT_INTEGER):
        flat = arr.ravel().tolist() if arr.dtype == object else np.asarray(value, dtype=object).ravel().tolist()
        for item in flat:
            if isinstance(item, numbers.Integral) and not isinstance(item, (bool, np.bool_)) and abs(int(item)) > EXACT_INTEGER:
                raise _beyond_exact(name, int(item))
        if arr.dtype == object:
            if not all(isinstance(v, numbers.Real) and not isinstance(v, (bool, np.bool_)) for v in flat):
                raise TypeError(f"{name} must hold real numbers, got dtype object")
            arr = np.array(flat, dtype=np.float64).reshape(arr.shape)
    return arr


def as_real_array(value, name: str) -> np.ndarray:
    """``value`` (array, torch tensor, nested list / tuple of numbers) as a float32 or float64
    array of the same shape, converted EXACTLY: float32 / float64 as they are (native byte
    order), float16 to float32, integers of any width to float64. Refused: an integer beyond
    2**53 in magnitude (float64 cannot hold it; ValueError), and bool, complex, object, string
    and structured dtypes (TypeError); each error names ``name``. NaN / inf pass (callers check)."""
    listed = not isinstance(value, np.ndarray) and not (hasattr(value, "detach") and hasattr(value, "cpu"))
    try:
        arr = as_array(value)
    except (ValueError, OverflowError) as exc:  # a ragged list; numpy's message does not name the argument
        raise ValueError(f"{name} must be an (N, 3) array of numbers ({exc})") from None
    except TypeError as exc:  # a torch dtype numpy has not (bfloat16): named, as any other refusal
        raise TypeError(f"{name} must hold real numbers (float16/32/64 or integer), got {exc}") from None
    if listed:
        arr = _exact_list_values(value, arr, name)
    dtype = arr.dtype
    if dtype.kind == "f" and dtype.itemsize in (4, 8):
        return arr if dtype.isnative else arr.astype(dtype.newbyteorder("="))
    if dtype.kind == "f" and dtype.itemsize == 2:  # float16: every value is a float32
        return arr.astype(np.float32)
    if dtype.kind in "iu":
        if dtype.itemsize >= 8 and arr.size:  # narrower integers are all float64s
            low, high = int(arr.min()), int(arr.max())
            if max(-low, high) > EXACT_INTEGER:
                raise _beyond_exact(name, low if -low > high else high)
        return arr.astype(np.float64)
    if dtype.kind == "f":  # long double: kept only where float64 holds every value
        out = arr.astype(np.float64)
        if not np.array_equal(out, arr, equal_nan=True):
            raise ValueError(f"{name} holds {dtype} values that float64 cannot hold exactly")
        return out
    raise TypeError(f"{name} must hold real numbers (float16/32/64 or integer), got dtype {dtype}")


def as_points(value, name: str = "points") -> np.ndarray:
    """``value`` (an (N, 3) array, torch tensor or nested list of numbers) as a C-contiguous
    float32 or float64 (N, 3) array, converted exactly (:func:`as_real_array`: float16 becomes
    float32, integers float64), copying only if needed."""
    value = as_real_array(value, name)
    if value.ndim != 2 or value.shape[1] != 3:
        raise ValueError(f"{name} must have shape (N, 3), got {value.shape}")
    return np.ascontiguousarray(value)


def require_finite(array: np.ndarray, name: str, what: str = "values") -> np.ndarray:
    if not np.isfinite(array).all():
        raise ValueError(f"{name} contains NaN or infinite {what}")
    return array


def as_finite_points(value, name: str = "points") -> np.ndarray:
    """:func:`as_points` whose every coordinate is finite."""
    return require_finite(as_points(value, name), name, "coordinates")


def recentred_float32(points: np.ndarray, centre, name: str) -> np.ndarray:
    """``points - centre`` in float64, as C-contiguous float32: the kernels' working copy
    (checked by :func:`as_float32_offsets`)."""
    return as_float32_offsets(np.asarray(points, np.float64) - centre, name)


def as_float32_offsets(rel: np.ndarray, name: str) -> np.ndarray:
    """Re-centred coordinates ``rel`` as C-contiguous float32, refused (naming ``name``) when
    they reach farther than :data:`MAX_COORDINATE` from the centre: float32 cannot compute
    their squared distances."""
    reach = float(np.abs(rel).max()) if rel.size else 0.0
    if not reach <= MAX_COORDINATE:  # NaN fails too
        if not np.isfinite(rel).all():
            raise ValueError(f"{name} contains NaN or infinite coordinates")
        raise ValueError(
            f"{name}: coordinates reach {reach:.3g} from the centre of their cloud, beyond the {MAX_COORDINATE:.0e} "
            "that the kernels' float32 working precision holds; rescale them (another unit)"
        )
    return np.ascontiguousarray(rel, dtype=np.float32)


def as_normals(value, num_points: int, name: str = "normals") -> np.ndarray:
    """(N, 3) finite normals as C-contiguous float32 (the kernels' type); never re-normalised."""
    arr = as_points(value, name)
    if len(arr) != num_points:
        raise ValueError(f"{name} must have one row per point ({num_points}), got {len(arr)}")
    require_finite(arr, name)
    arr = np.ascontiguousarray(arr, dtype=np.float32)
    if not np.isfinite(arr).all():  # float64 normals beyond float32's range
        raise ValueError(f"{name} holds values beyond float32's range (unit normals expected)")
    return arr


def as_lengths(lengths, num_points: int, name: str = "lengths") -> np.ndarray | None:
    """Validate a per-cloud point count vector of a stacked batch; None means one cloud."""
    if lengths is None:
        return None
    arr = as_array(lengths)
    if arr.ndim != 1:
        raise ValueError(f"{name} must be a 1-D array of point counts, got shape {arr.shape}")
    if arr.size and not np.issubdtype(arr.dtype, np.integer) and arr.dtype != object:
        raise TypeError(f"{name} must hold integers, got dtype {arr.dtype}")
    if arr.dtype == object or arr.dtype == np.uint64:  # Python ints beyond int64, or uint64
        values = [int(v) if isinstance(v, numbers.Integral) and not isinstance(v, bool) else v for v in arr.tolist()]
        if not all(isinstance(v, int) for v in values):
            raise TypeError(f"{name} must hold integers")
        if any(v < 0 for v in values):
            raise ValueError(f"{name} must be non-negative")
        if any(v > num_points for v in values):
            raise ValueError(f"{name} must each be at most the number of points ({num_points}), got {max(values)}")
        arr = np.array(values, dtype=np.int64)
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


def positive_float(value, name: str, maximum: float | None = None) -> float:
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    value = float(value)
    if not math.isfinite(value) or value <= 0:
        raise ValueError(f"{name} must be a positive finite number, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be at most {maximum:g}, got {value:g}")
    return value


def radius(value, name: str = "radius") -> float:
    """A search radius: positive, finite and within what float32 squares (:data:`MAX_COORDINATE`)."""
    value = positive_float(value, name)
    if value > MAX_COORDINATE:
        raise ValueError(
            f"{name} must be at most {MAX_COORDINATE:.0e} (the kernels' float32 working precision), got {value:g}"
        )
    return value


def positive_int(value, name: str, maximum: int | None = INT64_MAX) -> int:
    """An integer >= 1 (and <= ``maximum``: by default what a native int64 argument holds)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    value = int(value)
    if value < 1:
        raise ValueError(f"{name} must be >= 1, got {value}")
    if maximum is not None and value > maximum:
        raise ValueError(f"{name} must be at most {maximum}, got {value}")
    return value


def non_negative_int(value, name: str) -> int:
    """An integer >= 0 (bools refused: True is no count)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__}")
    if value < 0:
        raise ValueError(f"{name} must be >= 0, got {value}")
    return int(value)


def count_limit(value, name: str, largest: int) -> int:
    """An upper bound on a count (``max_neighbors``, ``k`` of a hybrid search): an integer >= 1,
    clamped to ``largest`` (>= 1), the most any result can hold, so that an absurd bound costs
    nothing."""
    return min(positive_int(value, name, maximum=None), max(int(largest), 1))


def unit_interval(value, name: str, *, include_zero: bool = False, include_one: bool = False) -> float:
    """A real number in (0, 1), with either end admitted on request; NaN is refused."""
    if isinstance(value, bool) or not isinstance(value, numbers.Real):
        raise TypeError(f"{name} must be a real number, got {type(value).__name__}")
    value = float(value)
    low_ok = value >= 0 if include_zero else value > 0
    high_ok = value <= 1 if include_one else value < 1
    if not (low_ok and high_ok):  # NaN fails both
        interval = ("[" if include_zero else "(") + "0, 1" + ("]" if include_one else ")")
        raise ValueError(f"{name} must be in {interval}, got {value}")
    return value


# Magnitudes float32 squared distances hold comfortably, summed over thousands of dimensions.
_SAFE_MAGNITUDES = (2.0**-40, 2.0**40)


def power_of_two_scale(peak: float) -> int:
    """The exponent e such that values of largest magnitude ``peak`` times 2**e lie in [0.5, 1),
    or 0 when ``peak`` (or 0) is already within 2**-40 to 2**40 (nothing to rescale). Scaling by
    2**e is exact: it changes no bit but the exponent."""
    if peak == 0 or _SAFE_MAGNITUDES[0] <= peak <= _SAFE_MAGNITUDES[1]:
        return 0
    return -math.frexp(peak)[1]


# Seeds are whole numbers in [0, 2**63): numpy's generators refuse negatives, the native core
# takes a uint64, and one range for every door means a seed valid at one is valid at all.
MAX_SEED = 2**63 - 1


def seed(value, name: str = "seed") -> int:
    """A seed: an integer in [0, 2**63) (a float would be truncated silently, so it is refused)."""
    if isinstance(value, bool) or not isinstance(value, numbers.Integral):
        raise TypeError(f"{name} must be an integer, got {type(value).__name__} {value!r}")
    if not 0 <= value <= MAX_SEED:
        raise ValueError(f"{name} must be in [0, 2**63 - 1], got {value}")
    return int(value)


def derived_seed(base: int, offset: int) -> int:
    """The seed ``offset`` draws on from ``base``, kept inside [0, 2**63) (wrapping around)."""
    return (int(base) + int(offset)) % (MAX_SEED + 1)


def thread_count(num_threads) -> int:
    """0 tells the native core to use the process-wide default."""
    if num_threads is None:
        return 0
    return positive_int(num_threads, "num_threads", maximum=MAX_THREADS)
