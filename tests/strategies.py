"""Hypothesis strategies for point clouds, including the awkward ones.

``clouds(exact=True)`` draws coordinates that are multiples of 1/8 (plus an optional 1e5 m
offset): every such value is exact in float32, and divided by a power-of-two voxel size it stays
exact in float64, so voxel membership has one right answer even on voxel faces.
"""

from __future__ import annotations

import numpy as np
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from scipy.spatial.transform import Rotation

KINDS = ("random", "duplicates", "collinear", "coplanar", "clustered")
OFFSETS = (0.0, 1e5, -1e5)
POW2_VOXELS = (0.125, 0.25, 0.5, 1.0, 2.0, 4.0)


def _coords(exact: bool, n: int, span: float):
    if exact:
        # multiples of 1/8 in [-span, span]
        units = int(span * 8)
        return hnp.arrays(np.int64, (n, 3), elements=st.integers(-units, units)).map(lambda a: a / 8.0)
    return hnp.arrays(
        np.float64, (n, 3), elements=st.floats(-span, span, allow_nan=False, allow_infinity=False, width=32)
    )


@st.composite
def clouds(draw, min_points=0, max_points=40, exact=False, dtype=None, span=10.0, offsets=OFFSETS):
    """(N, 3) float32/float64 clouds: random, with duplicates, collinear, coplanar or clustered."""
    n = draw(st.integers(min_points, max_points))
    kind = draw(st.sampled_from(KINDS))
    base = draw(_coords(exact, n, span))
    if kind == "duplicates" and n > 1:
        unique = draw(st.integers(1, max(1, n // 2)))
        rows = draw(hnp.arrays(np.int64, (n,), elements=st.integers(0, unique - 1)))
        base = base[rows]
    elif kind == "collinear" and n > 0:
        start = draw(_coords(exact, 1, span / 2))[0]
        if exact:
            direction = np.array(draw(st.tuples(*[st.integers(-2, 2)] * 3)), dtype=np.float64) / 2
            steps = np.round(base[:, 0] * 2) / 2  # multiples of 1/2: step * direction is a multiple of 1/4
        else:
            direction = np.array(draw(st.tuples(*[st.floats(-1, 1, width=32)] * 3)), dtype=np.float64)
            steps = base[:, 0]
        base = start + steps[:, None] * direction[None, :] / 2
    elif kind == "coplanar" and n > 0:
        axis = draw(st.integers(0, 2))
        base[:, axis] = base[0, axis]
    elif kind == "clustered" and n > 0:
        base = base / 16.0 if not exact else np.round(base * 2) / 16.0
    offset = draw(st.sampled_from(offsets))
    if offset:
        sign = np.array(draw(st.tuples(*[st.sampled_from([-1.0, 1.0])] * 3)))
        base = base + offset * sign
    dt = draw(st.sampled_from([np.float32, np.float64])) if dtype is None else dtype
    out = np.ascontiguousarray(base, dtype=dt)
    if exact:
        assert np.array_equal(out.astype(np.float64), base), "exact clouds must be float32-representable"
    return out


@st.composite
def batches(draw, max_clouds=4, **cloud_kwargs):
    """``(stacked points, lengths)``; members may be empty. One dtype for the whole batch."""
    dtype = draw(st.sampled_from([np.float32, np.float64])) if cloud_kwargs.get("dtype") is None else cloud_kwargs["dtype"]
    cloud_kwargs = {**cloud_kwargs, "dtype": dtype}
    count = draw(st.integers(1, max_clouds))
    members = [draw(clouds(**cloud_kwargs)) for _ in range(count)]
    lengths = np.array([len(m) for m in members], dtype=np.int64)
    return np.concatenate(members).astype(dtype).reshape(-1, 3), lengths


@st.composite
def rigid_transforms(draw, max_translation: float = 100.0):
    """(4, 4) float64 rigid transforms ``T_a_b``: scipy's rotation of a drawn quaternion (not
    gcnet's, so tests of gcnet.transforms do not feed it its own output) and a translation."""
    q = np.array(draw(st.tuples(*[st.floats(-1, 1, allow_nan=False)] * 4)))
    if np.linalg.norm(q) < 1e-3:
        q = np.array([0.0, 0.0, 0.0, 1.0])  # scipy's identity (x, y, z, w)
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(q).as_matrix()
    T[:3, 3] = draw(st.tuples(*[st.floats(-max_translation, max_translation, allow_nan=False)] * 3))
    return T
