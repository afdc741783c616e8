"""Bad input raises ValueError/TypeError naming the argument; odd but valid input works."""

from __future__ import annotations

import re

import numpy as np
import pytest

import oracles
from gcnet import geometry

GOOD = np.random.default_rng(0).uniform(-1, 1, (20, 3))

# (name, call with the points argument under test, the argument's name in messages)
POINT_ARGS = [
    ("grid_subsample", lambda p: geometry.grid_subsample(p, 0.1), "points"),
    ("radius_neighbors/queries", lambda p: geometry.radius_neighbors(p, GOOD, 0.5), "queries"),
    ("radius_neighbors/supports", lambda p: geometry.radius_neighbors(GOOD, p, 0.5), "supports"),
    ("knn/queries", lambda p: geometry.knn(p, GOOD, 2), "queries"),
    ("knn/supports", lambda p: geometry.knn(GOOD, p, 2), "supports"),
    ("estimate_normals", lambda p: geometry.estimate_normals(p, k=5), "points"),
    ("kpconv_pyramid", lambda p: geometry.kpconv_pyramid(p, None, 0.1, 2, 2.5), "points"),
]
POINT_IDS = [name for name, _, _ in POINT_ARGS]


def raises_naming(exc, name):
    return pytest.raises(exc, match=rf"\b{re.escape(name)}\b")


def with_bad(value, row=3, col=1):
    p = GOOD.copy()
    p[row, col] = value
    return p


@pytest.mark.parametrize("call, name", [(c, n) for _, c, n in POINT_ARGS], ids=POINT_IDS)
@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf], ids=["nan", "inf", "-inf"])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_non_finite_coordinates(call, name, bad, dtype):
    with raises_naming(ValueError, name):
        call(with_bad(bad).astype(dtype))


@pytest.mark.parametrize("call, name", [(c, n) for _, c, n in POINT_ARGS], ids=POINT_IDS)
def test_non_finite_in_last_row_and_first_row(call, name):
    for row in (0, len(GOOD) - 1):
        with raises_naming(ValueError, name):
            call(with_bad(np.nan, row=row, col=2))


@pytest.mark.parametrize("call, name", [(c, n) for _, c, n in POINT_ARGS], ids=POINT_IDS)
@pytest.mark.parametrize("shape", [(20, 2), (20, 4), (60,), (3,), (2, 10, 3), ()])
def test_wrong_shape(call, name, shape):
    with raises_naming(ValueError, name):
        call(np.zeros(shape))


@pytest.mark.parametrize("call, name", [(c, n) for _, c, n in POINT_ARGS], ids=POINT_IDS)
@pytest.mark.parametrize("dtype", [np.complex128, np.bool_, object, "U8", [("x", "f8"), ("y", "f8"), ("z", "f8")]],
                         ids=["complex", "bool", "object", "str", "structured"])
def test_wrong_dtype(call, name, dtype):
    with raises_naming(TypeError, name):
        call(GOOD.astype(dtype) if not isinstance(dtype, list) else np.zeros((20, 3), dtype))


def same(a, b) -> bool:
    """Bit-equal results: arrays (dtype and values, NaN equal to NaN), tuples / lists / dicts of
    them, and result objects field by field."""
    if isinstance(a, np.ndarray) or isinstance(b, np.ndarray):
        a, b = np.asarray(a), np.asarray(b)
        return a.dtype == b.dtype and a.shape == b.shape and np.array_equal(a, b, equal_nan=a.dtype.kind == "f")
    if isinstance(a, (tuple, list)):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    if hasattr(a, "__dict__") or hasattr(a, "_fields"):
        fields = a._asdict() if hasattr(a, "_asdict") else vars(a)
        other = b._asdict() if hasattr(b, "_asdict") else vars(b)
        return same(fields, other)
    return a == b


# Integer-valued points (quarter units: the kernels' radii still find neighbours).
QUARTERS = np.round(GOOD * 4)


