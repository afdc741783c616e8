"""Tests for gcnet.model.loss (the paper's loss) against independent numpy / python-loop oracles.

Every expected value comes from the oracles in this file (float64, explicit loops, no gcnet
code) or from a hand computation. Batches are built here as plain dicts with the keys of
docs/model_interfaces.md; nothing depends on gcnet.model.inputs.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

torch = pytest.importorskip("torch")

from gcnet.model.config import get_config
from gcnet.model.loss import (
    GCNetLoss,
    balanced_bce_with_logits,
    circle_loss,
    descriptor_distances,
    feature_match_recall,
    feature_nearest,
    overlap_labels,
    saliency_labels,
)
from registration_oracles import random_rotation

KEYS = ("loss", "circle_h", "circle_m", "circle_l", "overlap", "saliency", "recall_h", "recall_m", "recall_l")
CIRCLE = dict(pos_radius=0.0375, safe_radius=0.1, pos_margin=0.1, neg_margin=1.4, log_scale=16.0)


# --------------------------------------------------------------------------------------------
# oracles: float64, python loops


def _softplus(x: float) -> float:
    return x + math.log1p(math.exp(-x)) if x > 0 else math.log1p(math.exp(x))


def _lse(values) -> float:
    m = max(values)
    return m + math.log(sum(math.exp(v - m) for v in values))


def oracle_circle(coord, feat, pos_radius, safe_radius, pos_margin, neg_margin, log_scale, frozen=None):
    """Circle loss by loops; ``frozen=(a_p, a_n)`` fixes the weights (to differentiate
    numerically with the weights held constant, as the detached weights of the module are)."""
    coord = np.asarray(coord, dtype=np.float64)
    feat = np.asarray(feat, dtype=np.float64)
    n, m = coord.shape
    if frozen is None:
        a_p = np.maximum(feat - pos_margin, 0.0)
        a_n = np.maximum(neg_margin - feat, 0.0)
    else:
        a_p, a_n = frozen

    def line_loss(cells):
        pos = [log_scale * a_p[i, j] * (feat[i, j] - pos_margin) for i, j in cells if coord[i, j] < pos_radius]
        neg = [log_scale * a_n[i, j] * (neg_margin - feat[i, j]) for i, j in cells if coord[i, j] > safe_radius]
        if not pos or not neg:
            return None
        return _softplus(_lse(pos) + _lse(neg)) / log_scale

    rows = [line_loss([(i, j) for j in range(m)]) for i in range(n)]
    cols = [line_loss([(i, j) for i in range(n)]) for j in range(m)]
    parts = []
    for losses in (rows, cols):
        valid = [v for v in losses if v is not None]
        if valid:
            parts.append(sum(valid) / len(valid))
    return sum(parts) / len(parts) if parts else 0.0


def oracle_recall(coord, feat, pos_radius):
    hits, total = 0, 0
    for i in range(coord.shape[0]):
        if not any(coord[i, j] < pos_radius for j in range(coord.shape[1])):
            continue
        total += 1
        best = min(range(coord.shape[1]), key=lambda j: feat[i, j])
        hits += coord[i, best] < pos_radius
    return hits / total if total else 0.0


def oracle_balanced_bce(logits, labels):
    logits = [float(v) for v in logits]
    labels = [float(v) for v in labels]
    if not logits:
        return 0.0
    ratio = sum(labels) / len(labels)
    total = 0.0
    for x, y in zip(logits, labels):
        bce = y * _softplus(-x) + (1 - y) * _softplus(x)
        total += ((1 - ratio) if y > 0.5 else ratio) * bce
    return total / len(logits)


def oracle_overlap(src_in_tgt, tgt, radius):
    """Brute force: label, and the nearest distance (to tell boundary cases)."""
    def one_side(a, b):
        dist = np.array([min((np.linalg.norm(p - q) for q in b), default=np.inf) for p in a])
        return dist <= radius, dist

    return one_side(src_in_tgt, tgt), one_side(tgt, src_in_tgt)


def oracle_saliency(src_in_tgt, tgt, f_src, f_tgt, src_ov, tgt_ov, radius):
    def one_side(q_pts, s_pts, q_f, s_f, q_ov, s_ov):
        s_rows = [j for j in range(len(s_pts)) if s_ov[j]]
        out = []
        for i in range(len(q_pts)):
            if not q_ov[i]:
                continue
            if not s_rows:
                out.append(False)
                continue
            best = min(s_rows, key=lambda j: np.linalg.norm(q_f[i] - s_f[j]))
            out.append(bool(np.linalg.norm(q_pts[i] - s_pts[best]) < radius))
        return np.array(out, dtype=bool)

    return (one_side(src_in_tgt, tgt, f_src, f_tgt, src_ov, tgt_ov),
            one_side(tgt, src_in_tgt, f_tgt, f_src, tgt_ov, src_ov))


def oracle_forward(out, batch, config, use_saliency, corr=None):
    """The whole loss by loops from numpy copies of (out, batch)."""
    pts = batch["points"][0].numpy().astype(np.float64)
    n_s, n_t = (int(v) for v in batch["lengths"][0])
    T = batch["T_target_source"].numpy().astype(np.float64)
    src = np.array([T[:3, :3] @ p + T[:3, 3] for p in pts[:n_s]]).reshape(-1, 3)
    tgt = pts[n_s:]
    corr = batch["correspondences"].numpy() if corr is None else corr
    res = {}
    coord = np.array([[np.linalg.norm(src[i] - tgt[j]) for _, j in corr] for i, _ in corr])
    coord = coord.reshape(len(corr), len(corr))
    for level in "hml":
        f = out[f"feats_{level}"].detach().numpy().astype(np.float64)
        feat = np.array([[np.linalg.norm(f[i] - f[n_s + j]) for _, j in corr] for i, _ in corr]).reshape(coord.shape)
        res[f"circle_{level}"] = oracle_circle(coord, feat, config.loss.pos_radius, config.loss.safe_radius,
                                               config.loss.pos_margin, config.loss.neg_margin, config.loss.log_scale)
        res[f"recall_{level}"] = oracle_recall(coord, feat, config.loss.pos_radius)
    (src_ov, _), (tgt_ov, _) = oracle_overlap(src, tgt, config.loss.overlap_radius)
    ov_logits = out["overlap_logits"].detach().numpy()
    res["overlap"] = oracle_balanced_bce(ov_logits, np.concatenate([src_ov, tgt_ov]))
    fh = out["feats_h"].detach().numpy().astype(np.float64)
    s_lab, t_lab = oracle_saliency(src, tgt, fh[:n_s], fh[n_s:], src_ov, tgt_ov, config.loss.matchability_radius)
    sal_logits = out["saliency_logits"].detach().numpy()
    rows = [i for i in range(n_s) if src_ov[i]] + [n_s + j for j in range(n_t) if tgt_ov[j]]
    res["saliency"] = oracle_balanced_bce(sal_logits[rows], np.concatenate([s_lab, t_lab]))
    res["loss"] = res["circle_h"] + res["circle_m"] + res["circle_l"] + res["overlap"]
    if use_saliency:
        res["loss"] += res["saliency"]
    return res


# --------------------------------------------------------------------------------------------
# synthetic batches


def brute_correspondences(src_in_tgt, tgt, radius):
    return np.array([(i, j) for i in range(len(src_in_tgt)) for j in range(len(tgt))
                     if np.linalg.norm(src_in_tgt[i] - tgt[j]) < radius], dtype=np.int64).reshape(-1, 2)


def make_pair(rng, n_s=60, n_overlap=30, n_extra=20, span=0.4, noise=0.004, pos_radius=0.0375, T=None,
              far=False):
    """A source cloud, a target holding noisy copies of some source points plus other points,
    the ground-truth T_target_source and the brute-force correspondences."""
    if T is None:
        T = np.eye(4)
        T[:3, :3] = random_rotation(rng)
        T[:3, 3] = rng.normal(size=3)
    src = rng.uniform(0, span, (n_s, 3)).astype(np.float32)
    src64 = src.astype(np.float64)
    copies = src64[:n_overlap] + rng.uniform(-noise, noise, (n_overlap, 3))
    extra = rng.uniform(0, span, (n_extra, 3)) + (10.0 if far else 0.0)
    tgt_in_src = np.concatenate([copies, extra]).reshape(-1, 3)
    tgt = (tgt_in_src @ T[:3, :3].T + T[:3, 3]).astype(np.float32)
    T32 = T.astype(np.float32)
    src_in_tgt = src64 @ T32[:3, :3].astype(np.float64).T + T32[:3, 3].astype(np.float64)
    corr = brute_correspondences(src_in_tgt, tgt.astype(np.float64), pos_radius)
    return src, tgt, T32, corr


def make_batch(src, tgt, T, corr):
    return {
        "points": [torch.from_numpy(np.concatenate([src, tgt]).reshape(-1, 3).astype(np.float32))],
        "lengths": [torch.tensor([len(src), len(tgt)], dtype=torch.int64)],
        "T_target_source": torch.from_numpy(np.asarray(T, dtype=np.float32)),
        "correspondences": torch.from_numpy(np.asarray(corr, dtype=np.int64).reshape(-1, 2)),
    }


def make_output(rng, n, dim=8, dtype=torch.float64):
    out = {}
    for level in "hml":
        f = torch.from_numpy(rng.normal(size=(n, dim))).to(dtype)
        out[f"feats_{level}"] = torch.nn.functional.normalize(f, dim=1).detach().requires_grad_()
    out["overlap_logits"] = torch.from_numpy(rng.normal(size=n)).to(dtype).requires_grad_()
    out["saliency_logits"] = torch.from_numpy(rng.normal(size=n)).to(dtype).requires_grad_()
    return out


def config(**changes):
    return get_config("tiny", **changes)


def assert_matches_oracle(res, expected, rtol=1e-9, atol=1e-10):
    assert list(res) == list(KEYS)
    for key in KEYS:
        assert res[key].ndim == 0, key
        assert res[key].item() == pytest.approx(expected[key], rel=rtol, abs=atol), key


def backward_and_check_grads(res, out):
    res["loss"].backward()
    for key, t in out.items():
        assert t.grad is not None, f"no gradient reached output[{key!r}]"
        assert torch.isfinite(t.grad).all(), key


# --------------------------------------------------------------------------------------------
# circle loss


@st.composite
def circle_problem(draw):
    n = draw(st.integers(1, 9))
    m = draw(st.integers(1, 9))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    # coordinate distances drawn from three bands: positive, ignored, negative
    band = rng.integers(0, 3, (n, m))
    coord = np.where(band == 0, rng.uniform(0, 0.037, (n, m)),
                     np.where(band == 1, rng.uniform(0.038, 0.099, (n, m)), rng.uniform(0.101, 2.0, (n, m))))
    feat = rng.uniform(0.0, 2.0, (n, m))
    return coord, feat


@given(circle_problem())
def test_circle_loss_matches_loop_oracle(problem):
    coord, feat = problem
    got = circle_loss(torch.from_numpy(coord), torch.from_numpy(feat), **CIRCLE)
    assert got.item() == pytest.approx(oracle_circle(coord, feat, **CIRCLE), rel=1e-10, abs=1e-12)


@given(circle_problem())
def test_circle_loss_gradient_treats_weights_as_constants(problem):
    coord, feat = problem
    d = torch.from_numpy(feat).requires_grad_()
    loss = circle_loss(torch.from_numpy(coord), d, **CIRCLE)
    loss.backward()
    frozen = (np.maximum(feat - CIRCLE["pos_margin"], 0), np.maximum(CIRCLE["neg_margin"] - feat, 0))
    h = 1e-6
    numeric = np.zeros_like(feat)
    for i in range(feat.shape[0]):
        for j in range(feat.shape[1]):
            plus, minus = feat.copy(), feat.copy()
            plus[i, j] += h
            minus[i, j] -= h
            numeric[i, j] = (oracle_circle(coord, plus, **CIRCLE, frozen=frozen)
                             - oracle_circle(coord, minus, **CIRCLE, frozen=frozen)) / (2 * h)
    np.testing.assert_allclose(d.grad.numpy(), numeric, rtol=1e-5, atol=1e-6)


def test_circle_loss_hand_example():
    # one row, one positive at d = 0.5 and one negative at d = 1.0; one valid column each way
    coord = torch.tensor([[0.0, 1.0]], dtype=torch.float64)
    feat = torch.tensor([[0.5, 1.0]], dtype=torch.float64)
    g = 16.0
    pos = g * 0.4 * 0.4  # a_p (d - dp), a_p = 0.4
    neg = g * 0.4 * 0.4  # a_n (dn - d), a_n = 0.4
    row = _softplus(pos + neg) / g
    # column 0 has the positive only, column 1 the negative only: only the row counts
    assert circle_loss(coord, feat, **CIRCLE).item() == pytest.approx(row, rel=1e-12)


def test_circle_loss_no_valid_anchor_is_connected_zero():
    feat = torch.rand(3, 3, dtype=torch.float64, requires_grad=True)
    coord = torch.full((3, 3), 0.01, dtype=torch.float64)  # positives only
    loss = circle_loss(coord, feat, **CIRCLE)
    assert loss.item() == 0.0
    loss.backward()
    assert feat.grad is not None and (feat.grad == 0).all()


def test_circle_loss_bad_shapes():
    with pytest.raises(ValueError, match="same shape"):
        circle_loss(torch.zeros(2, 3), torch.zeros(3, 2), **CIRCLE)
    with pytest.raises(ValueError, match="feat_dist"):
        circle_loss(torch.zeros(3), torch.zeros(3), **CIRCLE)


def test_descriptor_distances_and_recall():
    rng = np.random.default_rng(3)
    a, b = rng.normal(size=(7, 5)), rng.normal(size=(6, 5))
    got = descriptor_distances(torch.from_numpy(a), torch.from_numpy(b)).numpy()
    expected = np.array([[np.linalg.norm(p - q) for q in b] for p in a])
    np.testing.assert_allclose(got, expected, rtol=1e-10)
    coord = rng.uniform(0, 0.08, (7, 6))
    recall = feature_match_recall(torch.from_numpy(coord), torch.from_numpy(expected), 0.0375)
    assert recall.item() == pytest.approx(oracle_recall(coord, expected, 0.0375))
    assert not recall.requires_grad


@given(circle_problem())
def test_recall_matches_loop_oracle(problem):
    # the bands leave some rows without any positive: they must not count
    coord, feat = problem
    recall = feature_match_recall(torch.from_numpy(coord), torch.from_numpy(feat), CIRCLE["pos_radius"])
    assert recall.item() == pytest.approx(oracle_recall(coord, feat, CIRCLE["pos_radius"]), abs=1e-12)


def test_recall_without_positives_is_zero():
    assert feature_match_recall(torch.ones(3, 3), torch.rand(3, 3), 0.5).item() == 0.0


# --------------------------------------------------------------------------------------------
# balanced BCE


def test_balanced_bce_hand_computation():
    logits = torch.tensor([2.0, -1.0, 0.5, 0.0], dtype=torch.float64)
    labels = torch.tensor([1.0, 0.0, 0.0, 0.0], dtype=torch.float64)
    # ratio of positives 1/4: the positive weighs 3/4, each negative 1/4; mean over 4 points
    def sp(x):
        return math.log1p(math.exp(x))
    expected = (0.75 * sp(-2.0) + 0.25 * (sp(-1.0) + sp(0.5) + sp(0.0))) / 4
    assert balanced_bce_with_logits(logits, labels).item() == pytest.approx(expected, rel=1e-12)


@given(st.integers(1, 30), st.integers(0, 2**32 - 1))
def test_balanced_bce_matches_oracle(n, seed):
    rng = np.random.default_rng(seed)
    logits = rng.normal(scale=3, size=n)
    labels = (rng.random(n) < rng.random()).astype(np.float64)
    got = balanced_bce_with_logits(torch.from_numpy(logits), torch.from_numpy(labels))
    assert got.item() == pytest.approx(oracle_balanced_bce(logits, labels), rel=1e-10, abs=1e-12)


@pytest.mark.parametrize("value", [0.0, 1.0])
def test_balanced_bce_one_class_is_connected_zero(value):
    logits = torch.randn(5, requires_grad=True)
    loss = balanced_bce_with_logits(logits, torch.full((5,), value))
    assert loss.item() == 0.0
    loss.backward()
    assert logits.grad is not None and torch.isfinite(logits.grad).all()


def test_balanced_bce_empty_and_bad_shapes():
    logits = torch.zeros(0, requires_grad=True)
    loss = balanced_bce_with_logits(logits, torch.zeros(0))
    assert loss.item() == 0.0 and loss.requires_grad
    with pytest.raises(ValueError, match="same shape"):
        balanced_bce_with_logits(torch.zeros(4), torch.zeros(4, 1))


# --------------------------------------------------------------------------------------------
# overlap and saliency labels


def _far_from(dist, radius, tol=1e-4):
    return np.abs(dist - radius) > tol


@given(st.integers(0, 2**32 - 1), st.integers(0, 40), st.integers(0, 40), st.sampled_from([0.03, 0.08, 0.2]))
def test_overlap_labels_match_brute_force(seed, n_s, n_t, radius):
    rng = np.random.default_rng(seed)
    T = np.eye(4)
    T[:3, :3] = random_rotation(rng)
    T[:3, 3] = rng.normal(scale=5, size=3)
    src = rng.uniform(0, 0.5, (n_s, 3))
    tgt = rng.uniform(0, 0.5, (n_t, 3)) @ T[:3, :3].T + T[:3, 3]
    src_in_tgt = src @ T[:3, :3].T + T[:3, 3]
    got_s, got_t = overlap_labels(src_in_tgt, tgt, radius)
    (exp_s, dist_s), (exp_t, dist_t) = oracle_overlap(src_in_tgt, tgt, radius)
    assert got_s.dtype == bool and got_s.shape == (n_s,) and got_t.shape == (n_t,)
    keep_s, keep_t = _far_from(dist_s, radius), _far_from(dist_t, radius)
    np.testing.assert_array_equal(got_s[keep_s], exp_s[keep_s])
    np.testing.assert_array_equal(got_t[keep_t], exp_t[keep_t])


@given(st.integers(0, 2**32 - 1), st.integers(1, 30), st.integers(1, 30), st.integers(2, 6))
def test_saliency_labels_match_brute_force(seed, n_s, n_t, dim):
    rng = np.random.default_rng(seed)
    src = rng.uniform(0, 0.3, (n_s, 3))
    tgt = rng.uniform(0, 0.3, (n_t, 3))
    f_s, f_t = rng.normal(size=(n_s, dim)), rng.normal(size=(n_t, dim))
    src_ov, tgt_ov = rng.random(n_s) < 0.7, rng.random(n_t) < 0.7
    got = saliency_labels(src, tgt, torch.from_numpy(f_s), torch.from_numpy(f_t), src_ov, tgt_ov, 0.1)
    expected = oracle_saliency(src, tgt, f_s, f_t, src_ov, tgt_ov, 0.1)
    for g, e, ov in zip(got, expected, (src_ov, tgt_ov)):
        assert g.shape == (int(ov.sum()),)
        np.testing.assert_array_equal(g, e)


@given(st.integers(0, 2**32 - 1), st.integers(0, 25), st.integers(1, 25), st.integers(1, 40))
def test_feature_nearest_blocked_matches_brute_force(seed, n_q, n_s, block):
    rng = np.random.default_rng(seed)
    q, s = rng.normal(size=(n_q, 4)), rng.normal(size=(n_s, 4))
    got = feature_nearest(torch.from_numpy(q), torch.from_numpy(s), block_elements=block).numpy()
    expected = [int(np.argmin([np.linalg.norm(a - b) for b in s])) for a in q]
    assert got.tolist() == expected


def test_feature_nearest_bad_input():
    with pytest.raises(ValueError, match="supports is empty"):
        feature_nearest(torch.zeros(2, 3), torch.zeros(0, 3))
    with pytest.raises(ValueError, match="queries and supports"):
        feature_nearest(torch.zeros(2, 3), torch.zeros(2, 4))


# --------------------------------------------------------------------------------------------
# the module against the whole-loss oracle


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("use_saliency", [True, False])
def test_forward_matches_oracle(seed, use_saliency):
    rng = np.random.default_rng(seed)
    src, tgt, T, corr = make_pair(rng)
    assert len(corr) > 5
    batch = make_batch(src, tgt, T, corr)
    out = make_output(rng, len(src) + len(tgt))
    cfg = config(num_loss_correspondences=10_000)  # no sampling: every correspondence is used
    res = GCNetLoss(cfg)(out, batch, use_saliency)
    expected = oracle_forward(out, batch, cfg, use_saliency)
    assert_matches_oracle(res, expected)
    # the batch is not trivial: both classes occur in the overlap labels
    assert 0.0 < res["overlap"].item()
    backward_and_check_grads(res, out)
    assert res["saliency"].requires_grad == use_saliency
    for level in "hml":
        assert not res[f"recall_{level}"].requires_grad


def test_forward_float32_outputs():
    rng = np.random.default_rng(11)
    src, tgt, T, corr = make_pair(rng)
    batch = make_batch(src, tgt, T, corr)
    out = make_output(rng, len(src) + len(tgt), dtype=torch.float32)
    cfg = config(num_loss_correspondences=10_000)
    res = GCNetLoss(cfg)(out, batch, True)
    assert all(v.dtype == torch.float32 for v in res.values())
    assert_matches_oracle(res, oracle_forward(out, batch, cfg, True), rtol=1e-4, atol=1e-5)
    backward_and_check_grads(res, out)


@pytest.mark.skipif(not torch.cuda.is_available(), reason="needs a CUDA device")
def test_forward_outputs_on_cuda_batch_on_cpu():
    rng = np.random.default_rng(12)
    src, tgt, T, corr = make_pair(rng)
    batch = make_batch(src, tgt, T, corr)
    cpu_out = make_output(rng, len(src) + len(tgt), dtype=torch.float32)
    out = {k: v.detach().cuda().requires_grad_() for k, v in cpu_out.items()}
    cfg = config(num_loss_correspondences=10_000)
    res = GCNetLoss(cfg)(out, batch, True)
    assert all(v.device.type == "cuda" for v in res.values())
    assert_matches_oracle({k: v.cpu() for k, v in res.items()}, oracle_forward(cpu_out, batch, cfg, True),
                          rtol=1e-4, atol=1e-5)
    backward_and_check_grads(res, out)


def test_use_saliency_switch_changes_only_the_total():
    rng = np.random.default_rng(5)
    src, tgt, T, corr = make_pair(rng)
    batch = make_batch(src, tgt, T, corr)
    out = make_output(rng, len(src) + len(tgt))
    on = GCNetLoss(config())(out, batch, True)
    off = GCNetLoss(config())(out, batch, False)
    assert on["saliency"].item() > 0
    assert off["saliency"].item() == pytest.approx(on["saliency"].item(), rel=1e-12)
    assert off["loss"].item() == pytest.approx(on["loss"].item() - on["saliency"].item(), rel=1e-12)
    off["loss"].backward()
    assert not off["saliency"].requires_grad
    assert (out["saliency_logits"].grad == 0).all()  # connected, but the term is zero


def test_sampling_uses_the_seeded_subset():
    rng = np.random.default_rng(7)
    src, tgt, T, corr = make_pair(rng, n_s=80, n_overlap=60, n_extra=10, noise=0.001)
    cfg = config(num_loss_correspondences=12)
    assert len(corr) > 3 * cfg.loss.num_loss_correspondences
    batch = make_batch(src, tgt, T, corr)
    out = make_output(rng, len(src) + len(tgt))
    a = GCNetLoss(cfg, seed=1)(out, batch, True)
    b = GCNetLoss(cfg, seed=1)(out, batch, True)
    c = GCNetLoss(cfg, seed=2)(out, batch, True)
    assert a["circle_h"].item() == b["circle_h"].item()
    assert a["circle_h"].item() != c["circle_h"].item()
    # an explicit generator overrides the module's seed; the subset is a randperm prefix
    gen = torch.Generator().manual_seed(9)
    res = GCNetLoss(cfg, seed=1)(out, batch, True, generator=gen)
    subset = corr[torch.randperm(len(corr), generator=torch.Generator().manual_seed(9))[:12].numpy()]
    assert len(np.unique(subset, axis=0)) == 12
    expected = oracle_forward(out, batch, cfg, True, corr=subset)
    assert_matches_oracle(res, expected)


# --------------------------------------------------------------------------------------------
# degenerate batches


def _all_finite(res):
    return all(torch.isfinite(v).all() for v in res.values())


def test_no_correspondences():
    rng = np.random.default_rng(1)
    src, tgt, T, _ = make_pair(rng, far=True)
    batch = make_batch(src, tgt, T, np.zeros((0, 2), dtype=np.int64))
    out = make_output(rng, len(src) + len(tgt))
    res = GCNetLoss(config())(out, batch, True)
    assert _all_finite(res)
    for level in "hml":
        assert res[f"circle_{level}"].item() == 0.0 and res[f"circle_{level}"].requires_grad
        assert res[f"recall_{level}"].item() == 0.0
    assert_matches_oracle(res, oracle_forward(out, batch, config(), True))
    backward_and_check_grads(res, out)


def test_no_correspondences_and_no_overlap():
    rng = np.random.default_rng(2)
    src, tgt, T, _ = make_pair(rng, n_overlap=0, n_extra=30, far=True)
    batch = make_batch(src, tgt, T, np.zeros((0, 2), dtype=np.int64))
    out = make_output(rng, len(src) + len(tgt))
    res = GCNetLoss(config())(out, batch, True)
    assert _all_finite(res)
    assert res["overlap"].item() == 0.0 and res["saliency"].item() == 0.0
    backward_and_check_grads(res, out)


def test_all_points_overlapping():
    rng = np.random.default_rng(3)
    src, tgt, T, corr = make_pair(rng, n_s=40, n_overlap=40, n_extra=0, noise=0.0)
    batch = make_batch(src, tgt, T, corr)
    out = make_output(rng, len(src) + len(tgt))
    res = GCNetLoss(config(num_loss_correspondences=10_000))(out, batch, True)
    assert _all_finite(res)
    assert res["overlap"].item() == 0.0  # one class only
    assert_matches_oracle(res, oracle_forward(out, batch, config(), True))
    backward_and_check_grads(res, out)


def test_single_positive():
    rng = np.random.default_rng(4)
    src, tgt, T, corr = make_pair(rng)
    batch = make_batch(src, tgt, T, corr[:1])
    out = make_output(rng, len(src) + len(tgt))
    res = GCNetLoss(config())(out, batch, True)
    assert _all_finite(res)
    for level in "hml":
        assert res[f"circle_{level}"].item() == 0.0  # one anchor pair: no negatives
        assert res[f"recall_{level}"].item() == 1.0
    backward_and_check_grads(res, out)


def test_empty_target_cloud():
    rng = np.random.default_rng(6)
    src = rng.uniform(0, 0.4, (10, 3)).astype(np.float32)
    batch = make_batch(src, np.zeros((0, 3), np.float32), np.eye(4), np.zeros((0, 2)))
    out = make_output(rng, 10)
    res = GCNetLoss(config())(out, batch, True)
    assert _all_finite(res)
    assert res["loss"].item() == 0.0
    backward_and_check_grads(res, out)


# --------------------------------------------------------------------------------------------
# bad input


@pytest.fixture
def good():
    rng = np.random.default_rng(8)
    src, tgt, T, corr = make_pair(rng, n_s=20, n_overlap=10, n_extra=5)
    return make_output(rng, len(src) + len(tgt)), make_batch(src, tgt, T, corr)


def test_bad_feature_rows(good):
    out, batch = good
    out["feats_m"] = out["feats_m"][:-1]
    with pytest.raises(ValueError, match="feats_m"):
        GCNetLoss(config())(out, batch, True)


def test_bad_logit_shape(good):
    out, batch = good
    out["overlap_logits"] = out["overlap_logits"][:, None]
    with pytest.raises(ValueError, match="overlap_logits"):
        GCNetLoss(config())(out, batch, True)


def test_missing_keys(good):
    out, batch = good
    del out["saliency_logits"]
    with pytest.raises(ValueError, match="saliency_logits"):
        GCNetLoss(config())(out, batch, True)
    out, batch = dict(good[0]), dict(good[1])
    del batch["T_target_source"]
    with pytest.raises(ValueError, match="T_target_source"):
        GCNetLoss(config())(out, batch, True)


def test_bad_lengths(good):
    out, batch = good
    batch["lengths"] = [batch["lengths"][0] + torch.tensor([1, 0])]
    with pytest.raises(ValueError, match="lengths"):
        GCNetLoss(config())(out, batch, True)


def test_bad_correspondences(good):
    out, batch = good
    n_t = int(batch["lengths"][0][1])
    batch["correspondences"] = torch.tensor([[0, n_t]])
    with pytest.raises(ValueError, match="out of range"):
        GCNetLoss(config())(out, batch, True)
    batch["correspondences"] = torch.tensor([[0.0, 1.0]])
    with pytest.raises(TypeError, match="integer"):
        GCNetLoss(config())(out, batch, True)
    batch["correspondences"] = torch.tensor([[0, 1, 2]])
    with pytest.raises(ValueError, match=r"\(C, 2\)"):
        GCNetLoss(config())(out, batch, True)


def test_bad_transform_and_points(good):
    out, batch = good
    batch["T_target_source"] = torch.eye(3)
    with pytest.raises(ValueError, match="T_target_source"):
        GCNetLoss(config())(out, batch, True)
    out, batch = good
    batch["T_target_source"] = torch.eye(4)
    pts = batch["points"][0].clone()
    pts[0, 0] = float("nan")
    batch["points"] = [pts]
    with pytest.raises(ValueError, match="NaN"):
        GCNetLoss(config())(out, batch, True)


def test_bad_config():
    with pytest.raises(TypeError, match="GCNetConfig"):
        GCNetLoss({"pos_radius": 0.1})
