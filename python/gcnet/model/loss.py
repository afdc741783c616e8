"""The GCNet training loss (the paper's): circle loss on the h, m and l descriptors, a
class-balanced overlap BCE and a class-balanced saliency BCE.

``GCNetLoss(config)(output, batch, use_saliency)`` takes the model output and the batch of
docs/model_interfaces.md and returns a dict of 0-d tensors: ``loss`` (the total to backprop),
``circle_h``, ``circle_m``, ``circle_l``, ``overlap``, ``saliency`` and the detached feature-match
recalls ``recall_h``, ``recall_m``, ``recall_l``.

Geometry (the ground-truth transform applied to the level-0 points, radius searches, the
coordinate masks of the circle loss) runs in float64 numpy and the native kernels on the CPU;
only masks and labels travel to the output's device. Descriptor work (distances, the circle
loss, the feature nearest neighbours of the saliency labels) runs in torch on the output's
device.

Degenerate batches (no correspondences, anchors without negatives, one overlap class only, no
overlap points) give finite terms: a term with nothing to average is ``0 * sum(input)``, zero
but still connected to the graph, so ``loss.backward()`` always reaches every head.

Where this differs from the authors' release (losses/loss.py): the circle-loss LSEs run over
the positives / negatives only (the release lets every masked pair add exp(0) = 1 to both
sums), and the column selection needs a positive and a negative (the release's operator
precedence drops the negative test). The class-balanced BCE weighting, the saliency search
among the other cloud's overlap points and the detached weights follow the release.
"""

from __future__ import annotations

from typing import Any, Mapping

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor, nn

from .. import geometry
from ..transforms import apply
from .config import GCNetConfig

__all__ = [
    "GCNetLoss",
    "circle_loss",
    "feature_match_recall",
    "balanced_bce_with_logits",
    "descriptor_distances",
    "feature_nearest",
    "overlap_labels",
    "saliency_labels",
]

LEVELS = ("h", "m", "l")
# Largest (queries x supports) block of the chunked feature nearest-neighbour search: 2^24
# float32 entries = 64 MiB per block.
_NN_BLOCK_ELEMENTS = 1 << 24


# --------------------------------------------------------------------------------------------
# building blocks (tensors / arrays in, tensors / arrays out; exposed for tests and reuse)


def _graph_zero(*tensors: Tensor) -> Tensor:
    """A 0-d zero that depends on every input, so backward reaches them with zero gradients."""
    zero = tensors[0].sum() * 0.0
    for t in tensors[1:]:
        zero = zero + t.sum() * 0.0
    return zero


def descriptor_distances(source_feats: Tensor, target_feats: Tensor) -> Tensor:
    """(S, T) Euclidean distances between descriptor rows, differentiable everywhere
    (the squared distance is clamped at 1e-12 before the square root)."""
    sq = (
        (source_feats * source_feats).sum(1, keepdim=True)
        + (target_feats * target_feats).sum(1)[None, :]
        - 2.0 * source_feats @ target_feats.transpose(0, 1)
    )
    return torch.sqrt(sq.clamp(min=1e-12))


