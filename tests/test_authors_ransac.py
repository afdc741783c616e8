"""The authors' estimator (Open3D feature-matching RANSAC after voting) on known transforms."""

import numpy as np
import pytest

from gcnet import matching
from gcnet.methods.authors_ransac import authors_ransac

from registration_oracles import make_T, random_rotation

pytest.importorskip("open3d")


def _scene(seed, n=400):
    rng = np.random.default_rng(seed)
    src = rng.uniform(-1, 1, (n, 3))
    T = make_T(random_rotation(rng), rng.uniform(-0.5, 0.5, 3))
    tgt = src @ T[:3, :3].T + T[:3, 3]
    perm = rng.permutation(n)  # target rows in another order: index i of src is row inv[i] of tgt
    desc = rng.normal(size=(n, 16)).astype(np.float32)
    desc /= np.linalg.norm(desc, axis=1, keepdims=True)
    return src, tgt[perm], desc, desc[perm], T, np.argsort(perm)


def test_recovers_the_transform_and_reports_sample_indices():
    src, tgt, ds, dt, T, inv = _scene(0)
    levels_s, levels_t = [ds, ds, ds], [dt, dt, dt]
    voted, fixed_by = matching.consistent_voting(levels_s, levels_t, src, tgt, 0.05)
    result = authors_ransac(src, tgt, levels_s, levels_t, voted, fixed_by, 0.02, seed=1)
    assert result.converged
    np.testing.assert_allclose(result.transformation, T, atol=1e-6)
    np.testing.assert_array_equal(result.correspondences[:, 1], inv[result.correspondences[:, 0]])
    assert result.inlier_mask.all() and result.fitness == pytest.approx(1.0)


def test_points_fixed_by_the_m_level_match_with_their_m_descriptors():
    """h descriptors scrambled on half the points and on their partners, m and l right: voting
    fixes those by m, and the estimator must then match them with m descriptors on both sides."""
    src, tgt, ds, dt, T, inv = _scene(1)
    rng = np.random.default_rng(5)
    bad = rng.choice(len(src), len(src) // 2, replace=False)
    hs, ht = ds.copy(), dt.copy()
    hs[bad] = rng.normal(size=(len(bad), ds.shape[1]))
    ht[inv[bad]] = rng.normal(size=(len(bad), dt.shape[1]))  # their partners' h too: only m links them
    levels_s, levels_t = [hs, ds, ds], [ht, dt, dt]
    voted, fixed_by = matching.consistent_voting(levels_s, levels_t, src, tgt, 0.05)
    assert set(voted[fixed_by == 1, 0]) == set(bad)
    result = authors_ransac(src, tgt, levels_s, levels_t, voted, fixed_by, 0.02, seed=1)
    np.testing.assert_allclose(result.transformation, T, atol=1e-6)
    # Every voted source sample (bad ones included) is matched to its true partner.
    assert set(result.correspondences[:, 0]) == set(range(len(src)))
    np.testing.assert_array_equal(result.correspondences[:, 1], inv[result.correspondences[:, 0]])


def test_too_few_voted_pairs_is_not_converged():
    src, tgt, ds, dt, _, _ = _scene(2, n=10)
    result = authors_ransac(src, tgt, [ds] * 3, [dt] * 3, np.zeros((2, 2), np.int64), np.zeros(2, np.int32), 0.02)
    assert not result.converged and "needs 3" in result.info["reason"]


def test_voted_pairs_need_their_levels():
    src, tgt, ds, dt, _, _ = _scene(3, n=20)
    with pytest.raises(ValueError, match="voted and fixed_by"):
        authors_ransac(src, tgt, [ds] * 3, [dt] * 3, np.zeros((5, 2), np.int64), None, 0.02)
