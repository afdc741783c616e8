"""The network's building blocks against independent, loop-based oracles."""

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gcnet import geometry
from gcnet.model.gge import EdgeConv, GGE, spatial_knn
from gcnet.model.kernel_points import KERNEL_RATIO, kernel_points
from gcnet.model.kpconv import KernelInfluence, KPConv, max_pool
from gcnet.model.layers import safe_index, segment_instance_norm


def _cloud(n, seed, scale=1.0):
    return np.random.default_rng(seed).uniform(0, scale, (n, 3)).astype(np.float32)


def test_kernel_points_fixed_centre_inside_ratio_and_spread():
    kp = kernel_points(15, 2.0)
    assert kp.shape == (15, 3)
    np.testing.assert_array_equal(kp[0], 0.0)
    radii = np.linalg.norm(kp, axis=1)
    assert radii.max() <= KERNEL_RATIO * 2.0 + 1e-5
    pair = np.linalg.norm(kp[:, None] - kp[None], axis=-1) + np.eye(15) * 1e9
    # 14 points spread over a sphere of radius 1.32: far from collapsing onto each other.
    assert pair.min() > 0.5
    np.testing.assert_array_equal(kp, kernel_points(15, 2.0))  # deterministic


@settings(max_examples=15, deadline=None)
@given(n=st.integers(5, 60), seed=st.integers(0, 10_000), c_in=st.integers(1, 5), c_out=st.integers(1, 4))
def test_kpconv_matches_loop_oracle(n, seed, c_in, c_out):
    pts = _cloud(n, seed, 0.3)
    radius, sigma = 0.12, 0.08
    nbrs = geometry.radius_neighbors(pts, pts, radius, max_neighbors=8)
    rng = np.random.default_rng(seed + 1)
    feats = rng.normal(size=(n, c_in)).astype(np.float32)
    conv = KPConv(c_in, c_out, 15)
    infl = KernelInfluence(torch.from_numpy(pts), torch.from_numpy(pts), torch.from_numpy(nbrs.astype(np.int64)),
                           radius, sigma, 15)
    got = conv(torch.from_numpy(feats), infl).detach().numpy()
    kp = kernel_points(15, radius)
    w = conv.weight.detach().numpy()
    expected = np.zeros((n, c_out))
    for i in range(n):
        for j in nbrs[i]:
            if j == n:
                continue
            for k in range(15):
                h = max(0.0, 1.0 - np.linalg.norm(pts[j] - pts[i] - kp[k]) / sigma)
                expected[i] += h * feats[j] @ w[k]
    np.testing.assert_allclose(got, expected, rtol=1e-4, atol=1e-4)


def test_max_pool_ignores_padding():
    feats = torch.tensor([[1.0], [5.0], [-3.0]])
    nbrs = torch.tensor([[2, 3, 3], [0, 1, 3]])
    pooled = max_pool(feats, safe_index(nbrs, 3))
    np.testing.assert_array_equal(pooled.numpy(), [[-3.0], [5.0]])


def test_segment_instance_norm_is_per_cloud():
    rng = np.random.default_rng(0)
    a, b = rng.normal(3, 2, (40, 4)), rng.normal(-1, 5, (25, 4))
    x = torch.tensor(np.vstack([a, b]), dtype=torch.float32)
    out = segment_instance_norm(x, [40, 25]).numpy()
    for part, ref in ((out[:40], a), (out[40:], b)):
        expected = (ref - ref.mean(0)) / np.sqrt(ref.var(0) + 1e-5)
        np.testing.assert_allclose(part, expected, rtol=1e-4, atol=1e-4)
    with pytest.raises(ValueError, match="lengths"):
        segment_instance_norm(x, [40, 20])


def test_spatial_knn_matches_brute_force_and_stays_in_cloud():
    a, b = _cloud(30, 1), _cloud(20, 2) + 0.01  # overlapping clouds: isolation matters
    coords = torch.tensor(np.vstack([a, b]))
    knn = spatial_knn(coords, [30, 20], 5).numpy()
    for start, cloud in ((0, a), (30, b)):
        d = np.linalg.norm(cloud[:, None] - cloud[None], axis=-1)
        np.fill_diagonal(d, np.inf)
        expected = np.argsort(d, axis=1, kind="stable")[:, :5] + start
        got = knn[start:start + len(cloud)]
        assert np.all((got >= start) & (got < start + len(cloud)))
        np.testing.assert_array_equal(np.sort(got, 1), np.sort(expected, 1))