@pytest.mark.parametrize("call, name", [(c, n) for _, c, n in POINT_ARGS], ids=POINT_IDS)
@pytest.mark.parametrize("dtype", [np.int8, np.int32, np.int64, np.uint16, "list"])
def test_integers_and_lists_are_converted_exactly(call, name, dtype):
    """An integer array (any width) or a nested list is its values as float64: the oracle is
    the call on the float64 array of the same values, bit for bit."""
    points = QUARTERS - QUARTERS.min() if dtype == np.uint16 else QUARTERS
    given = points.tolist() if dtype == "list" else points.astype(dtype)
    assert same(call(given), call(points.astype(np.float64)))


@pytest.mark.parametrize("call, name", [(c, n) for _, c, n in POINT_ARGS], ids=POINT_IDS)
def test_float16_is_converted_exactly_to_float32(call, name):
    half = GOOD.astype(np.float16)
    assert same(call(half), call(half.astype(np.float32)))


@pytest.mark.parametrize("call, name", [(c, n) for _, c, n in POINT_ARGS], ids=POINT_IDS)
def test_integers_float64_cannot_hold_are_refused(call, name):
    huge = QUARTERS.astype(np.int64)
    huge[5, 1] = -(2**53) - 1
    with raises_naming(ValueError, name):
        call(huge)
    listed = GOOD.tolist()
    listed[2][0] = 2**53 + 1  # among floats, numpy would round it to 2**53 without a word
    with raises_naming(ValueError, name):
        call(listed)



def test_torch_tensors_follow_the_same_rule():
    torch = pytest.importorskip("torch")
    from gcnet._validation import as_points

    grid = np.round(GOOD * 4)
    assert same(as_points(torch.from_numpy(grid.astype(np.int32))), grid)
    half = GOOD.astype(np.float16)
    assert same(as_points(torch.from_numpy(half)), half.astype(np.float32))
    for tensor in (torch.zeros(4, 3, dtype=torch.bool), torch.zeros(4, 3, dtype=torch.bfloat16)):
        with raises_naming(TypeError, "points"):
            as_points(tensor)


def test_the_exact_integer_bound_is_2_to_the_53():
    from gcnet._validation import as_points

    edge = np.array([[2**53, -(2**53), 0]], np.int64)  # the largest magnitude below which float64 holds every integer
    assert same(as_points(edge), np.array([[2.0**53, -(2.0**53), 0.0]]))
    assert same(as_points(edge.astype(np.uint64)[:, :1].repeat(3, axis=1)), np.full((1, 3), 2.0**53))
    for beyond in (edge + [[1, 0, 0]], edge - [[0, 1, 0]]):
        with raises_naming(ValueError, "points"):
            as_points(beyond)
    with raises_naming(ValueError, "points"):
        as_points(np.array([[2**64 - 1, 0, 0]], np.uint64))


# --------------------------------------------------------------------------------------------
# scalars


BAD_POSITIVE = [0.0, -1.0, float("nan"), float("inf"), -0.0]


@pytest.mark.parametrize("value", BAD_POSITIVE)
def test_voxel_size(value):
    with raises_naming(ValueError, "voxel_size"):
        geometry.grid_subsample(GOOD, value)


@pytest.mark.parametrize("value", ["0.1", None, [0.1], True])
def test_voxel_size_wrong_type(value):
    with pytest.raises((TypeError, ValueError), match="voxel_size"):
        geometry.grid_subsample(GOOD, value)


@pytest.mark.parametrize("value", BAD_POSITIVE)
def test_radius(value):
    with raises_naming(ValueError, "radius"):
        geometry.radius_neighbors(GOOD, GOOD, value)
    with raises_naming(ValueError, "radius"):
        geometry.estimate_normals(GOOD, k=5, radius=value)


@pytest.mark.parametrize("value", BAD_POSITIVE)
@pytest.mark.parametrize("arg", ["first_voxel", "conv_radius"])
def test_pyramid_scalars(arg, value):
    kwargs = {"first_voxel": 0.1, "conv_radius": 2.5, arg: value}
    with raises_naming(ValueError, arg):
        geometry.kpconv_pyramid(GOOD, None, num_levels=2, **kwargs)


