"""The network's building blocks against independent, loop-based oracles.

Every expected value here comes from numpy (float64) loops written from the definitions in the
module docstrings of ``gcnet.model`` (the authors' release): nothing calls the code under test
to produce an expectation. Each layer is checked on both of its CPU paths where it has two (the
native / in-place inference path under ``torch.no_grad`` and the differentiable torch path).
"""

import math

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from gcnet import _native
from gcnet.model import get_config
from gcnet.model import kpconv as kpconv_module
from gcnet.model.attention import CrossAttention
from gcnet.model.decoder import PyramidDecoder, decoder_stages
from gcnet.model.encoder import KPFCNNEncoder, encoder_blocks, encoder_widths
from gcnet.model.gge import GGE, GraphEncoder, PPFEncoder, _EdgeConv, ball_groups, knn_graph
from gcnet.model.kernel_points import KERNEL_RATIO, kernel_points
from gcnet.model.kpconv import INFLUENCE_EPS, KPConv, ResnetBlock, SimpleBlock, max_pool, torch_influence
from gcnet.model.layers import Unary, gather_rows, segment_instance_norm

# --------------------------------------------------------------------------------------------
# oracles (numpy float64)


def _np(t) -> np.ndarray:
    return t.detach().double().numpy() if isinstance(t, torch.Tensor) else np.asarray(t, np.float64)


def oracle_norm(x, lengths, eps=1e-5):
    """Per segment and channel: (x - mean) / sqrt(biased variance + eps)."""
    x = _np(x)
    out = np.zeros_like(x)
    start = 0
    for size in lengths:
        for c in range(x.shape[1]):
            column = x[start:start + size, c]
            if size:
                mean = column.sum() / size
                var = ((column - mean) ** 2).sum() / size
                out[start:start + size, c] = (column - mean) / math.sqrt(var + eps)
        start += size
    return out


def leaky(x, slope):
    return np.where(x >= 0, x, slope * x)


def oracle_influence(query, support, kernel_pts, sigma):
    """(P,) influences of one support point on the kernel points around one query."""
    out = np.zeros(len(kernel_pts))
    for p, kp in enumerate(_np(kernel_pts)):
        diff = _np(support) - _np(query) - kp
        out[p] = max(0.0, 1.0 - math.sqrt(float(diff @ diff) + 1e-8) / sigma)
    return out


def oracle_kpconv(queries, supports, neighbors, feats, kernel_pts, weights, sigma):
    """sum_j sum_p h_p(y_j - x) f_j W_p over the non-padding neighbours, divided by the number
    of neighbours whose feature row sums to more than 0 (at least 1)."""
    queries, supports, feats, weights = _np(queries), _np(supports), _np(feats), _np(weights)
    neighbors = np.asarray(neighbors)
    n = len(supports)
    out = np.zeros((len(queries), weights.shape[2]))
    for i in range(len(queries)):
        acc, nonempty = np.zeros(weights.shape[2]), 0
        for j in neighbors[i]:
            if j == n:
                continue
            nonempty += feats[j].sum() > 0
            h = oracle_influence(queries[i], supports[j], kernel_pts, sigma)
            for p in range(len(h)):
                acc += h[p] * (feats[j] @ weights[p])
        out[i] = acc / max(nonempty, 1)
    return out


def oracle_max_pool(feats, neighbors):
    """Max over each row's neighbours, a padding slot counting as a zero row."""
    feats = _np(feats)
    n = len(feats)
    out = np.zeros((len(neighbors), feats.shape[1]))
    for i, row in enumerate(np.asarray(neighbors)):
        candidates = [feats[j] if j < n else np.zeros(feats.shape[1]) for j in row]
        out[i] = np.max(candidates, axis=0)
    return out


def oracle_ball(coords, radius, k):
    """The first k indices (ascending) within radius of each point, padded with the first."""
    coords = _np(coords)
    groups = []
    for i in range(len(coords)):
        inside = [j for j in range(len(coords)) if ((coords[j] - coords[i]) ** 2).sum() <= radius * radius]
        row = inside[:k]
        groups.append(row + [row[0]] * (min(k, len(coords)) - len(row)))
    return np.array(groups, dtype=np.int64)


def oracle_angle(a, b):
    """The angle between two vectors (0 when either is zero)."""
    na, nb = np.linalg.norm(a), np.linalg.norm(b)
    if na == 0 or nb == 0:
        return 0.0
    return math.acos(float(np.clip(a @ b / (na * nb), -1.0, 1.0)))


def oracle_ppf_inputs(coords, normals, groups):
    """(N, K, 10): (x_i, d = x_j - x_i, angle(n_i, d), angle(n_j, d), angle(n_i, n_j), |d|)."""
    coords, normals = _np(coords), _np(normals)
    n, k = groups.shape
    out = np.zeros((n, k, 10))
    for i in range(n):
        for slot, j in enumerate(groups[i]):
            d = coords[j] - coords[i]
            out[i, slot] = [*coords[i], *d, oracle_angle(normals[i], d), oracle_angle(normals[j], d),
                            oracle_angle(normals[i], normals[j]), np.linalg.norm(d)]
    return out