def test_edgeconv_factorisation_equals_explicit_edge_features():
    torch.manual_seed(0)
    f = torch.randn(30, 6)
    knn = spatial_knn(torch.rand(30, 3), [30], 4)
    conv = EdgeConv(6, 5)
    got = conv(f, knn, [30])
    edges = torch.cat([f[knn] - f[:, None, :], f[:, None, :].expand(-1, 4, -1)], dim=2)  # (N, k, 2C)
    lin = edges @ conv.linear.weight.T
    flat = lin.reshape(-1, 5)
    normed = (flat - flat.mean(0)) / torch.sqrt(flat.var(0, unbiased=False) + 1e-5)
    expected = torch.nn.functional.leaky_relu(normed.reshape(30, 4, 5), 0.2).max(1).values
    torch.testing.assert_close(got, expected, rtol=1e-4, atol=1e-5)


def test_gge_geometric_branch_ignores_padding_entries():
    """Changing the PPF values stored in padded slots must not change the output."""
    torch.manual_seed(1)
    coords = torch.rand(12, 3)
    feats = torch.randn(12, 8)
    nbrs = torch.full((12, 6), 12, dtype=torch.long)
    for i in range(12):
        nbrs[i, : 1 + i % 5] = torch.arange(1 + i % 5)
    ppf = torch.rand(12, 6, 4)
    gge = GGE(8, knn=3)
    out = gge(coords, feats, [7, 5], nbrs, ppf)
    ppf2 = ppf.clone()
    ppf2[nbrs == 12] = 1e3
    torch.testing.assert_close(gge(coords, feats, [7, 5], nbrs, ppf2), out)
    with pytest.raises(ValueError, match="ppf"):
        gge(coords, feats, [7, 5])


@settings(max_examples=15, deadline=None)
@given(n=st.integers(1, 80), m=st.integers(1, 40), seed=st.integers(0, 10_000), c=st.integers(1, 9))
def test_native_inference_loops_equal_the_torch_ops(n, m, seed, c):
    """Without autograd the CPU takes native loops (influence, aggregation, max-pool); they
    must give what the differentiable torch formulation gives."""
    from gcnet.model.kpconv import torch_influence

    supports, queries = _cloud(n, seed, 0.3), _cloud(m, seed + 1, 0.3)
    nbrs = torch.from_numpy(geometry.radius_neighbors(queries, supports, 0.15, max_neighbors=10).astype(np.int64))
    q, s = torch.from_numpy(queries), torch.from_numpy(supports)
    infl = KernelInfluence(q, s, nbrs, 0.15, 0.1, 15)
    torch.testing.assert_close(infl.weights, torch_influence(q, s, nbrs, torch.from_numpy(kernel_points(15, 0.15)),
                                                             0.1), rtol=1e-4, atol=1e-5)
    feats = torch.randn(n, c, generator=torch.Generator().manual_seed(seed))
    conv = KPConv(c, 3, 15)
    with torch.no_grad():
        native, pooled = conv(feats, infl), max_pool(feats, infl)
    differentiable = conv(feats.requires_grad_(), infl)
    torch.testing.assert_close(native, differentiable.detach(), rtol=1e-4, atol=1e-5)
    safe = safe_index(nbrs, n)
    has_any = (nbrs < n).any(1)
    torch.testing.assert_close(pooled[has_any], feats.detach()[safe].max(1).values[has_any])
    assert torch.all(pooled[~has_any] == 0)


def test_native_loops_reject_out_of_range_indices():
    from gcnet import _native

    bad = np.array([[0, 7]], dtype=np.int64)  # 7 > N = 2
    with pytest.raises(ValueError, match="outside"):
        _native.neighbor_max(np.zeros((2, 3), np.float32), bad, 1)
    with pytest.raises(ValueError, match="outside"):
        _native.kernel_influence(np.zeros((1, 3), np.float32), np.zeros((2, 3), np.float32), bad,
                                 np.zeros((15, 3), np.float32), 0.1, 1)