def circle_loss(
    coord_dist: Tensor | np.ndarray,
    feat_dist: Tensor,
    *,
    pos_radius: float,
    safe_radius: float,
    pos_margin: float,
    neg_margin: float,
    log_scale: float,
) -> Tensor:
    """Circle loss over an (S, T) anchor-pair matrix, rows and columns averaged.

    Positives: ``coord_dist < pos_radius``; negatives: ``coord_dist > safe_radius``. Per row
    (and per column) with at least one positive and one negative::

        softplus(LSE_pos[g a_p (d - dp)] + LSE_neg[g a_n (dn - d)]) / g,
        a_p = [d - dp]_+, a_n = [dn - d]_+  (detached weights)

    The LSEs run over the positives / negatives only. The result is the mean of the row mean
    and the column mean, over whichever of the two has a valid row/column; 0 (graph-connected)
    when neither has one.
    """
    if feat_dist.ndim != 2:
        raise ValueError(f"feat_dist must be a 2-D (S, T) tensor, got shape {tuple(feat_dist.shape)}")
    coord = torch.as_tensor(coord_dist, device=feat_dist.device)
    if tuple(coord.shape) != tuple(feat_dist.shape):
        raise ValueError(
            f"coord_dist and feat_dist must have the same shape, got {tuple(coord.shape)} and {tuple(feat_dist.shape)}"
        )
    pos = coord < pos_radius
    neg = coord > safe_radius
    d = feat_dist
    a_p = (d - pos_margin).clamp(min=0).detach()
    a_n = (neg_margin - d).clamp(min=0).detach()
    logit_p = (log_scale * a_p * (d - pos_margin)).masked_fill(~pos, float("-inf"))
    logit_n = (log_scale * a_n * (neg_margin - d)).masked_fill(~neg, float("-inf"))

    parts = []
    # Only valid rows/columns enter logsumexp: an all -inf slice would give NaN gradients.
    rows = pos.any(1) & neg.any(1)
    if bool(rows.any()):
        lse = torch.logsumexp(logit_p[rows], dim=1) + torch.logsumexp(logit_n[rows], dim=1)
        parts.append((F.softplus(lse) / log_scale).mean())
    cols = pos.any(0) & neg.any(0)
    if bool(cols.any()):
        lse = torch.logsumexp(logit_p[:, cols], dim=0) + torch.logsumexp(logit_n[:, cols], dim=0)
        parts.append((F.softplus(lse) / log_scale).mean())
    if not parts:
        return _graph_zero(feat_dist)
    return sum(parts) / len(parts)


@torch.no_grad()
def feature_match_recall(coord_dist: Tensor | np.ndarray, feat_dist: Tensor, pos_radius: float) -> Tensor:
    """Fraction of rows with at least one positive whose feature nearest column is a positive
    (0 when no row has a positive). Detached."""
    coord = torch.as_tensor(coord_dist, device=feat_dist.device)
    pos = coord < pos_radius
    has_pos = pos.any(1)
    if feat_dist.shape[1] == 0 or not bool(has_pos.any()):
        return torch.zeros((), dtype=feat_dist.dtype, device=feat_dist.device)
    nearest = feat_dist.argmin(1)
    hit = pos.gather(1, nearest[:, None])[:, 0]
    return (hit & has_pos).sum().to(feat_dist.dtype) / has_pos.sum().to(feat_dist.dtype)


def balanced_bce_with_logits(logits: Tensor, labels: Tensor) -> Tensor:
    """Class-balanced binary cross-entropy on raw logits, the release's weighting.

    With ``r`` the fraction of positive labels, positives weigh ``1 - r`` and negatives ``r``,
    and the weighted per-point BCE is averaged over all points: both classes carry the same
    total weight. One class only gives 0 (graph-connected); no points gives 0 as well.
    """
    if logits.shape != labels.shape:
        raise ValueError(
            f"logits and labels must have the same shape, got {tuple(logits.shape)} and {tuple(labels.shape)}"
        )
    if logits.numel() == 0:
        return _graph_zero(logits)
    labels = labels.to(logits.dtype)
    ratio = labels.mean()
    weights = torch.where(labels > 0.5, 1.0 - ratio, ratio).detach()
    return F.binary_cross_entropy_with_logits(logits, labels, weight=weights, reduction="mean")


def overlap_labels(source_in_target: np.ndarray, target: np.ndarray, radius: float) -> tuple[np.ndarray, np.ndarray]:
    """Boolean overlap labels of both clouds: a point is overlapping when the other cloud has
    a point within ``radius`` (inclusive) of it. Both clouds in the same (target) frame."""
    src_nn = geometry.radius_neighbors(source_in_target, target, radius, max_neighbors=1)
    tgt_nn = geometry.radius_neighbors(target, source_in_target, radius, max_neighbors=1)
    return src_nn[:, 0] < len(target), tgt_nn[:, 0] < len(source_in_target)