def oracle_edgeconv(feats, knn, weight, slope=0.2):
    """Explicit edge features cat(f_i, f_j - f_i), a bias-free linear layer, the norm over all
    the cloud's edges, LeakyReLU, max over the neighbours."""
    feats, weight = _np(feats), _np(weight)
    n, k = knn.shape
    edges = np.zeros((n, k, 2 * feats.shape[1]))
    for i in range(n):
        for slot, j in enumerate(knn[i]):
            edges[i, slot] = np.concatenate([feats[i], feats[j] - feats[i]])
    lin = (edges @ weight.T).reshape(n * k, -1)
    return leaky(oracle_norm(lin, [n * k]), slope).reshape(n, k, -1).max(axis=1)


def oracle_graph_encoder(coords, feats, graph: GraphEncoder, knn):
    h1 = oracle_edgeconv(feats, knn, graph.edge1.linear.weight)
    h2 = oracle_edgeconv(h1, knn, graph.edge2.linear.weight)
    h = np.concatenate([_np(feats), h1, h2], axis=1) @ _np(graph.out.weight).T
    return leaky(oracle_norm(h, [len(h)]), 0.2)


def oracle_ppf_encoder(inputs, layers):
    """Three bias-free layers on the (N, K, 10) inputs, each normalised over all N K entries
    and ReLU'd, then the max over the ball."""
    n, k, _ = inputs.shape
    x = inputs.reshape(n * k, -1)
    for layer in layers:
        x = np.maximum(oracle_norm(x @ _np(layer.weight).T, [n * k]), 0.0)
    return x.reshape(n, k, -1).max(axis=1)


def oracle_linear(x, layer):
    out = _np(x) @ _np(layer.weight).T
    return out + _np(layer.bias) if layer.bias is not None else out


def oracle_unary(x, unary: Unary, lengths):
    out = oracle_linear(x, unary.linear)
    return out if unary.plain else leaky(oracle_norm(out, lengths), unary.slope)


def brute_knn(coords, k):
    coords = _np(coords)
    d = np.linalg.norm(coords[:, None] - coords[None], axis=-1)
    np.fill_diagonal(d, np.inf)
    return d, np.sort(d, axis=1)[:, :min(k, len(coords) - 1)]


# --------------------------------------------------------------------------------------------
# inputs


def _cloud(n, seed, scale=1.0):
    return np.random.default_rng(seed).uniform(0, scale, (n, 3)).astype(np.float32)


def _radius_lists(queries, supports, radius, limit):
    """(M, limit) brute-force radius neighbours, nearest first, padded with len(supports)."""
    d = np.linalg.norm(_np(queries)[:, None] - _np(supports)[None], axis=-1)
    out = np.full((len(queries), limit), len(supports), dtype=np.int64)
    for i in range(len(queries)):
        inside = [j for j in np.argsort(d[i], kind="stable") if d[i, j] <= radius][:limit]
        out[i, :len(inside)] = inside
    return out


def _random_lists(rng, m, n, k, pad_fraction=0.3):
    """(M, K) random indices with the sentinel n in random slots; the last row all padding."""
    lists = rng.integers(0, max(n, 1), (m, k))
    lists[rng.uniform(size=(m, k)) < pad_fraction] = n
    lists[-1] = n
    return lists.astype(np.int64)


def _mixed_features(rng, n, c):
    """Rows of every kind the division must tell apart: positive, negative and zero sums."""
    feats = rng.normal(size=(n, c)).astype(np.float32)
    feats[rng.uniform(size=n) < 0.2] = 0.0  # a ReLU's zero rows
    return feats


def _randomise(module: torch.nn.Module, seed: int):
    gen = torch.Generator().manual_seed(seed)
    with torch.no_grad():
        for p in module.parameters():
            if p.requires_grad:
                p.copy_(torch.randn(p.shape, generator=gen) * 0.5)
    return module


# --------------------------------------------------------------------------------------------
# kernel points and KPConv


def test_kernel_points_fixed_centre_inside_ratio_and_spread():
    kp = kernel_points(15, 2.0)
    assert kp.shape == (15, 3)
    np.testing.assert_array_equal(kp[0], 0.0)
    radii = np.linalg.norm(kp, axis=1)
    assert radii.max() <= KERNEL_RATIO * 2.0 + 1e-5
    pair = np.linalg.norm(kp[:, None] - kp[None], axis=-1) + np.eye(15) * 1e9
    assert pair.min() > 0.5  # 14 points spread over a sphere of radius 1.32, not collapsed
    np.testing.assert_array_equal(kp, kernel_points(15, 2.0))  # deterministic


def test_kpconv_owns_rotated_kernel_points_without_gradient():
    a, b = KPConv(2, 3, 0.5, 0.3, rotation_seed=0), KPConv(2, 3, 0.5, 0.3, rotation_seed=1)
    base = kernel_points(15, 0.5).astype(np.float64)
    for conv in (a, b):
        kp = _np(conv.kernel_points)
        assert isinstance(conv.kernel_points, torch.nn.Parameter) and not conv.kernel_points.requires_grad
        assert "kernel_points" in conv.state_dict() and conv.weights.shape == (15, 2, 3)
        # A rotation about z of the shared disposition: the same radii and heights.
        np.testing.assert_allclose(np.linalg.norm(kp, axis=1), np.linalg.norm(base, axis=1), atol=1e-6)
        np.testing.assert_allclose(kp[:, 2], base[:, 2], atol=1e-6)
    assert not torch.allclose(a.kernel_points, b.kernel_points)  # seeds give other rotations
    torch.testing.assert_close(KPConv(2, 3, 0.5, 0.3, rotation_seed=1).kernel_points, b.kernel_points)


