"""gcnet.matching.nearest_features bit for bit against a numpy brute force of its definition.

The search (csrc/gcnet/registration/feature_match.cpp) screens with |q|^2 + |r|^2 - 2 q.r and
recomputes its candidates exactly; its answer must be exactly that of a brute force over every
ref of the float32 sum over d of (q_d - r_d)^2 in dimension order, each term fused (one fma)
where the build has FMA and a product then a sum where it has not: the same index (ties to the
lower) and the same float32 squared distance. The numpy oracle below computes that sum in
float32 with a correctly rounded fma emulation, and checks which of the two forms the build
uses on a probe whose two forms differ.

The inputs stress the screen's rounding bound: exact ties, duplicated refs (more near-ties than
a query's candidate buffer), refs a few ulps apart, large shared offsets (norms far above the
distances), large and tiny magnitudes, rows of very different norms, sizes off the tile shapes,
1 to 100 dimensions.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from gcnet import _native
from gcnet.matching import nearest_features


def _fma32(a: np.ndarray, b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """float32 fma(a, b, c), correctly rounded: a*b is exact in float64, the float64 sum's error is
    recovered exactly (TwoSum), and rounding to odd in float64 before rounding to float32 makes
    the double rounding exact (53 >= 24 + 2 bits)."""
    p = a.astype(np.float64) * b.astype(np.float64)
    c64 = c.astype(np.float64)
    s = p + c64
    t = s - p
    err = (p - (s - t)) + (c64 - t)  # TwoSum: s + err == p + c exactly
    bits = s.view(np.int64)
    inexact = (err != 0) & ((bits & 1) == 0)
    toward = np.where(err > 0, np.inf, -np.inf)
    s = np.where(inexact, np.nextafter(s, toward), s)
    return s.astype(np.float32)


def brute_force(queries: np.ndarray, refs: np.ndarray, fused: bool) -> tuple[np.ndarray, np.ndarray]:
    """(indices int64 (N,), squared distances float32 (N,)) of the definition, over every ref."""
    q = np.asarray(queries, np.float32)
    r = np.asarray(refs, np.float32)
    total = np.zeros((len(q), len(r)), np.float32)
    for d in range(q.shape[1]):
        diff = q[:, d, None] - r[None, :, d]  # float32, as the kernel subtracts
        total = _fma32(diff, diff, total) if fused else (total + diff * diff).astype(np.float32)
    idx = np.argmin(total, axis=1)  # the first (lowest) index of the minimum
    return idx.astype(np.int64), total[np.arange(len(q)), idx]


def _build_fuses() -> bool:
    """Whether the build sums fused terms: on this q (bit patterns of ~1.51 and ~1.95) and r = 0
    the fused sum fma(b, b, a^2 rounded) and the plain one round differently."""
    q = np.array([[1069646687, 1073326284]], np.int32).view(np.float32)
    r = np.zeros((1, 2), np.float32)
    _, sq = _native.nearest_features(q, r, 1)
    fused, plain = brute_force(q, r, True)[1], brute_force(q, r, False)[1]
    assert fused[0] != plain[0], "the probe must tell the two forms apart"
    assert sq[0] in (fused[0], plain[0]), f"the probe's distance {sq[0]!r} is neither form"
    return bool(sq[0] == fused[0])


FUSED = _build_fuses()


def test_fma_emulation_is_exact():
    """The oracle's fma against exact rational arithmetic on random and edge operands."""
    from fractions import Fraction

    rng = np.random.default_rng(7)
    a = (rng.normal(size=400) * 2.0 ** rng.integers(-30, 30, 400)).astype(np.float32)
    c = (rng.normal(size=400) * 2.0 ** rng.integers(-60, 60, 400)).astype(np.float32)
    a[:4] = [1 + 2**-12, 3.0, 1e-20, 0.0]
    c[:4] = [-(1 + 2**-11), 2**-30, -1e-40, 5.0]
    got = _fma32(a, a, c)
    for x, z, g in zip(a, c, got):
        exact = Fraction(float(x)) * Fraction(float(x)) + Fraction(float(z))
        # the float32 nearest to `exact`, ties to even: check g is within half an ulp
        ulp = Fraction(float(np.spacing(np.float32(abs(g))))) if g != 0 else Fraction(2) ** -149
        assert abs(Fraction(float(g)) - exact) <= ulp / 2


