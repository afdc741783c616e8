"""gcnet.matching: nearest_features / match_features against numpy brute force, and
consistent_voting against an independent implementation of GCNet's voting rule."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

import registration_oracles as ro
from gcnet.matching import consistent_voting, match_features, nearest_features

# --------------------------------------------------------------------------------------------
# strategies


@st.composite
def feature_pair(draw, max_rows=300, max_dim=64, exact=False):
    """(queries, refs) with duplicate rows in refs and queries copied from refs.

    ``exact=True`` draws small integers: every squared distance is then computed exactly in
    float32 whatever the summation order, so ties are true ties and the lower index must win.
    """
    dim = draw(st.integers(1, max_dim))
    n = draw(st.integers(1, max_rows))
    m = draw(st.integers(1, max_rows))
    rng = np.random.default_rng(draw(st.integers(0, 2**32 - 1)))
    dtype = draw(st.sampled_from([np.float32, np.float64]))
    if exact:
        span = draw(st.sampled_from([1, 3, 50]))
        refs = rng.integers(-span, span + 1, (m, dim)).astype(np.float64)
        queries = rng.integers(-span, span + 1, (n, dim)).astype(np.float64)
    else:
        scale = draw(st.sampled_from([1e-3, 1.0, 1e3]))
        refs = rng.normal(scale=scale, size=(m, dim))
        queries = rng.normal(scale=scale, size=(n, dim))
        shift = draw(st.sampled_from([0.0, 5 * scale]))  # large norms: cancellation in |q|^2 + |r|^2 - 2 q.r
        queries += shift
        refs += shift
    pool = draw(st.integers(1, m))
    if draw(st.booleans()):  # duplicate rows in refs
        refs = refs[rng.integers(0, pool, m)]
    copies = draw(st.integers(0, n))  # queries that coincide with some ref
    if copies:
        rows = rng.choice(n, copies, replace=False)
        queries[rows] = refs[rng.integers(0, m, copies)]
    return queries.astype(dtype), refs.astype(dtype)


def check_nearest(queries, refs, indices, distances):
    """Distances within float32 slack of the brute-force optimum; indices where determined.

    The index is determined when every ref within twice the slack of the optimum is a copy
    of one and the same row: then the lowest index of that group must win.
    """
    q64 = np.asarray(queries, dtype=np.float32).astype(np.float64)
    r64 = np.asarray(refs, dtype=np.float32).astype(np.float64)
    n = len(q64)
    assert indices.shape == (n,) and indices.dtype == np.int64
    assert distances.shape == (n,) and distances.dtype == np.float32
    d2 = ro.squared_distances(q64, r64)
    best = d2.min(axis=1) if n else np.zeros(0)
    tol = ro.float32_sq_tolerance(q64, r64)
    assert ((indices >= 0) & (indices < len(r64))).all()
    np.testing.assert_array_less(np.abs(distances.astype(np.float64) ** 2 - best), tol + 1e-30)
    chosen = d2[np.arange(n), indices]
    np.testing.assert_array_less(chosen - best, 2 * tol + 1e-30)
    determined = 0
    for i in range(n):
        near = np.flatnonzero(d2[i] <= best[i] + 2 * tol[i])
        if (r64[near] == r64[near[0]]).all():
            assert indices[i] == near[0], (
                f"query {i}: expected ref {near[0]} (lowest of {near.tolist()}), got {indices[i]}"
            )
            determined += 1
    return determined


# --------------------------------------------------------------------------------------------
# nearest_features


@given(pair=feature_pair(exact=True))
def test_nearest_features_exact_integer_features(pair):
    queries, refs = pair
    idx, dist = nearest_features(queries, refs)
    want_idx, want_d2 = ro.nearest(queries, refs)
    np.testing.assert_array_equal(idx, want_idx)  # ties -> lower index, with true ties
    np.testing.assert_allclose(dist.astype(np.float64), np.sqrt(want_d2), rtol=1e-6, atol=0)


@given(pair=feature_pair())
def test_nearest_features_random_features(pair):
    queries, refs = pair
    idx, dist = nearest_features(queries, refs)
    check_nearest(queries, refs, idx, dist)


def test_nearest_features_duplicate_refs_lowest_index():
    rng = np.random.default_rng(5)
    base = rng.normal(size=(40, 33)).astype(np.float32)
    refs = np.concatenate([base, base, base[::-1]])  # every row three times
    queries = base + rng.normal(scale=1e-3, size=base.shape).astype(np.float32)
    idx, dist = nearest_features(queries, refs)
    np.testing.assert_array_equal(idx, np.arange(40))
    assert check_nearest(queries, refs, idx, dist) == 40


def test_nearest_features_identical_refs_small_dimension():
    """Ties between bit-identical ref rows must go to the lowest index at every dimension and
    block shape (not only where the product kernel happens to round all columns alike)."""
    rng = np.random.default_rng(1)
    for dim in (1, 2, 3, 4, 5, 7, 8, 16):
        for m in (2, 5, 9, 17):
            refs = np.repeat(rng.normal(size=(1, dim)).astype(np.float32), m, axis=0)
            queries = rng.normal(size=(8, dim)).astype(np.float32)
            idx, dist = nearest_features(queries, refs)
            want = np.linalg.norm(queries.astype(np.float64) - refs[0], axis=1)
            np.testing.assert_allclose(dist, want, rtol=1e-5, atol=1e-6)
            np.testing.assert_array_equal(idx, 0, err_msg=f"dim {dim}, {m} identical refs")


@pytest.mark.parametrize("num_threads", [1, 2])
def test_nearest_features_large_blocked(num_threads):
    """Sizes well past the query/ref blocks (and not multiples of them)."""
    rng = np.random.default_rng(11)
    refs = rng.random((2000, 33)).astype(np.float32) * 100
    queries = (refs[rng.integers(0, 2000, 3000)] + rng.normal(scale=5, size=(3000, 33))).astype(np.float32)
    queries[::7] = refs[rng.integers(0, 2000, len(queries[::7]))]  # exact hits too
    idx, dist = nearest_features(queries, refs, num_threads=num_threads)
    determined = check_nearest(queries, refs, idx, dist)
    assert determined > 0.99 * len(queries)
    want, _ = ro.nearest(queries, refs)
    assert (idx == want).mean() > 0.99


def test_nearest_features_same_at_any_thread_count():
    rng = np.random.default_rng(12)
    refs = rng.normal(size=(1500, 17)).astype(np.float32)
    queries = rng.normal(size=(1100, 17)).astype(np.float32)
    a = nearest_features(queries, refs, num_threads=1)
    b = nearest_features(queries, refs, num_threads=2)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


def test_nearest_features_single_ref_and_empty_queries():
    refs = np.array([[1.0, 2.0, 3.0]])
    idx, dist = nearest_features(np.array([[0.0, 0.0, 0.0], [1.0, 2.0, 3.0]]), refs)
    np.testing.assert_array_equal(idx, [0, 0])
    np.testing.assert_allclose(dist, [np.sqrt(14.0), 0.0], rtol=1e-6)
    idx, dist = nearest_features(np.zeros((0, 3)), refs)
    assert idx.shape == (0,) and dist.shape == (0,)


def test_nearest_features_bad_input():
    good = np.zeros((4, 3), np.float32)
    with pytest.raises(ValueError, match="dimension"):
        nearest_features(good, np.zeros((4, 5), np.float32))
    with pytest.raises(ValueError, match="refs"):
        nearest_features(good, np.zeros((0, 3), np.float32))
    with pytest.raises(TypeError, match="queries"):
        nearest_features(good.astype(np.int32), good)
    with pytest.raises(ValueError, match="queries"):
        nearest_features(np.zeros(3, np.float32), good)
    bad = good.copy()
    bad[1, 2] = np.nan
    with pytest.raises(ValueError, match="queries"):
        nearest_features(bad, good)
    with pytest.raises(ValueError, match="refs"):
        nearest_features(good, bad)


# --------------------------------------------------------------------------------------------
# match_features


@given(pair=feature_pair(exact=True, max_rows=150, max_dim=16))
def test_match_features_against_oracle(pair):
    src, tgt = pair
    fwd, _ = ro.nearest(src, tgt)
    plain = match_features(src, tgt)
    assert plain.dtype == np.int64 and plain.shape == (len(src), 2)
    np.testing.assert_array_equal(plain, np.stack([np.arange(len(src)), fwd], axis=1))
    mutual = match_features(src, tgt, mutual=True)
    assert mutual.dtype == np.int64
    np.testing.assert_array_equal(mutual, ro.mutual_matches(src, tgt))


def _unambiguous(q, r) -> bool:
    d2 = np.sort(ro.squared_distances(q, r), axis=1)
    return bool((d2[:, 1] - d2[:, 0] > 4 * ro.float32_sq_tolerance(q, r)).all())


def test_match_features_mutual_random_descriptors():
    # the first seed whose oracle answer does not hinge on float32 rounding, in both directions
    for seed in range(100):
        rng = np.random.default_rng(seed)
        tgt = rng.normal(size=(600, 33)).astype(np.float32)
        src = np.concatenate([tgt[:250] + rng.normal(scale=0.3, size=(250, 33)), rng.normal(size=(350, 33))])
        src = src.astype(np.float32)
        if _unambiguous(src, tgt) and _unambiguous(tgt, src):
            break
    else:
        pytest.fail("no unambiguous random problem found")
    want = ro.mutual_matches(src, tgt)
    got = match_features(src, tgt, mutual=True, num_threads=2)
    np.testing.assert_array_equal(got, want)
    assert 200 < len(want) < 600  # the filter both keeps and drops


# --------------------------------------------------------------------------------------------
# consistent_voting


def voting_problem(rng, levels, dims, ns=400, distance=0.2):
    """Target samples in pairs 0.1 m apart (one agreement can thus use different indices),
    source samples whose per-level descriptor copies either the true target's descriptor, its
    twin's, or a random target's, plus noise far below the descriptor spacing."""
    half = 250
    base = rng.uniform(0, 10, (half, 3))
    offset = rng.normal(size=(half, 3))
    offset *= 0.1 / np.linalg.norm(offset, axis=1, keepdims=True)
    tgt_points = np.concatenate([base, base + offset])
    nt = len(tgt_points)
    twin = np.concatenate([np.arange(half, nt), np.arange(half)])
    # unambiguous agreement: no pair of target points within 1 mm of the agreement distance
    gaps = np.linalg.norm(tgt_points[:, None] - tgt_points[None], axis=2)
    assert not (np.abs(gaps - distance) < 1e-3).any()
    tgt_levels = [rng.normal(size=(nt, d)) for d in dims]
    truth = rng.integers(0, nt, ns)
    choice = rng.choice(3, size=(levels, ns), p=[0.55, 0.15, 0.30])  # true / twin / random
    src_levels = []
    for lev, d in enumerate(dims):
        pick = np.where(choice[lev] == 0, truth, np.where(choice[lev] == 1, twin[truth], rng.integers(0, nt, ns)))
        src_levels.append(tgt_levels[lev][pick] + rng.normal(scale=1e-3, size=(ns, d)))
    src_points = rng.uniform(0, 10, (ns, 3))
    return src_levels, tgt_levels, src_points, tgt_points


@pytest.mark.parametrize("levels,dims", [(2, (33, 33)), (3, (32, 16, 8)), (4, (8, 64, 33, 5)), (3, (33, 33, 33))])
@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("dtype", [np.float32, np.float64])
def test_consistent_voting_against_spec_rule(levels, dims, seed, dtype):
    rng = np.random.default_rng(100 * levels + seed)
    distance = 0.2
    src_levels, tgt_levels, src_points, tgt_points = voting_problem(rng, levels, dims, distance=distance)
    src_levels = [f.astype(dtype) for f in src_levels]
    tgt_levels = [f.astype(dtype) for f in tgt_levels]
    want_corr, want_level, matches = ro.consistent_voting(src_levels, tgt_levels, tgt_points, distance)
    # the fixture exercises every branch: kept at each scanning level, dropped, and agreement
    # between different target indices (twins)
    assert set(want_level.tolist()) == set(range(levels - 1))
    assert 0 < len(want_corr) < len(src_points)
    assert any((matches[0] != matches[b]).any() for b in range(1, levels))

    corr, lev = consistent_voting(src_levels, tgt_levels, src_points.astype(dtype), tgt_points.astype(dtype),
                                  distance)
    assert corr.dtype == np.int64 and corr.shape[1:] == (2,)
    assert lev.dtype == np.int32 and lev.shape == (len(corr),)
    order = np.argsort(corr[:, 0], kind="stable")
    corr, lev = corr[order], lev[order]
    assert len(np.unique(corr[:, 0])) == len(corr), "a source sample appears twice"
    np.testing.assert_array_equal(corr, want_corr)
    np.testing.assert_array_equal(lev, want_level)

    if levels == 3:  # the rule's steps 2-3 written out literally agrees too
        lit_corr, lit_level = ro.three_level_rule(*matches, tgt_points, distance)
        np.testing.assert_array_equal(corr, lit_corr)
        np.testing.assert_array_equal(lev, lit_level)


def test_consistent_voting_strict_distance():
    """Agreement needs |p(y_a) - p(y_b)| < distance strictly; exact binary-fraction geometry."""
    tgt_points = np.array([[0.0, 0.0, 0.0], [0.25, 0.0, 0.0], [4.0, 0.0, 0.0], [8.0, 0.0, 0.0]])
    eye = np.eye(4)
    # source 0: levels pick targets 0 and 1 (0.25 apart); source 1: 0 and 0; source 2: 2 and 3
    src_levels = [eye[[0, 0, 2]], eye[[1, 0, 3]]]
    tgt_levels = [eye, eye]
    corr, lev = consistent_voting(src_levels, tgt_levels, np.zeros((3, 3)), tgt_points, 0.25)
    np.testing.assert_array_equal(corr, [[1, 0]])
    np.testing.assert_array_equal(lev, [0])
    corr, lev = consistent_voting(src_levels, tgt_levels, np.zeros((3, 3)), tgt_points, 0.5)
    np.testing.assert_array_equal(corr, [[0, 0], [1, 0]])
    np.testing.assert_array_equal(lev, [0, 0])


def test_consistent_voting_later_level_fixes():
    """Level 0 disagrees with everything; levels 1 and 2 agree: (i, y_1) with level 1."""
    tgt_points = np.array([[0.0, 0, 0], [5.0, 0, 0], [5.05, 0, 0], [9.0, 0, 0]])
    eye = np.eye(4)
    src = [eye[[0]], eye[[1]], eye[[2]]]
    corr, lev = consistent_voting(src, [eye, eye, eye], np.zeros((1, 3)), tgt_points, 0.1)
    np.testing.assert_array_equal(corr, [[0, 1]])
    np.testing.assert_array_equal(lev, [1])


def test_consistent_voting_empty_inputs():
    f = np.zeros((0, 4))
    corr, lev = consistent_voting([f, f], [np.eye(4), np.eye(4)], np.zeros((0, 3)), np.zeros((4, 3)), 0.1)
    assert corr.shape == (0, 2) and lev.shape == (0,)


@pytest.fixture
def voting_inputs():
    rng = np.random.default_rng(0)
    src = [rng.normal(size=(20, 8)) for _ in range(3)]
    tgt = [rng.normal(size=(30, 8)) for _ in range(3)]
    return src, tgt, rng.normal(size=(20, 3)), rng.normal(size=(30, 3))


def test_consistent_voting_bad_input(voting_inputs):
    src, tgt, sp, tp = voting_inputs
    with pytest.raises(ValueError, match="2"):
        consistent_voting(src[:1], tgt[:1], sp, tp, 0.1)
    with pytest.raises(ValueError, match="levels"):
        consistent_voting(src, tgt[:2], sp, tp, 0.1)
    with pytest.raises(ValueError, match="level 1"):
        consistent_voting([src[0], src[1][:-1], src[2]], tgt, sp, tp, 0.1)
    with pytest.raises(ValueError, match="level 2"):
        consistent_voting(src, [tgt[0], tgt[1], tgt[2][:-1]], sp, tp, 0.1)
    with pytest.raises(ValueError, match="level 0"):
        consistent_voting(src, tgt, sp[:-1], tp, 0.1)
    with pytest.raises(ValueError, match="dimension"):
        consistent_voting([src[0], src[1][:, :4], src[2]], tgt, sp, tp, 0.1)
    bad = src[1].copy()
    bad[3, 3] = np.nan
    with pytest.raises(ValueError, match=r"source_levels\[1\]"):
        consistent_voting([src[0], bad, src[2]], tgt, sp, tp, 0.1)
    bad = tgt[2].copy()
    bad[0, 0] = np.inf
    with pytest.raises(ValueError, match=r"target_levels\[2\]"):
        consistent_voting(src, [tgt[0], tgt[1], bad], sp, tp, 0.1)
    for distance in (0.0, -1.0, float("nan")):
        with pytest.raises(ValueError, match="distance"):
            consistent_voting(src, tgt, sp, tp, distance)
    with pytest.raises(ValueError, match="target_points"):
        consistent_voting(src, tgt, sp, tp[:, :2], 0.1)