@settings(max_examples=15, deadline=None)
@given(n=st.integers(1, 40), m=st.integers(1, 30), k=st.integers(1, 9), c_in=st.integers(1, 5),
       c_out=st.integers(1, 4), seed=st.integers(0, 10_000))
def test_kpconv_matches_loop_oracle(n, m, k, c_in, c_out, seed):
    """Random neighbour lists (padding anywhere, a row of padding only), features whose rows
    sum to more, less and exactly 0: every term of the definition is exercised, on both paths."""
    rng = np.random.default_rng(seed)
    radius, sigma = 0.15, 0.1
    supports, queries = _cloud(n, seed, 0.2), _cloud(m, seed + 1, 0.2)
    lists = _random_lists(rng, m, n, k)
    feats = _mixed_features(rng, n, c_in)
    conv = KPConv(c_in, c_out, radius, sigma, rotation_seed=seed)
    expected = oracle_kpconv(queries, supports, lists, feats, conv.kernel_points, conv.weights, sigma)
    args = torch.from_numpy(queries), torch.from_numpy(supports)
    with torch.no_grad():
        native = conv(*args, torch.from_numpy(feats), torch.from_numpy(lists))
    differentiable = conv(*args, torch.from_numpy(feats).requires_grad_(), torch.from_numpy(lists))
    assert differentiable.requires_grad
    for got in (native, differentiable):
        np.testing.assert_allclose(_np(got), expected, rtol=1e-4, atol=1e-5)
    assert np.all(_np(native)[-1] == 0)  # the all-padding row


def test_kpconv_eps_and_non_empty_division_on_a_hand_made_case():
    """One kernel point at the centre, three supports on the query: h = 1 - sqrt(1e-8) / sigma
    = 0.99 (not 1) with sigma = 0.01; features 1, -2, 0: the sum -0.99 is divided by 1 (one
    row sums to more than 0), not by 3."""
    conv = KPConv(1, 1, 0.02, 0.01, num_kernel_points=1)
    with torch.no_grad():
        conv.kernel_points.zero_()
        conv.weights.fill_(1.0)
    pts = torch.zeros(3, 3)
    feats = torch.tensor([[1.0], [-2.0], [0.0]])
    lists = torch.tensor([[0, 1, 2], [1, 2, 3]])  # second query: no positive row, count clamped to 1
    h = 1.0 - math.sqrt(INFLUENCE_EPS) / 0.01
    expected = np.array([[-1.0 * h], [-2.0 * h]])
    with torch.no_grad():
        np.testing.assert_allclose(_np(conv(pts[:2], pts, feats, lists)), expected, rtol=1e-6)
    np.testing.assert_allclose(_np(conv(pts[:2], pts, feats.requires_grad_(), lists)), expected, rtol=1e-6)
    two_positive = torch.tensor([[1.0], [3.0], [-2.0]])
    with torch.no_grad():
        np.testing.assert_allclose(_np(conv(pts[:1], pts, two_positive, lists[:1])), [[2.0 * h / 2]], rtol=1e-6)
    weights = torch_influence(pts[:1], pts, lists[:1], conv.kernel_points, 0.01)
    np.testing.assert_allclose(_np(weights), np.full((1, 1, 3), h), rtol=1e-6)


def test_kpconv_gradients_are_the_finite_differences():
    """The differentiable path's gradients, with respect to the features and the weights."""
    rng = np.random.default_rng(3)
    pts = torch.from_numpy(_cloud(12, 3, 0.2)).double()
    lists = torch.from_numpy(_radius_lists(pts, pts, 0.15, 6))
    feats = torch.from_numpy(rng.normal(size=(12, 2)))
    feats[feats.sum(1).abs() < 0.2] += 1.0  # no row sum near 0: the neighbour count stays put
    conv = KPConv(2, 3, 0.15, 0.1).double()

    def run(f, w):
        return torch.func.functional_call(conv, {"weights": w, "kernel_points": conv.kernel_points},
                                          (pts, pts, f, lists))

    weights = conv.weights.detach().clone()
    assert torch.autograd.gradcheck(run, (feats.requires_grad_(), weights.requires_grad_()))


def test_max_pool_counts_padding_as_a_zero_row():
    feats = torch.tensor([[-1.0, 2.0], [-5.0, 1.0], [-3.0, -4.0]])
    lists = torch.tensor([[0, 1, 2], [0, 3, 1], [3, 3, 3], [2, 2, 3]])
    expected = [[-1.0, 2.0], [0.0, 2.0], [0.0, 0.0], [0.0, 0.0]]
    np.testing.assert_array_equal(_np(oracle_max_pool(feats, lists.numpy())), expected)
    with torch.no_grad():
        np.testing.assert_array_equal(_np(max_pool(feats, lists)), expected)
    grad = max_pool(feats.clone().requires_grad_(), lists)
    assert grad.requires_grad
    np.testing.assert_array_equal(_np(grad), expected)


