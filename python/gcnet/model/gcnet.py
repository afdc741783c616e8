"""GCNet: KPConv encoder -> GGE -> cross-attention -> GGE -> overlap head -> PHD.

``GCNet(config)(batch)`` takes one pair as built by ``gcnet.data.collate.prepare_pair``
(see docs/model_interfaces.md) and returns per level-0 point (rows = source then target, each
in its own frame) three L2-normalised C-dimensional descriptors and the overlap and saliency
logits.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from .attention import CrossAttention
from .config import GCNetConfig, get_config
from .decoder import PyramidDecoder
from .encoder import KPFCNNEncoder, encoder_widths, level_influences
from .gge import GGE, spatial_knn

__all__ = ["GCNet", "build_model", "count_parameters"]


class _OverlapHead(nn.Module):
    """Superpoint projection + overlap score + cross-overlap score (Predator's formulation):
    s_x = softmax(<f_x, f_y> / tau) . score_y with tau = exp(eps) + 0.03, eps learnable."""

    def __init__(self, dim: int):
        super().__init__()
        self.project = nn.Linear(dim, dim)
        self.score = nn.Linear(dim, 1)
        self.epsilon = nn.Parameter(torch.tensor(-5.0))

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        fx, fy = self.project(x), self.project(y)
        sx, sy = self.score(fx), self.score(fy)
        nx, ny = nn.functional.normalize(fx, dim=1), nn.functional.normalize(fy, dim=1)
        tau = torch.exp(self.epsilon) + 0.03
        similarity = nx @ ny.T / tau
        cross_x = similarity.softmax(dim=1) @ sy
        cross_y = similarity.T.softmax(dim=1) @ sx
        return torch.cat([torch.cat([fx, sx, cross_x], 1), torch.cat([fy, sy, cross_y], 1)], 0)


class GCNet(nn.Module):
    def __init__(self, config: GCNetConfig):
        super().__init__()
        config.validate()
        self.config = config
        widths = encoder_widths(config)
        d = config.gnn_feats
        self.encoder = KPFCNNEncoder(config)
        self.bottleneck = nn.Linear(widths[-1], d)
        self.gge_in = GGE(d, config.edgeconv_k, geometric=config.use_gge)
        self.attention = CrossAttention(d, config.num_heads)
        self.gge_out = GGE(d, config.edgeconv_k, geometric=config.use_gge)
        self.overlap_head = _OverlapHead(d)
        branches = ("h", "m", "l") if config.use_phd else ("h",)
        self.decoder = PyramidDecoder(d + 2, widths, config.final_feats, branches=branches)

    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        config = self.config
        _check_batch(batch, config)
        conv, pool = level_influences(batch, config)
        skips = self.encoder(batch, conv, pool)
        c = config.num_levels - 1
        coords, lengths = batch["points"][c], batch["lengths"][c]
        n_x = int(lengths[0])
        knn = spatial_knn(coords, lengths, config.edgeconv_k)
        geometry = {"ppf_neighbors": batch.get("ppf_neighbors"), "ppf": batch.get("ppf")} if config.use_gge else {}
        x = self.bottleneck(skips[c])
        x = self.gge_in(coords, x, lengths, knn=knn, **geometry)
        fx, fy = self.attention(x[:n_x], x[n_x:])
        x = self.gge_out(coords, torch.cat([fx, fy], 0), lengths, knn=knn, **geometry)
        coarse = self.overlap_head(x[:n_x], x[n_x:])
        return self.decoder(coarse, skips, batch["upsampling"], batch["lengths"])


def _check_batch(batch: dict, config: GCNetConfig) -> None:
    levels = config.num_levels
    for key, count in (("points", levels), ("lengths", levels), ("neighbors", levels), ("subsampling", levels - 1),
                       ("upsampling", levels - 1)):
        if key not in batch:
            raise ValueError(f"batch is missing {key!r} (build it with gcnet.data.collate.prepare_pair)")
        if len(batch[key]) != count:
            raise ValueError(f"batch[{key!r}] has {len(batch[key])} levels, the model expects {count}")
    for level, lens in enumerate(batch["lengths"]):
        if len(lens) != 2:
            raise ValueError(f"GCNet takes one pair per batch: lengths[{level}] must have 2 entries, got {len(lens)}")
        if int(lens.min()) < 1:
            raise ValueError(f"both clouds need at least one point at level {level}, got lengths {lens.tolist()}")
    if config.use_gge and ("ppf" not in batch or "ppf_neighbors" not in batch):
        raise ValueError("batch has no 'ppf' / 'ppf_neighbors' but the model uses GGE")


def build_model(config="3dmatch", **overrides) -> GCNet:
    """The GCNet network for a preset name ("3dmatch", "kitti", "mvp", "small", "tiny"), a YAML
    path, a dict or a GCNetConfig (keyword overrides applied on top)."""
    return GCNet(get_config(config, **overrides))


def count_parameters(model: nn.Module) -> int:
    return sum(math.prod(p.shape) for p in model.parameters() if p.requires_grad)