@pytest.mark.parametrize("value", [0, -1])
def test_counts_must_be_positive(value):
    with raises_naming(ValueError, "k"):
        geometry.knn(GOOD, GOOD, value)
    with raises_naming(ValueError, "k"):
        geometry.estimate_normals(GOOD, k=value)
    with raises_naming(ValueError, "max_neighbors"):
        geometry.radius_neighbors(GOOD, GOOD, 0.5, max_neighbors=value)
    with raises_naming(ValueError, "num_levels"):
        geometry.kpconv_pyramid(GOOD, None, 0.1, value, 2.5)
    with raises_naming(ValueError, "upsample_neighbors"):
        geometry.kpconv_pyramid(GOOD, None, 0.1, 2, 2.5, upsample_neighbors=value)


@pytest.mark.parametrize("value", [2.0, "3", None])
def test_k_wrong_type(value):
    with pytest.raises((TypeError, ValueError), match=r"\bk\b"):
        geometry.knn(GOOD, GOOD, value)


def test_k_larger_than_supports():
    with raises_naming(ValueError, "k"):
        geometry.knn(GOOD, GOOD, len(GOOD) + 1)
    # per cloud of a batch
    with raises_naming(ValueError, "k"):
        geometry.knn(GOOD, GOOD, 6, [10, 10], [15, 5])
    with raises_naming(ValueError, "k"):
        geometry.knn(GOOD[:1], GOOD[:0], 1)


@pytest.mark.parametrize("value", [0, -3, 1.5])
def test_num_threads_per_call(value):
    calls = [
        lambda: geometry.grid_subsample(GOOD, 0.1, num_threads=value),
        lambda: geometry.radius_neighbors(GOOD, GOOD, 0.5, num_threads=value),
        lambda: geometry.knn(GOOD, GOOD, 2, num_threads=value),
        lambda: geometry.estimate_normals(GOOD, num_threads=value),
        lambda: geometry.kpconv_pyramid(GOOD, None, 0.1, 2, 2.5, num_threads=value),
    ]
    for call in calls:
        with pytest.raises((ValueError, TypeError), match="num_threads"):
            call()


# --------------------------------------------------------------------------------------------
# lengths

BAD_LENGTHS = [
    ("wrong sum", [10, 9]),
    ("too many", [10, 11]),
    ("negative", [25, -5]),
    ("2-D", [[10, 10]]),
    ("empty for N > 0", []),
]


@pytest.mark.parametrize("lengths", [v for _, v in BAD_LENGTHS], ids=[k for k, _ in BAD_LENGTHS])
def test_bad_lengths(lengths):
    with raises_naming(ValueError, "lengths"):
        geometry.grid_subsample(GOOD, 0.1, lengths=lengths)
    with raises_naming(ValueError, "lengths"):
        geometry.estimate_normals(GOOD, lengths=lengths)
    with raises_naming(ValueError, "lengths"):
        geometry.kpconv_pyramid(GOOD, lengths, 0.1, 2, 2.5)
    with raises_naming(ValueError, "query_lengths"):
        geometry.radius_neighbors(GOOD, GOOD, 0.5, None, lengths, [20])
    with raises_naming(ValueError, "support_lengths"):
        geometry.knn(GOOD, GOOD, 1, [20], lengths)


def test_lengths_must_be_integers():
    with raises_naming(TypeError, "lengths"):
        geometry.grid_subsample(GOOD, 0.1, lengths=[10.0, 10.0])
    with raises_naming(TypeError, "query_lengths"):
        geometry.radius_neighbors(GOOD, GOOD, 0.5, None, [10.0, 10.0], [10, 10])


def test_query_lengths_without_support_lengths():
    with pytest.raises(ValueError, match="support_lengths"):
        geometry.radius_neighbors(GOOD, GOOD, 0.5, query_lengths=[20])
    with pytest.raises(ValueError, match="query_lengths"):
        geometry.knn(GOOD, GOOD, 2, support_lengths=[20])


def test_mismatched_batch_counts():
    with pytest.raises(ValueError, match="query_lengths"):
        geometry.radius_neighbors(GOOD, GOOD, 0.5, None, [10, 10], [5, 5, 10])
    with pytest.raises(ValueError, match="support_lengths"):
        geometry.knn(GOOD, GOOD, 1, [20], [10, 10])