def check_exact(queries: np.ndarray, refs: np.ndarray, threads: int = 2):
    want_idx, want_sq = brute_force(queries, refs, FUSED)
    idx, sq = _native.nearest_features(np.ascontiguousarray(queries, np.float32),
                                       np.ascontiguousarray(refs, np.float32), threads)
    bad = np.flatnonzero((idx != want_idx) | (sq.view(np.int32) != want_sq.view(np.int32)))
    assert len(bad) == 0, (f"{len(bad)} of {len(idx)} queries differ, first {bad[0]}: index {idx[bad[0]]} vs "
                           f"{want_idx[bad[0]]}, squared distance {sq[bad[0]]!r} vs {want_sq[bad[0]]!r}")
    # The public API: the same indices, and the distances sqrt of those squares (no rescale here).
    pub_idx, pub_d = nearest_features(queries, refs, num_threads=threads)
    np.testing.assert_array_equal(pub_idx, want_idx)
    np.testing.assert_array_equal(pub_d, np.sqrt(want_sq))


@st.composite
def adversarial_pair(draw, max_rows=70):
    """(queries, refs) float32 drawn to stress the screen's bound; see the module docstring."""
    dim = draw(st.sampled_from([1, 2, 3, 7, 16, 33, 34, 100]))
    n = draw(st.integers(1, max_rows))
    m = draw(st.integers(1, max_rows))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    kind = draw(st.sampled_from(["normal", "integers", "ulps", "histograms"]))
    if kind == "integers":  # exact ties everywhere
        span = draw(st.sampled_from([1, 2, 5]))
        refs = rng.integers(-span, span + 1, (m, dim)).astype(np.float32)
        queries = rng.integers(-span, span + 1, (n, dim)).astype(np.float32)
    elif kind == "ulps":  # refs a few ulps around one centre, queries near it
        centre = rng.uniform(0.5, 1.0, dim).astype(np.float32)
        steps = rng.integers(-6, 7, (m, dim))
        refs = np.repeat(centre[None], m, 0)
        for s in range(1, 7):
            refs = np.where(steps >= s, np.nextafter(refs, np.float32(2)), refs)
            refs = np.where(steps <= -s, np.nextafter(refs, np.float32(0)), refs)
        queries = (centre + rng.uniform(-1e-6, 1e-6, (n, dim))).astype(np.float32)
    elif kind == "histograms":  # FPFH-like: nonnegative, each row summing to 100
        w = rng.random((n + m, dim)) ** 4
        rows = (100 * w / w.sum(1, keepdims=True)).astype(np.float32)
        queries, refs = rows[:n], rows[n:]
    else:
        queries = rng.normal(size=(n, dim)).astype(np.float32)
        refs = rng.normal(size=(m, dim)).astype(np.float32)
    offset = draw(st.sampled_from([0.0, 0.0, 1e3]))  # norms far above the distances
    scale = draw(st.sampled_from([1.0, 1.0, 2.0**30, 2.0**-30, 3e-12]))
    queries = ((queries + offset) * scale).astype(np.float32)
    refs = ((refs + offset) * scale).astype(np.float32)
    if draw(st.booleans()):  # rows of very different norms
        refs = (refs * 2.0 ** rng.integers(-8, 9, (m, 1))).astype(np.float32)
    if draw(st.booleans()):  # duplicated refs: a few distinct rows, repeated
        refs = refs[rng.integers(0, min(m, draw(st.integers(1, 3))), m)]
    copies = draw(st.integers(0, n))  # queries that coincide with a ref
    if copies:
        queries[rng.choice(n, copies, replace=False)] = refs[rng.integers(0, m, copies)]
    return queries, refs


@settings(max_examples=150, deadline=None)
@given(adversarial_pair(), st.sampled_from([1, 2]))
def test_nearest_features_bit_identical_to_brute_force(pair, threads):
    queries, refs = pair
    check_exact(queries, refs, threads)


@pytest.mark.parametrize("n, m, dim", [(97, 1000, 33), (200, 191, 100), (1, 2000, 1), (300, 17, 34)])
def test_nearest_features_bit_identical_off_tile_sizes(n, m, dim):
    rng = np.random.default_rng(n * 7 + m + dim)
    w = rng.random((n + m, dim)) ** 4
    rows = (100 * w / w.sum(1, keepdims=True)).astype(np.float32)
    check_exact(rows[:n], rows[n:])


def test_more_near_ties_than_the_candidate_buffer():
    """300 copies of 2 rows: every query has 150 refs tied at its minimum; the lowest must win."""
    rng = np.random.default_rng(3)
    base = rng.random((2, 33)).astype(np.float32)
    refs = base[np.arange(300) % 2]
    queries = rng.random((50, 33)).astype(np.float32)
    check_exact(queries, refs)
    idx, _ = _native.nearest_features(queries, refs, 2)
    assert set(idx.tolist()) <= {0, 1}
