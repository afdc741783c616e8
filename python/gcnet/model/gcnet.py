"""GCNet: KPConv encoder -> bottleneck -> GGE -> cross-attention -> GGE -> overlap head -> PHD.

``GCNet(config)(batch)`` takes one pair as built by ``gcnet.model.inputs.prepare_pair``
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
from .encoder import KPFCNNEncoder, encoder_widths
from .gge import GGE, knn_graph, ppf_inputs

__all__ = ["GCNet", "build_model", "count_parameters"]


class OverlapHead(nn.Module):
    """Superpoint projection, overlap score and cross-overlap score (paper section 3.2):
    f = P(x); a = A(f); s_x = softmax(<f_x, f_y> / tau) a_y over the other cloud's superpoints,
    with unit f (norm + 1e-8) and tau = exp(epsilon) + 0.03, epsilon learnable. Returns
    cat(f, a, s) (N_x + N_y, D + 2), source rows first."""

    def __init__(self, dim: int):
        super().__init__()
        self.project = nn.Linear(dim, dim)
        self.score = nn.Linear(dim, 1)
        self.epsilon = nn.Parameter(torch.tensor(-5.0))

    @property
    def temperature(self) -> torch.Tensor:
        return torch.exp(self.epsilon) + 0.03

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        n_x = x.shape[0]
        f = self.project(torch.cat([x, y], 0))
        a = self.score(f)
        unit = f / (f.norm(dim=1, keepdim=True) + 1e-8)
        similarity = unit[:n_x] @ unit[n_x:].T / self.temperature
        cross = torch.cat([similarity.softmax(dim=1) @ a[n_x:], similarity.T.softmax(dim=1) @ a[:n_x]], 0)
        return torch.cat([f, a, cross], 1)


class GCNet(nn.Module):
    """The network of the authors' release (``models/NgeNet.py``), block for block; see the
    module docstring of each part for the behaviours it keeps (docs/ARCHITECTURE.md lists them)."""

    def __init__(self, config: GCNetConfig):
        super().__init__()
        config.validate()
        self.config = config
        net = config.network
        widths = encoder_widths(config)
        d = net.gnn_feats
        self.encoder = KPFCNNEncoder(config)
        self.bottleneck = nn.Linear(widths[-1], d)
        self.interaction_kinds = ["gge", "cross_attn", "gge"]
        self.interaction = nn.ModuleList([
            GGE(d, knn=net.edgeconv_k, ppf_k=net.ppf_k, ppf_radius=net.ppf_radius, bottleneck=net.gge_bottleneck,
                geometric=net.use_gge),
            CrossAttention(d, net.num_heads),
            GGE(d, knn=net.edgeconv_k, ppf_k=net.ppf_k, ppf_radius=net.ppf_radius, bottleneck=net.gge_bottleneck,
                geometric=net.use_gge),
        ])
        self.overlap = OverlapHead(d)
        branches = ("h", "m", "l") if net.use_phd else ("h",)
        self.decoder = PyramidDecoder(config.blocks, d + 2, widths, net.final_feats, branches=branches)

    def norm_lengths(self, batch: dict) -> list:
        """The instance-norm segments of every level: the whole pair, or each cloud."""
        if self.config.network.norm_scope == "cloud":
            return list(batch["lengths"])
        return [[int(lens.sum())] for lens in batch["lengths"]]

    def interact(self, coords: torch.Tensor, features: torch.Tensor, normals, n_x: int):
        """GGE, cross-attention, GGE on the superpoints; source rows [:n_x] and target rows
        each in their own cloud. Returns (source features, target features)."""
        net = self.config.network
        fx, fy = features[:n_x], features[n_x:]
        cx, cy = coords[:n_x], coords[n_x:]
        nx, ny = (normals[:n_x], normals[n_x:]) if normals is not None else (None, None)
        # Both GGE blocks see the same geometry: one graph and one set of PPF inputs per cloud.
        shared = []
        for c, n in ((cx, nx), (cy, ny)):
            ppf = ppf_inputs(c, n, net.ppf_radius, net.ppf_k) if n is not None else None
            shared.append({"knn": knn_graph(c, net.edgeconv_k), "ppf_input": ppf})
        for kind, block in zip(self.interaction_kinds, self.interaction):
            if kind == "gge":
                fx, fy = block(cx, fx, nx, **shared[0]), block(cy, fy, ny, **shared[1])
            else:
                fx, fy = block(fx, fy)
        return fx, fy

    def forward(self, batch: dict) -> dict[str, torch.Tensor]:
        """One pair (``docs/model_interfaces.md``) -> per level-0 point (source rows, then
        target rows) L2-normalised "feats_h", "feats_m", "feats_l" (N_0, C) and the
        "overlap_logits", "saliency_logits" (N_0,) (a sigmoid gives the release's scores)."""
        config = self.config
        _check_batch(batch, config)
        norm_lengths = self.norm_lengths(batch)
        skips = self.encoder(batch, norm_lengths)
        c = config.inputs.num_levels - 1
        n_x = int(batch["lengths"][c][0])
        normals = batch.get("normals") if config.network.use_gge else None
        fx, fy = self.interact(batch["points"][c], self.bottleneck(skips[c]), normals, n_x)
        coarse = self.overlap(fx, fy)
        raw = self.decoder(coarse, skips, batch["upsampling"], norm_lengths)
        k = config.network.final_feats
        h = raw["raw_h"]
        return {"feats_h": _unit(h[:, :k]), "feats_m": _unit(raw["raw_m"]), "feats_l": _unit(raw["raw_l"]),
                "overlap_logits": h[:, k], "saliency_logits": h[:, k + 1]}


def _unit(x: torch.Tensor) -> torch.Tensor:
    """Rows divided by their norm (the release's, no epsilon; a zero row stays finite at 0)."""
    return x / x.norm(dim=1, keepdim=True).clamp_min(1e-30)


def _check_batch(batch: dict, config: GCNetConfig) -> None:
    levels = config.inputs.num_levels
    for key, count in (("points", levels), ("lengths", levels), ("neighbors", levels), ("subsampling", levels - 1),
                       ("upsampling", levels - 1)):
        if key not in batch:
            raise ValueError(f"batch is missing {key!r} (build it with gcnet.model.inputs.prepare_pair)")
        if len(batch[key]) != count:
            raise ValueError(f"batch[{key!r}] has {len(batch[key])} levels, the model expects {count}")
    for level, lens in enumerate(batch["lengths"]):
        if len(lens) != 2:
            raise ValueError(f"GCNet takes one pair per batch: lengths[{level}] must have 2 entries, got {len(lens)}")
        if int(lens.min()) < 1:
            raise ValueError(f"both clouds need at least one point at level {level}, got lengths {lens.tolist()}")
    coarse = batch["lengths"][-1]
    if int(coarse.min()) < 2:  # a lone superpoint has no neighbour for the graph encoder's EdgeConvs
        raise ValueError(f"both clouds need at least 2 points at the coarsest level {levels - 1} (the graph encoder "
                         f"links every superpoint to its nearest others), got lengths {coarse.tolist()}: a cloud is too "
                         "small for this configuration's voxel size")
    if config.network.use_gge:
        if "normals" not in batch:
            raise ValueError("batch has no 'normals' (coarsest-level normals) but the model uses GGE")
        if tuple(batch["normals"].shape) != tuple(batch["points"][-1].shape):
            raise ValueError(f"batch['normals'] has shape {tuple(batch['normals'].shape)}, expected "
                             f"{tuple(batch['points'][-1].shape)} (one normal per coarsest-level point)")


def build_model(config="3dmatch", **overrides) -> GCNet:
    """The GCNet network for a preset name ("3dmatch", "kitti", "mvp", "small", "tiny"), a YAML
    path, a dict or a GCNetConfig (keyword overrides applied on top)."""
    return GCNet(get_config(config, **overrides))


def count_parameters(model: nn.Module, *, trainable_only: bool = True) -> int:
    """Number of parameter values; ``trainable_only=False`` also counts the KPConv kernel
    points (parameters without gradient, as in the release's count)."""
    return sum(math.prod(p.shape) for p in model.parameters() if p.requires_grad or not trainable_only)