@torch.no_grad()
def feature_nearest(queries: Tensor, supports: Tensor, block_elements: int = _NN_BLOCK_ELEMENTS) -> Tensor:
    """int64 (Nq,) row of ``supports`` nearest to each query row in descriptor space, computed
    in query blocks of at most ``block_elements`` distance entries."""
    if queries.ndim != 2 or supports.ndim != 2 or queries.shape[1] != supports.shape[1]:
        raise ValueError(
            f"queries and supports must be (N, D) and (M, D), got {tuple(queries.shape)} and {tuple(supports.shape)}"
        )
    out = torch.empty(len(queries), dtype=torch.long, device=queries.device)
    if len(queries) == 0:
        return out
    if len(supports) == 0:
        raise ValueError("supports is empty: there is nothing to match against")
    if queries.device.type == "cpu":
        # On the CPU the native blocked GEMM search (gcnet.matching) is exact and several
        # times faster than torch's matmul + argmin; on a GPU torch is the fast path.
        from ..matching import nearest_features

        rows, _ = nearest_features(queries.float().numpy(), supports.float().numpy())
        return torch.from_numpy(rows)
    support_sq = (supports * supports).sum(1)
    step = max(1, int(block_elements) // len(supports))
    for start in range(0, len(queries), step):  # blocks of queries, not single points
        block = queries[start : start + step]
        # |q|^2 is constant per row and does not change the argmin
        out[start : start + step] = (support_sq[None, :] - 2.0 * block @ supports.transpose(0, 1)).argmin(1)
    return out


def saliency_labels(
    source_in_target: np.ndarray,
    target: np.ndarray,
    source_feats: Tensor,
    target_feats: Tensor,
    source_overlap: np.ndarray,
    target_overlap: np.ndarray,
    radius: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Boolean saliency labels of the overlap points of both clouds (in row order).

    The descriptor nearest neighbour of an overlap source point is searched among the target's
    overlap points (and vice versa, as in the release); the label is 1 when that neighbour lies
    closer than ``radius`` to the point's true position (both in the target frame). Points
    whose other cloud has no overlap points get label 0.
    """
    src_idx = np.flatnonzero(source_overlap)
    tgt_idx = np.flatnonzero(target_overlap)
    labels = []
    for q_idx, s_idx, q_pts, s_pts, q_feats, s_feats in (
        (src_idx, tgt_idx, source_in_target, target, source_feats, target_feats),
        (tgt_idx, src_idx, target, source_in_target, target_feats, source_feats),
    ):
        if len(q_idx) == 0 or len(s_idx) == 0:
            labels.append(np.zeros(len(q_idx), dtype=bool))
            continue
        device = q_feats.device
        nn_rows = feature_nearest(
            q_feats.detach()[torch.as_tensor(q_idx, device=device)],
            s_feats.detach()[torch.as_tensor(s_idx, device=device)],
        ).cpu().numpy()
        gap = np.linalg.norm(q_pts[q_idx] - s_pts[s_idx[nn_rows]], axis=1)
        labels.append(gap < radius)
    return labels[0], labels[1]


# --------------------------------------------------------------------------------------------
# input checks


def _get(container: Mapping[str, Any], key: str, name: str):
    if not isinstance(container, Mapping):
        raise TypeError(f"{name} must be a dict of tensors, got {type(container).__name__}")
    if key not in container:
        raise ValueError(f"{name} is missing {key!r} (see docs/model_interfaces.md)")
    return container[key]


def _tensor(value, name: str) -> Tensor:
    if not isinstance(value, Tensor):
        raise TypeError(f"{name} must be a torch tensor, got {type(value).__name__}")
    return value


class _Inputs:
    """The validated pieces of (output, batch) the loss needs."""

    def __init__(self, output: Mapping[str, Any], batch: Mapping[str, Any]):
        points = _get(batch, "points", "batch")
        lengths = _get(batch, "lengths", "batch")
        if not isinstance(points, (list, tuple)) or not points:
            raise TypeError("batch['points'] must be a non-empty list of (N_l, 3) tensors")
        if not isinstance(lengths, (list, tuple)) or not lengths:
            raise TypeError("batch['lengths'] must be a non-empty list of (2,) tensors")
        pts = _tensor(points[0], "batch['points'][0]")
        if pts.ndim != 2 or pts.shape[1] != 3 or not pts.is_floating_point():
            raise ValueError(f"batch['points'][0] must be a float (N_0, 3) tensor, got {pts.dtype} {tuple(pts.shape)}")
        lens = _tensor(lengths[0], "batch['lengths'][0]")
        if tuple(lens.shape) != (2,) or lens.is_floating_point():
            raise ValueError(
                f"batch['lengths'][0] must be an integer (2,) tensor, got {lens.dtype} {tuple(lens.shape)}"
            )
        n_s, n_t = (int(v) for v in lens.tolist())
        if n_s < 0 or n_t < 0 or n_s + n_t != len(pts):
            raise ValueError(
                f"batch['lengths'][0] = ({n_s}, {n_t}) must sum to the {len(pts)} rows of batch['points'][0]"
            )
        self.n_source, self.n_target = n_s, n_t
        n0 = len(pts)

        xyz = pts.detach().cpu().double().numpy()
        if not np.isfinite(xyz).all():
            raise ValueError("batch['points'][0] contains NaN or infinite values")

        T = _get(batch, "T_target_source", "batch (the loss needs the ground truth)")
        T = _tensor(T, "batch['T_target_source']").detach().cpu().double().numpy()
        if T.shape != (4, 4):
            raise ValueError(f"batch['T_target_source'] must be a (4, 4) matrix, got shape {T.shape}")
        if not np.isfinite(T).all():
            raise ValueError("batch['T_target_source'] contains NaN or infinite values")
        self.source_in_target = np.ascontiguousarray(apply(T, xyz[:n_s]))
        self.target = np.ascontiguousarray(xyz[n_s:])

        corr = _tensor(_get(batch, "correspondences", "batch (the loss needs the ground truth)"),
                       "batch['correspondences']")
        if corr.is_floating_point() or corr.dtype == torch.bool:
            raise TypeError(f"batch['correspondences'] must hold integer indices, got dtype {corr.dtype}")
        if corr.ndim == 1 and corr.numel() == 0:
            corr = corr.reshape(0, 2)
        if corr.ndim != 2 or corr.shape[1] != 2:
            raise ValueError(f"batch['correspondences'] must have shape (C, 2), got {tuple(corr.shape)}")
        corr = corr.detach().cpu().long()
        if len(corr) and (
            int(corr[:, 0].min()) < 0 or int(corr[:, 0].max()) >= n_s
            or int(corr[:, 1].min()) < 0 or int(corr[:, 1].max()) >= n_t
        ):
            raise ValueError(
                "batch['correspondences'] indices out of range: column 0 must be a source row in "
                f"[0, {n_s}) and column 1 a target index in [0, {n_t})"
            )
        self.correspondences = corr

        self.feats = {}
        for level in LEVELS:
            key = f"feats_{level}"
            f = _tensor(_get(output, key, "output"), f"output[{key!r}]")
            if f.ndim != 2 or len(f) != n0 or not f.is_floating_point():
                raise ValueError(
                    f"output[{key!r}] must be a float (N_0, C) tensor with N_0 = {n0} rows, "
                    f"got {f.dtype} {tuple(f.shape)}"
                )
            self.feats[level] = f
        self.logits = {}
        for key in ("overlap_logits", "saliency_logits"):
            t = _tensor(_get(output, key, "output"), f"output[{key!r}]")
            if tuple(t.shape) != (n0,) or not t.is_floating_point():
                raise ValueError(
                    f"output[{key!r}] must be a float (N_0,) tensor with N_0 = {n0}, got {t.dtype} {tuple(t.shape)}"
                )
            self.logits[key] = t
        self.device = self.feats["h"].device


# --------------------------------------------------------------------------------------------
# the module


class GCNetLoss(nn.Module):
    """L = circle_h + circle_m + circle_l + overlap + [use_saliency] saliency (the paper's loss).

    Args:
        config: the GCNetConfig; its ``loss`` section gives pos_radius, safe_radius, pos_margin,
            neg_margin, log_scale, overlap_radius, matchability_radius and num_loss_correspondences.
        seed: seeds the loss's own CPU ``torch.Generator`` for the correspondence sampling;
            None draws from torch's global RNG. ``forward(..., generator=g)`` overrides both.
    """

    def __init__(self, config: GCNetConfig, *, seed: int | None = None):
        super().__init__()
        if not isinstance(config, GCNetConfig):
            raise TypeError(f"config must be a GCNetConfig, got {type(config).__name__}")
        config.validate()
        self.config = config
        self.generator: torch.Generator | None = None
        if seed is not None:
            self.generator = torch.Generator(device="cpu")
            self.generator.manual_seed(int(seed))

    def _sample(self, count: int, generator: torch.Generator | None) -> Tensor:
        limit = int(self.config.loss.num_loss_correspondences)
        if count <= limit:
            return torch.arange(count)
        return torch.randperm(count, generator=generator)[:limit]

    def forward(
        self,
        output: Mapping[str, Tensor],
        batch: Mapping[str, Any],
        use_saliency: bool,
        *,
        generator: torch.Generator | None = None,
    ) -> dict[str, Tensor]:
        cfg = self.config.loss
        inp = _Inputs(output, batch)
        device, n_s = inp.device, inp.n_source
        generator = generator if generator is not None else self.generator
        result: dict[str, Tensor] = {}

        # --- circle loss on sampled ground-truth correspondences, per level ---
        sel = self._sample(len(inp.correspondences), generator)
        corr = inp.correspondences[sel].numpy()
        src_anchor, tgt_anchor = corr[:, 0], corr[:, 1]
        coord = inp.source_in_target[src_anchor][:, None, :] - inp.target[tgt_anchor][None, :, :]
        coord_dist = torch.from_numpy(np.linalg.norm(coord, axis=2)).to(device)
        src_rows = torch.as_tensor(src_anchor, device=device)
        tgt_rows = torch.as_tensor(tgt_anchor + n_s, device=device)
        for level in LEVELS:
            f = inp.feats[level]
            if len(corr) == 0:
                result[f"circle_{level}"] = _graph_zero(f)
                result[f"recall_{level}"] = torch.zeros((), dtype=f.dtype, device=device)
                continue
            feat_dist = descriptor_distances(f[src_rows], f[tgt_rows])
            result[f"circle_{level}"] = circle_loss(
                coord_dist, feat_dist, pos_radius=cfg.pos_radius, safe_radius=cfg.safe_radius,
                pos_margin=cfg.pos_margin, neg_margin=cfg.neg_margin, log_scale=cfg.log_scale,
            )
            result[f"recall_{level}"] = feature_match_recall(coord_dist, feat_dist.detach(), cfg.pos_radius)

        # --- overlap: class-balanced BCE over all level-0 points of both clouds ---
        src_ov, tgt_ov = overlap_labels(inp.source_in_target, inp.target, cfg.overlap_radius)
        overlap_mask = np.concatenate([src_ov, tgt_ov])
        overlap_logits = inp.logits["overlap_logits"]
        result["overlap"] = balanced_bce_with_logits(
            overlap_logits, torch.from_numpy(overlap_mask).to(device=overlap_logits.device, dtype=overlap_logits.dtype)
        )

        # --- saliency: class-balanced BCE on the overlap points ---
        feats_h = inp.feats["h"]
        src_sal, tgt_sal = saliency_labels(
            inp.source_in_target, inp.target, feats_h[:n_s], feats_h[n_s:], src_ov, tgt_ov, cfg.matchability_radius
        )
        saliency_logits = inp.logits["saliency_logits"]
        rows = torch.from_numpy(np.flatnonzero(overlap_mask)).to(saliency_logits.device)
        labels = torch.from_numpy(np.concatenate([src_sal, tgt_sal])).to(
            device=saliency_logits.device, dtype=saliency_logits.dtype
        )
        if use_saliency:
            saliency = balanced_bce_with_logits(saliency_logits[rows], labels)
        else:
            with torch.no_grad():
                saliency = balanced_bce_with_logits(saliency_logits[rows], labels).detach()

        result["saliency"] = saliency
        total = result["circle_h"] + result["circle_m"] + result["circle_l"] + result["overlap"]
        # Off, the term is a connected zero (as the release's 0-weighted term): the saliency head
        # still gets a (zero) gradient, so optimisers and DDP see every parameter every step.
        total = total + (saliency if use_saliency else _graph_zero(saliency_logits))
        result["loss"] = total
        order = ("loss", "circle_h", "circle_m", "circle_l", "overlap", "saliency", "recall_h", "recall_m", "recall_l")
        return {key: result[key] for key in order}