@settings(max_examples=15, deadline=None)
@given(n=st.integers(1, 60), m=st.integers(1, 40), k=st.integers(1, 10), c=st.integers(1, 9),
       seed=st.integers(0, 10_000))
def test_native_inference_path_equals_the_torch_path(n, m, k, c, seed):
    """Without autograd the CPU runs native loops (influence, aggregation, max-pool); the GPU
    formulation (torch_influence, gather + bmm) run on the CPU must give the same, and both
    the loop oracles' values."""
    rng = np.random.default_rng(seed)
    supports, queries = _cloud(n, seed, 0.3), _cloud(m, seed + 1, 0.3)
    lists = _radius_lists(queries, supports, 0.15, k)
    q, s, nb = torch.from_numpy(queries), torch.from_numpy(supports), torch.from_numpy(lists)
    conv = KPConv(c, 3, 0.15, 0.1, rotation_seed=seed)
    feats = torch.from_numpy(_mixed_features(rng, n, c))

    native_influence = kpconv_module.influence(q, s, nb, conv.kernel_points, 0.1)
    torch_weights = torch_influence(q, s, nb, conv.kernel_points, 0.1)
    torch.testing.assert_close(native_influence, torch_weights, rtol=1e-5, atol=1e-6)
    i, j = rng.integers(0, m), rng.integers(0, k)
    if lists[i, j] < n:
        np.testing.assert_allclose(_np(torch_weights[i, :, j]),
                                   oracle_influence(queries[i], supports[lists[i, j]], conv.kernel_points, 0.1),
                                   atol=1e-6)
    else:
        assert torch.all(torch_weights[i, :, j] == 0) and torch.all(native_influence[i, :, j] == 0)

    with torch.no_grad():
        native, pooled = conv(q, s, feats, nb), max_pool(feats, nb)
    with pytest.MonkeyPatch.context() as patch:
        # Every tensor on the CPU, the GPU's formulation: influences in torch ops, gather + bmm.
        patch.setattr(kpconv_module, "influence", kpconv_module.torch_influence)
        differentiable = conv(q, s, feats.clone().requires_grad_(), nb)
        pooled_torch = max_pool(feats.clone().requires_grad_(), nb)
    assert differentiable.requires_grad and pooled_torch.requires_grad
    torch.testing.assert_close(native, differentiable.detach(), rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(pooled, pooled_torch.detach())
    np.testing.assert_allclose(_np(pooled), oracle_max_pool(feats, lists), atol=0)


def test_native_loops_reject_out_of_range_indices():
    for bad in (np.array([[0, 7]], dtype=np.int64), np.array([[-1, 0]], dtype=np.int64)):  # N = 2
        with pytest.raises(ValueError, match="outside"):
            _native.neighbor_max(np.zeros((2, 3), np.float32), bad, 1)
        with pytest.raises(ValueError, match="outside"):
            _native.kernel_influence(np.zeros((1, 3), np.float32), np.zeros((2, 3), np.float32), bad,
                                     np.zeros((15, 3), np.float32), 0.1, 1)
        with pytest.raises(ValueError, match="outside"):
            _native.kernel_aggregate(np.zeros((2, 3), np.float32), bad, np.zeros((1, 15, 2), np.float32), 1)
    with pytest.raises(ValueError, match="sigma"):
        _native.kernel_influence(np.zeros((1, 3), np.float32), np.zeros((2, 3), np.float32),
                                 np.zeros((1, 2), np.int64), np.zeros((15, 3), np.float32), 0.0, 1)
    with pytest.raises(ValueError, match="eps"):
        _native.kernel_influence(np.zeros((1, 3), np.float32), np.zeros((2, 3), np.float32),
                                 np.zeros((1, 2), np.int64), np.zeros((15, 3), np.float32), 0.1, 1, eps=-1.0)
    conv = KPConv(3, 2, 0.1, 0.1)
    with torch.no_grad(), pytest.raises(ValueError, match="support features"):
        conv(torch.zeros(1, 3), torch.zeros(2, 3), torch.zeros(3, 3), torch.zeros((1, 2), dtype=torch.int64))
    with torch.no_grad(), pytest.raises(ValueError, match="outside"):
        conv(torch.zeros(1, 3), torch.zeros(2, 3), torch.zeros(2, 3), torch.tensor([[0, 5]]))


# --------------------------------------------------------------------------------------------
# KP-FCNN blocks


def oracle_resnet_block(block: ResnetBlock, feats, queries, supports, lists, in_lengths, out_lengths):
    x = feats
    if block.reduce is not None:
        x = oracle_unary(x, block.reduce, in_lengths)
    conv = block.conv
    x = oracle_kpconv(queries, supports, lists, x, conv.kernel_points, conv.weights, conv.sigma)
    x = leaky(oracle_norm(x, out_lengths), 0.1)
    x = oracle_norm(oracle_linear(x, block.expand), out_lengths)
    skip = oracle_max_pool(feats, lists) if block.strided else _np(feats)
    if block.shortcut is not None:
        skip = oracle_norm(oracle_linear(skip, block.shortcut), out_lengths)
    return leaky(x + skip, 0.1)


@pytest.mark.parametrize("in_dim,out_dim,strided", [(8, 16, False), (16, 16, True), (16, 16, False), (4, 16, True)])
def test_resnet_block_is_its_definition(in_dim, out_dim, strided):
    """Unary (when the widths differ from out/4), KPConv + norm + LeakyReLU, expand + norm,
    shortcut (max-pool when strided, linear + norm when the widths differ), LeakyReLU(0.1)."""
    rng = np.random.default_rng(in_dim + strided)
    supports = _cloud(40, 1, 0.3)
    queries = supports[::3] if strided else supports
    lists = _radius_lists(queries, supports, 0.12, 8)
    in_lengths, out_lengths = [25, 15], ([9, 5] if strided else [25, 15])
    block = _randomise(ResnetBlock(in_dim, out_dim, 0.12, 0.08, strided=strided, rotation_seed=2), 5)
    assert (block.reduce is None) == (in_dim == out_dim // 4)
    assert (block.shortcut is None) == (in_dim == out_dim)
    feats = rng.normal(size=(40, in_dim)).astype(np.float32)
    expected = oracle_resnet_block(block, feats, queries, supports, lists, in_lengths, out_lengths)
    args = (torch.from_numpy(queries), torch.from_numpy(supports), torch.from_numpy(lists), in_lengths, out_lengths)
    with torch.no_grad():
        fast = block(torch.from_numpy(feats), *args)
    slow = block(torch.from_numpy(feats).requires_grad_(), *args)
    for got in (fast, slow):
        np.testing.assert_allclose(_np(got), expected, rtol=1e-3, atol=1e-4)


def test_simple_block_is_kpconv_norm_leaky_relu():
    pts = _cloud(30, 4, 0.3)
    lists = _radius_lists(pts, pts, 0.12, 8)
    block = _randomise(SimpleBlock(1, 8, 0.12, 0.08), 1)
    feats = np.ones((30, 1), np.float32)
    conv = oracle_kpconv(pts, pts, lists, feats, block.conv.kernel_points, block.conv.weights, 0.08)
    expected = leaky(oracle_norm(conv, [30]), 0.1)
    with torch.no_grad():
        got = block(torch.from_numpy(feats), torch.from_numpy(pts), torch.from_numpy(pts), torch.from_numpy(lists), [30])
    np.testing.assert_allclose(_np(got), expected, rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize("name", ["3dmatch", "mvp"])
def test_encoder_follows_the_block_list(name):
    """Block by block: the widths of the release (3DMatch 64, 128 | 128, 256, 256 | ...), each
    level's radius and kernel extent, strided blocks keeping the width and opening a level."""
    config = get_config(name)
    encoder = KPFCNNEncoder(config)
    names = encoder_blocks(config)
    assert names == config.blocks[: config.blocks.index("nearest_upsample")]
    assert encoder_widths(config) == [config.network.first_feats * 2**l for l in range(config.inputs.num_levels)]
    level, width, running = 0, config.network.first_feats, 1
    for index, (block_name, block) in enumerate(zip(names, encoder.blocks)):
        voxel = config.inputs.first_voxel * 2**level
        assert encoder.levels[index] == level
        assert block.conv.radius == pytest.approx(voxel * config.inputs.conv_radius)
        assert block.conv.sigma == pytest.approx(voxel * config.network.kp_extent)
        radii = block.conv.kernel_points.norm(dim=1)
        assert float(radii.max()) == pytest.approx(KERNEL_RATIO * voxel * config.inputs.conv_radius, rel=1e-5)
        if block_name == "simple":
            assert isinstance(block, SimpleBlock) and (block.conv.in_dim, block.conv.out_dim) == (1, width // 2)
            running = width // 2
        else:
            assert isinstance(block, ResnetBlock) and block.strided == (block_name == "resnetb_strided")
            assert (block.expand.out_features, block.conv.in_dim) == (width, width // 4)
            in_dim = block.reduce.linear.in_features if block.reduce is not None else block.conv.in_dim
            assert in_dim == running
            running = width
        if block_name == "resnetb_strided":
            level, width = level + 1, width * 2
    if name == "3dmatch":
        outs = [b.conv.out_dim if isinstance(b, SimpleBlock) else b.expand.out_features for b in encoder.blocks]
        assert outs == [64, 128, 128, 256, 256, 256, 512, 512, 512, 1024, 1024]


# --------------------------------------------------------------------------------------------
# the pyramid hierarchy decoder


def test_decoder_widths_are_the_releases():
    config = get_config("3dmatch")
    assert decoder_stages(config.blocks) == [["unary"], ["unary"], ["last_unary"]]
    decoder = PyramidDecoder(config.blocks, config.network.gnn_feats + 2, encoder_widths(config),
                             config.network.final_feats)

    def shapes(branch):
        return [(u.linear.in_features, u.linear.out_features, u.plain) for u in decoder.branches[branch].steps]

    assert shapes("h") == [(770, 129, False), (385, 64, False), (192, 34, True)]
    assert shapes("m") == [(512, 129, False), (385, 64, False), (192, 32, True)]
    assert shapes("l") == [(256, 64, False), (192, 32, True)]
    assert all(decoder.branches[b].steps[-1].linear.bias is not None for b in "hml")
    assert all(u.linear.bias is None for b in "hml" for u in decoder.branches[b].steps[:-1])
    with pytest.raises(ValueError, match="upsamplings"):
        PyramidDecoder(config.blocks, 258, encoder_widths(config)[:3], 32)


def oracle_branch(branch, start, from_skip, coarse, skips, upsampling, lengths):
    """Stage s: level c - s - 1; upsample (nearest coarser row) and concatenate the skip (or
    the skip alone at a skip-started branch's first stage), then the stage's unaries."""
    coarsest = len(skips) - 1
    steps = iter(branch.steps)
    x = _np(coarse) if coarse is not None else None
    for s, size in enumerate(branch.stage_sizes, start=start):
        level = coarsest - s - 1
        skip = _np(skips[level])
        if s == start and from_skip:
            x = skip
        else:
            up = np.stack([x[upsampling[level][i, 0]] for i in range(len(skip))])
            x = np.concatenate([up, skip], axis=1)
        for _ in range(size):
            x = oracle_unary(x, next(steps), lengths[level])
    return x


@pytest.mark.parametrize("branches", [("h", "m", "l"), ("h",)])
def test_decoder_branches_are_their_definition(branches):
    config = get_config("tiny")
    widths = encoder_widths(config)
    decoder = _randomise(PyramidDecoder(config.blocks, 10, widths, 6, branches=branches), 2)
    rng = np.random.default_rng(0)
    sizes = [[30, 20], [14, 10], [7, 5], [3, 3]]
    skips = [torch.from_numpy(rng.normal(size=(sum(s), w)).astype(np.float32)) for s, w in zip(sizes, widths)]
    upsampling = [torch.from_numpy(np.concatenate([rng.integers(0, a, (b, 1)), rng.integers(0, c, (d, 1)) + a]))
                  for (b, d), (a, c) in zip(sizes[:-1], sizes[1:])]  # each cloud's rows into its own
    coarse = torch.from_numpy(rng.normal(size=(6, 10)).astype(np.float32))
    with torch.no_grad():
        fast = decoder(coarse, skips, upsampling, sizes)
    slow = decoder(coarse.requires_grad_(), skips, upsampling, sizes)
    lists = [u.numpy() for u in upsampling]
    h = oracle_branch(decoder.branches["h"], 0, False, coarse, skips, lists, sizes)
    expected = {"raw_h": h}
    if "m" in branches:
        expected["raw_m"] = oracle_branch(decoder.branches["m"], 0, True, None, skips, lists, sizes)
        expected["raw_l"] = oracle_branch(decoder.branches["l"], 1, True, None, skips, lists, sizes)
    else:
        assert set(decoder.branches) == {"h"}
        expected["raw_m"] = expected["raw_l"] = h[:, :6]
    assert h.shape == (50, 8)
    for out in (fast, slow):
        assert set(out) == set(expected)
        for key, value in expected.items():
            np.testing.assert_allclose(_np(out[key]), value, rtol=1e-4, atol=1e-4)


# --------------------------------------------------------------------------------------------
# shared layers


@settings(max_examples=25, deadline=None)
@given(sizes=st.lists(st.integers(0, 12), min_size=1, max_size=4), c=st.integers(1, 5),
       slope=st.sampled_from([None, 0.0, 0.1, 0.2]), seed=st.integers(0, 10_000))
def test_segment_instance_norm_matches_numpy(sizes, c, slope, seed):
    """Every segment on its own (a one-row segment normalises to 0, an empty one is skipped),
    in place under no_grad and out of place with autograd."""
    rng = np.random.default_rng(seed)
    x = rng.normal(rng.uniform(-3, 3, c), rng.uniform(0.1, 4, c), (sum(sizes), c)).astype(np.float32)
    expected = oracle_norm(x, sizes)
    if slope is not None:
        expected = leaky(expected, slope)
    with torch.no_grad():
        inplace = torch.from_numpy(x.copy())
        got_inplace = segment_instance_norm(inplace, sizes, inplace=True, slope=slope)
    got_plain = segment_instance_norm(torch.from_numpy(x), sizes, slope=slope)
    got_grad = segment_instance_norm(torch.from_numpy(x).requires_grad_(), sizes, inplace=True, slope=slope)
    for got in (got_inplace, got_plain, got_grad):
        np.testing.assert_allclose(_np(got), expected, rtol=1e-4, atol=1e-4)
    assert got_grad.requires_grad


def test_segment_instance_norm_rejects_lengths_that_do_not_cover_the_rows():
    with pytest.raises(ValueError, match="lengths"):
        segment_instance_norm(torch.zeros(5, 2), [3, 1])


def test_unary_and_gather_rows():
    torch.manual_seed(0)
    x = torch.randn(12, 3)
    unary, plain = Unary(3, 4), Unary(3, 4, plain=True)
    assert unary.linear.bias is None and plain.linear.bias is not None
    np.testing.assert_allclose(_np(unary(x, [7, 5])), leaky(oracle_norm(oracle_linear(x, unary.linear), [7, 5]), 0.1),
                               rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(_np(plain(x, [7, 5])), oracle_linear(x, plain.linear), rtol=1e-5, atol=1e-6)
    rows = torch.tensor([[2, 12], [12, 12]])
    gathered = gather_rows(x, rows, fill=-7.0)
    torch.testing.assert_close(gathered[0, 0], x[2])
    assert torch.all(gathered[0, 1] == -7.0) and torch.all(gathered[1] == -7.0)


# --------------------------------------------------------------------------------------------
# geometry-guided encoding


def _grid_cloud(seed, n):
    """Multiples of 1/4: squared distances are multiples of 1/16, so a radius^2 at an odd
    multiple of 1/32 has no point on the ball's surface (float32 cannot tip a decision)."""
    rng = np.random.default_rng(seed)
    return (rng.integers(0, 6, (n, 3)) / 4.0).astype(np.float32)


@settings(max_examples=20, deadline=None)
@given(n=st.integers(1, 60), k=st.integers(1, 20), radius_step=st.integers(0, 12), seed=st.integers(0, 10_000))
def test_ball_groups_match_brute_force(n, k, radius_step, seed):
    coords = _grid_cloud(seed, n)  # duplicates included
    radius = math.sqrt((2 * radius_step + 1) / 32.0)
    got = ball_groups(torch.from_numpy(coords), radius, k).numpy()
    expected = oracle_ball(coords, radius, k)
    assert got.shape == (n, min(k, n))
    np.testing.assert_array_equal(got, expected)


@settings(max_examples=20, deadline=None)
@given(n=st.integers(2, 50), k=st.integers(1, 12), seed=st.integers(0, 10_000))
def test_knn_graph_matches_brute_force(n, k, seed):
    """The k nearest other points, nearest first (compared by distance: exact ties cannot
    decide an order the oracle could predict)."""
    coords = _cloud(n, seed)
    got = knn_graph(torch.from_numpy(coords), k).numpy()
    d, nearest = brute_knn(coords, k)
    assert got.shape == (n, min(k, n - 1))
    rows = np.arange(n)[:, None]
    assert np.all(got != rows)
    assert all(len(set(row)) == len(row) for row in got)
    np.testing.assert_allclose(d[rows, got], nearest, rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("grad", [False, True])
def test_edgeconv_factorisation_equals_explicit_edge_features(grad):
    torch.manual_seed(0)
    feats = torch.randn(30, 6)
    coords = torch.from_numpy(_cloud(30, 7))
    knn = knn_graph(coords, 4)
    conv = _EdgeConv(6, 5)
    expected = oracle_edgeconv(feats, knn.numpy(), conv.linear.weight)
    with torch.set_grad_enabled(grad):
        got = conv(feats.clone().requires_grad_(grad), knn)
    assert got.requires_grad == grad
    np.testing.assert_allclose(_np(got), expected, rtol=1e-4, atol=1e-5)


def _ppf_scene(seed, n=40, duplicate=True):
    rng = np.random.default_rng(seed)
    coords = rng.uniform(0, 1, (n, 3)).astype(np.float32)
    if duplicate:  # a zero d between two different points
        coords[1] = coords[0]
    normals = rng.normal(size=(n, 3)) * rng.uniform(0.2, 1.0, (n, 1))  # unnormalised, as the pipeline's
    # z > 0: an angle with the zero vector (the point itself, padding) is atan2(0, +0) = 0
    # (atan2(0, -0) would give pi for a normal with three negative components).
    normals[:, 2] = np.abs(normals[:, 2]) + 0.05
    normals[5] = [1.0, 0.0, 0.0]
    normals[6] = [-1.0, 0.0, 0.0]  # anti-parallel normals: an angle of pi
    return coords, normals.astype(np.float32)


def test_ppf_encoder_inputs_and_output_are_their_definition():
    coords, normals = _ppf_scene(0)
    encoder = _randomise(PPFEncoder([8, 16, 8], k=6, radius=0.35), 3)
    seen = {}
    encoder.layers[0].register_forward_pre_hook(lambda module, args: seen.setdefault("x", args[0].detach().clone()))
    got = encoder(torch.from_numpy(coords), torch.from_numpy(normals))
    groups = oracle_ball(coords, 0.35, 6)
    sizes = [sum(((coords - c) ** 2).sum(1) <= 0.35**2) for c in coords.astype(np.float64)]
    assert min(sizes) < 6 < max(sizes)  # padded balls and truncated balls both occur
    inputs = oracle_ppf_inputs(coords, normals, groups)
    np.testing.assert_allclose(_np(seen["x"]).reshape(40, 6, 10), inputs, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(_np(got), oracle_ppf_encoder(inputs, encoder.layers), rtol=1e-4, atol=1e-4)
    assert all(layer.bias is None for layer in encoder.layers) and encoder.layers[0].in_features == 10


@pytest.mark.parametrize("bottleneck", [False, True])
def test_gge_is_graph_and_ppf_encoders_fused(bottleneck):
    """GGE = two biased fuse layers (norm + LeakyReLU 0.2) on cat(G, H); without the geometric
    branch it is H alone."""
    # No duplicate point here: a point and its copy tie for "nearest", and the k-nearest graph
    # (the release's: k + 1 nearest, the first dropped) may then keep the point itself.
    coords, normals = _ppf_scene(1, 30, duplicate=False)
    feats = np.random.default_rng(1).normal(size=(30, 8)).astype(np.float32)
    gge = _randomise(GGE(8, knn=4, ppf_k=5, ppf_radius=0.4, bottleneck=bottleneck), 4)
    widths = [layer.out_features for layer in gge.ppf.layers]
    assert widths == ([4, 8, 4] if bottleneck else [8, 16, 8])
    assert gge.fuse1.bias is not None and gge.fuse2.bias is not None and gge.fuse2.out_features == 8
    knn = brute_knn(coords, 4)[0].argsort(axis=1, kind="stable")[:, :4]
    h = oracle_graph_encoder(coords, feats, gge.graph, knn)
    g = oracle_ppf_encoder(oracle_ppf_inputs(coords, normals, oracle_ball(coords, 0.4, 5)), gge.ppf.layers)
    x = leaky(oracle_norm(oracle_linear(np.concatenate([g, h], 1), gge.fuse1), [30]), 0.2)
    expected = leaky(oracle_norm(oracle_linear(x, gge.fuse2), [30]), 0.2)
    args = torch.from_numpy(coords), torch.from_numpy(feats)
    with torch.no_grad():
        fast = gge(*args, torch.from_numpy(normals))
    slow = gge(args[0], args[1].clone().requires_grad_(), torch.from_numpy(normals))
    for got in (fast, slow):
        np.testing.assert_allclose(_np(got), expected, rtol=1e-3, atol=1e-4)
    with pytest.raises(ValueError, match="normals"):
        gge(*args)
    plain = GGE(8, knn=4, geometric=False)
    plain.graph.load_state_dict(gge.graph.state_dict())
    assert not hasattr(plain, "ppf")
    with torch.no_grad():
        np.testing.assert_allclose(_np(plain(*args)), h, rtol=1e-3, atol=1e-4)


# --------------------------------------------------------------------------------------------
# cross-attention


def oracle_message(att: CrossAttention, x, y, heads_of=lambda c, h, d: c % h):
    """P(concat over heads of softmax(q k^T / sqrt(D/H)) v), head of channel c = c mod H, then
    MLP(cat(x, message)) with a norm over x's rows and a ReLU between the two layers."""
    x, y = _np(x), _np(y)
    q, k, v = oracle_linear(x, att.q), oracle_linear(y, att.k), oracle_linear(y, att.v)
    d, h = att.dim, att.heads
    merged = np.zeros_like(q)
    for head in range(h):
        channels = [c for c in range(d) if heads_of(c, h, d) == head]
        for i in range(len(x)):
            scores = np.array([q[i, channels] @ k[j, channels] for j in range(len(y))]) / math.sqrt(d / h)
            weights = np.exp(scores - scores.max())
            weights /= weights.sum()
            merged[i, channels] = sum(w * v[j, channels] for j, w in enumerate(weights))
    message = oracle_linear(merged, att.project)
    hidden = np.maximum(oracle_norm(oracle_linear(np.concatenate([x, message], 1), att.mlp_in), [len(x)]), 0.0)
    return oracle_linear(hidden, att.mlp_out)


def test_cross_attention_projections_start_as_independent_copies():
    att = CrossAttention(8, 2)
    for copy in (att.q, att.k, att.v):
        torch.testing.assert_close(copy.weight, att.project.weight)
        torch.testing.assert_close(copy.bias, att.project.bias)
        assert copy.weight.data_ptr() != att.project.weight.data_ptr()
    with torch.no_grad():
        att.q.weight.add_(1.0)
    assert not torch.allclose(att.q.weight, att.project.weight)
    assert (att.mlp_in.in_features, att.mlp_in.out_features, att.mlp_out.out_features) == (16, 16, 8)
    with pytest.raises(ValueError, match="divisible"):
        CrossAttention(10, 4)


@pytest.mark.parametrize("dim,heads", [(8, 4), (12, 3), (6, 1)])
def test_cross_attention_message_is_per_head_softmax_with_interleaved_heads(dim, heads):
    att = _randomise(CrossAttention(dim, heads), dim + heads)  # q, k, v and P all different
    gen = torch.Generator().manual_seed(1)
    x, y = torch.randn(7, dim, generator=gen), torch.randn(5, dim, generator=gen)
    expected = oracle_message(att, x, y)
    with torch.no_grad():
        fast = att.message(x, y)
    slow = att.message(x.clone().requires_grad_(), y)
    for got in (fast, slow):
        np.testing.assert_allclose(_np(got), expected, rtol=1e-4, atol=1e-5)
    if heads > 1:  # the layout matters: contiguous blocks of channels per head give another answer
        blocks = oracle_message(att, x, y, heads_of=lambda c, h, d: c // (d // h))
        assert np.abs(blocks - expected).max() > 1e-3


def test_cross_attention_forward_updates_x_then_y_from_the_new_x():
    att = _randomise(CrossAttention(8, 4), 9)
    gen = torch.Generator().manual_seed(2)
    x, y = torch.randn(6, 8, generator=gen), torch.randn(4, 8, generator=gen)
    new_x = _np(x) + oracle_message(att, x, y)
    new_y = _np(y) + oracle_message(att, y, torch.from_numpy(new_x))
    with torch.no_grad():
        got_x, got_y = att(x, y)
    np.testing.assert_allclose(_np(got_x), new_x, rtol=1e-4, atol=1e-5)
    np.testing.assert_allclose(_np(got_y), new_y, rtol=1e-4, atol=1e-4)