def test_neighbor_limits():
    for limits in ([10], [10, 10, 10], []):
        with raises_naming(ValueError, "neighbor_limits"):
            geometry.kpconv_pyramid(GOOD, None, 0.1, 2, 2.5, limits)
    with raises_naming(ValueError, "neighbor_limits"):
        geometry.kpconv_pyramid(GOOD, None, 0.1, 2, 2.5, [10, -1])
    with pytest.raises((TypeError, ValueError), match="neighbor_limits"):
        geometry.kpconv_pyramid(GOOD, None, 0.1, 2, 2.5, [10, 2.5])


# --------------------------------------------------------------------------------------------
# features and orient_towards


def test_bad_features():
    with raises_naming(ValueError, "features"):
        geometry.grid_subsample(GOOD, 0.1, features=np.zeros(19))
    with raises_naming(ValueError, "features"):
        geometry.grid_subsample(GOOD, 0.1, features=np.zeros((20, 2, 2)))
    with raises_naming(ValueError, "features"):
        geometry.grid_subsample(GOOD, 0.1, features=np.full(20, np.nan))
    with raises_naming(TypeError, "features"):
        geometry.grid_subsample(GOOD, 0.1, features=np.zeros(20, dtype=np.int64))


@pytest.mark.parametrize(
    "view",
    [[0.0, 0.0], [0.0, 0.0, 0.0, 1.0], [np.nan, 0.0, 0.0], [0.0, np.inf, 0.0], [[0.0], [1.0]], "origin", [1j, 0, 0]],
    ids=["2-vector", "4-vector", "nan", "inf", "2x1", "string", "complex"],
)
def test_bad_orient_towards(view):
    with pytest.raises((ValueError, TypeError), match="orient_towards"):
        geometry.estimate_normals(GOOD, k=5, orient_towards=view)


# --------------------------------------------------------------------------------------------
# empty clouds


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_empty_inputs(dtype):
    empty = np.zeros((0, 3), dtype=dtype)
    some = GOOD.astype(dtype)

    sub = geometry.grid_subsample(empty, 0.1)
    assert sub.points.shape == (0, 3) and sub.points.dtype == dtype

    idx = geometry.radius_neighbors(empty, some, 0.5)
    assert idx.shape[0] == 0 and idx.dtype == np.int32
    idx = geometry.radius_neighbors(empty, some, 0.5, max_neighbors=4)
    assert idx.shape == (0, 4)
    idx, dist = geometry.radius_neighbors(some, empty, 0.5, return_distances=True)
    assert idx.shape == dist.shape == (20, 0)
    idx, dist = geometry.radius_neighbors(some, empty, 0.5, 3, return_distances=True)
    np.testing.assert_array_equal(idx, np.zeros((20, 3)))  # padded with len(supports) = 0
    assert np.isposinf(dist).all()

    idx, dist = geometry.knn(empty, some, 3)
    assert idx.shape == dist.shape == (0, 3)

    normals = geometry.estimate_normals(empty)
    assert normals.shape == (0, 3) and normals.dtype == dtype

    pyramid = geometry.kpconv_pyramid(empty, None, 0.1, 3, 2.5, [10, 10, 10])
    assert [p.shape for p in pyramid.points] == [(0, 3)] * 3
    assert [n.shape for n in pyramid.neighbors] == [(0, 10)] * 3
    assert [s.shape for s in pyramid.subsampling] == [(0, 10)] * 2
    assert [u.shape for u in pyramid.upsampling] == [(0, 1)] * 2
    assert all(p.dtype == dtype for p in pyramid.points)


def test_empty_batch_members_in_searches():
    idx = geometry.radius_neighbors(GOOD, GOOD, 0.5, None, [0, 20, 0], [0, 20, 0])
    oracles.check_neighbor_lists(GOOD, GOOD, idx, 0.5, query_lengths=[0, 20, 0], support_lengths=[0, 20, 0])
    normals = geometry.estimate_normals(GOOD, k=5, lengths=[0, 20, 0])
    np.testing.assert_array_equal(normals, geometry.estimate_normals(GOOD, k=5))


# --------------------------------------------------------------------------------------------
# layouts


def layouts(base):
    """Non-contiguous views holding the same values as ``base``."""
    fortran = np.asfortranarray(base)
    transposed = np.ascontiguousarray(base.T).T  # a transposed view of a (3, N) array
    wide = np.zeros((len(base), 7), dtype=base.dtype)
    wide[:, 2:5] = base
    strided_cols = wide[:, 2:5]
    double = np.repeat(base, 2, axis=0)[::2]
    reversed_ = base[::-1].copy()[::-1]
    return {
        "fortran": fortran,
        "transposed": transposed,
        "column-slice": strided_cols,
        "row-stride": double,
        "negative-stride": reversed_,
    }


@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_non_contiguous_inputs(dtype):
    rng = np.random.default_rng(9)
    base = rng.uniform(-2, 2, (3000, 3)).astype(dtype)
    queries = base[:500]
    feats = rng.normal(size=(3000, 2))
    lengths = [1000, 2000]
    reference = {
        "grid": geometry.grid_subsample(base, 0.2, lengths=lengths, features=feats),
        "radius": geometry.radius_neighbors(queries, base, 0.3, 16, return_distances=True),
        "knn": geometry.knn(queries, base, 5),
        "normals": geometry.estimate_normals(base, k=10, lengths=lengths),
        "pyramid": geometry.kpconv_pyramid(base, lengths, 0.1, 2, 2.5, [20, 20]),
    }
    for name, view in layouts(base).items():
        assert not view.flags.c_contiguous, name
        np.testing.assert_array_equal(view, base)
        q = view[:500]
        grid = geometry.grid_subsample(view, 0.2, lengths=lengths, features=np.asfortranarray(feats))
        np.testing.assert_array_equal(grid.points, reference["grid"].points, err_msg=name)
        np.testing.assert_array_equal(grid.features, reference["grid"].features, err_msg=name)
        for got, exp in zip(geometry.radius_neighbors(q, view, 0.3, 16, return_distances=True), reference["radius"]):
            np.testing.assert_array_equal(got, exp, err_msg=name)
        for got, exp in zip(geometry.knn(q, view, 5), reference["knn"]):
            np.testing.assert_array_equal(got, exp, err_msg=name)
        np.testing.assert_array_equal(geometry.estimate_normals(view, k=10, lengths=lengths), reference["normals"])
        pyramid = geometry.kpconv_pyramid(view, lengths, 0.1, 2, 2.5, [20, 20])
        for got, exp in zip(pyramid.points + pyramid.neighbors, reference["pyramid"].points + reference["pyramid"].neighbors):
            np.testing.assert_array_equal(got, exp, err_msg=name)


def test_list_input_is_accepted():
    points = GOOD.tolist()
    np.testing.assert_array_equal(geometry.grid_subsample(points, 0.1).points, geometry.grid_subsample(GOOD, 0.1).points)


# Lengths whose int64 sum wraps around to the number of points: 4 * 2**62 + 300 = 2**64 + 300.
# They used to pass the check and then segfault (issue 16, item 1).
_WRAPPING = np.array([2**62] * 3 + [2**62 + 300], dtype=np.int64)


@pytest.mark.parametrize("call", [
    lambda P, N, L: geometry.knn(P, P, 4, query_lengths=L, support_lengths=L),
    lambda P, N, L: geometry.radius_neighbors(P, P, 0.3, 8, query_lengths=L, support_lengths=L),
    lambda P, N, L: geometry.estimate_normals(P, 8, lengths=L),
    lambda P, N, L: geometry.ppf(P, N, 0.3, 8, lengths=L),
], ids=["knn", "radius_neighbors", "estimate_normals", "ppf"])
def test_lengths_whose_sum_wraps_around_are_refused(call):
    rng = np.random.default_rng(0)
    P = rng.uniform(-1, 1, size=(300, 3)).astype(np.float32)
    N = np.tile(np.float32([0, 0, 1]), (300, 1))
    with pytest.raises(ValueError, match="lengths"):
        call(P, N, _WRAPPING)


def test_the_native_layer_refuses_wrapping_lengths_on_its_own():
    """The C++ check, without the Python one in front of it."""
    from gcnet import _native

    P = np.random.default_rng(1).uniform(-1, 1, size=(300, 3)).astype(np.float32)
    with pytest.raises(ValueError, match="lengths"):
        _native.knn(P, P, 4, _WRAPPING.tolist(), _WRAPPING.tolist(), 1)
