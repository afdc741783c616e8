"""Geometry-guided encoding (GGE, paper section 3.3) of the superpoints, one cloud at a time.

Every module here sees ONE cloud (the release calls them on the source and on the target
separately), so each instance norm is over that cloud's rows.

G (``PPFEncoder``): a PointNet over each superpoint's ball (radius ``ppf_radius``): the first
   ``ppf_k`` neighbours in index order, the ball padded by repeating its first member (the
   release's ball query, which does not sort by distance). Input per pair (i, j):
   (x_i, d = x_j - x_i, angle(n_i, d), angle(n_j, d), angle(n_i, n_j), |d|), 10 channels; three
   1x1 layers, each instance norm (over the cloud's balls, padding included) + ReLU; max over
   the ball. Normals are used as given (the coarse normals are unnormalised averages).
H (``GraphEncoder``): two DGCNN EdgeConvs on the k nearest other superpoints, edge input
   cat(f_i, f_j - f_i), instance norm + LeakyReLU(0.2), max over the k; then
   Linear(cat(f, h1, h2)) + instance norm + LeakyReLU(0.2).
Output: two biased 1x1 layers on cat(G, H), each instance norm + LeakyReLU(0.2);
``geometric=False`` (the ablation without GGE, the release's "gcn" layer) is H alone.

Shapes: coords (N, 3) float32, features (N, D), normals (N, 3); returns (N, D).
"""

from __future__ import annotations

import torch
from torch import nn

from .layers import segment_instance_norm

__all__ = ["GGE", "GraphEncoder", "PPFEncoder", "square_distances", "knn_graph", "ball_groups", "pair_angles",
           "ppf_inputs"]


def square_distances(a: torch.Tensor, b: torch.Tensor) -> torch.Tensor:
    """(N, M) squared distances |a_i|^2 + |b_j|^2 - 2 a_i.b_j, clamped at 1e-8: the release's
    formula, kept so that neighbour choices at near-ties fall the same way."""
    d = (a * a).sum(-1)[:, None] + (b * b).sum(-1)[None, :]
    d -= 2.0 * (a @ b.T)
    return d.clamp_min_(1e-8)


def knn_graph(coords: torch.Tensor, k: int) -> torch.Tensor:
    """(N, min(k, N - 1)) indices of each point's nearest other points (the nearest, itself, dropped)."""
    n = coords.shape[0]
    return square_distances(coords, coords).topk(min(n, k + 1), dim=1, largest=False, sorted=True).indices[:, 1:]


def ball_groups(coords: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """(N, min(k, N)) the first k indices (ascending) within ``radius`` of each point, missing
    slots filled with the row's first index (every point is in its own ball)."""
    n = coords.shape[0]
    inside = square_distances(coords, coords) <= radius * radius
    index = torch.arange(n, device=coords.device).expand(n, n)
    groups = torch.where(inside, index, torch.full_like(index, n)).sort(dim=1).values[:, :k]
    return torch.where(groups == n, groups[:, :1].expand_as(groups), groups)


def pair_angles(v1: torch.Tensor, v2: torch.Tensor) -> torch.Tensor:
    """atan2(|v1 x v2|, v1.v2) along the last axis: 0 when either vector is zero."""
    return torch.atan2(torch.linalg.cross(v1, v2, dim=-1).norm(dim=-1), (v1 * v2).sum(-1))


def ppf_inputs(coords: torch.Tensor, normals: torch.Tensor, radius: float, k: int) -> torch.Tensor:
    """(N, K, 10) the PointNet input of every ball entry: (x_i, d = x_j - x_i, angle(n_i, d),
    angle(n_j, d), angle(n_i, n_j), |d|), over ``ball_groups(coords, radius, k)``."""
    groups = ball_groups(coords, radius, k)  # (N, K)
    d = coords[groups] - coords[:, None, :]  # (N, K, 3)
    n_i, n_j = normals[:, None, :].expand_as(d), normals[groups]
    ppf = torch.stack([pair_angles(n_i, d), pair_angles(n_j, d), pair_angles(n_i, n_j), d.norm(dim=-1)], -1)
    return torch.cat([coords[:, None, :].expand_as(d), d, ppf], dim=-1)


class PPFEncoder(nn.Module):
    """G: PointNet over the point pair features of each superpoint's ball; widths ``dims``."""

    def __init__(self, dims: list[int], k: int, radius: float):
        super().__init__()
        self.k, self.radius = int(k), float(radius)
        self.layers = nn.ModuleList()
        in_dim = 10
        for out_dim in dims:
            self.layers.append(nn.Linear(in_dim, out_dim, bias=False))
            in_dim = out_dim

    def forward(self, coords: torch.Tensor, normals: torch.Tensor, inputs: torch.Tensor | None = None):
        """``inputs``: ``ppf_inputs`` of these coords and normals, when the caller has them."""
        if inputs is None:
            inputs = ppf_inputs(coords, normals, self.radius, self.k)
        n, k, _ = inputs.shape
        x = inputs.reshape(n * k, 10)
        for layer in self.layers:
            x = segment_instance_norm(layer(x), [n * k], inplace=True, slope=0.0)
        return x.reshape(n, k, -1).max(dim=1).values


class _EdgeConv(nn.Module):
    """Linear(cat(f_i, f_j - f_i)) -> instance norm over the cloud's edges -> LeakyReLU(0.2) ->
    max over the k neighbours. The product is split (W [f_i; f_j - f_i] = (W_a - W_b) f_i +
    W_b f_j) so it costs N, not N k, products."""

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.in_dim = in_dim
        self.linear = nn.Linear(2 * in_dim, out_dim, bias=False)

    def forward(self, features: torch.Tensor, knn: torch.Tensor) -> torch.Tensor:
        w_a, w_b = self.linear.weight[:, : self.in_dim], self.linear.weight[:, self.in_dim:]
        edges = (features @ w_b.T)[knn] + (features @ (w_a - w_b).T)[:, None, :]  # (N, k, C)
        n, k, c = edges.shape
        edges = segment_instance_norm(edges.reshape(n * k, c), [n * k], inplace=True, slope=0.2)
        return edges.reshape(n, k, c).max(dim=1).values


class GraphEncoder(nn.Module):
    """H: two EdgeConvs on the superpoints' k-nearest graph, then a fusing linear layer (D -> D)."""

    def __init__(self, dim: int, k: int):
        super().__init__()
        self.k = int(k)
        self.edge1 = _EdgeConv(dim, dim)
        self.edge2 = _EdgeConv(dim, 2 * dim)
        self.out = nn.Linear(4 * dim, dim, bias=False)

    def forward(self, coords: torch.Tensor, features: torch.Tensor, knn: torch.Tensor | None = None):
        """``knn``: ``knn_graph(coords, k)``, when the caller has it."""
        if knn is None:
            knn = knn_graph(coords, self.k)
        h1 = self.edge1(features, knn)
        h2 = self.edge2(h1, knn)
        h = self.out(torch.cat([features, h1, h2], dim=1))
        return segment_instance_norm(h, [h.shape[0]], inplace=True, slope=0.2)


class GGE(nn.Module):
    """Geometry-guided encoding of D-dimensional superpoint features of one cloud (D in, D out).

    ``bottleneck=True`` (the release's KITTI setting) gives G widths [D/2, D, D/2] instead of
    [D, 2D, D]."""

    def __init__(self, dim: int, *, knn: int = 10, ppf_k: int = 64, ppf_radius: float = 0.8,
                 bottleneck: bool = False, geometric: bool = True):
        super().__init__()
        self.geometric = geometric
        self.graph = GraphEncoder(dim, knn)
        if geometric:
            dims = [dim // 2, dim, dim // 2] if bottleneck else [dim, 2 * dim, dim]
            self.ppf = PPFEncoder(dims, ppf_k, ppf_radius)
            fused = dims[-1] + dim
            self.fuse1 = nn.Linear(fused, fused)
            self.fuse2 = nn.Linear(fused, dim)

    def forward(self, coords: torch.Tensor, features: torch.Tensor, normals: torch.Tensor | None = None, *,
                knn: torch.Tensor | None = None, ppf_input: torch.Tensor | None = None):
        """``knn`` / ``ppf_input``: the cloud's graph and PPF inputs, which depend on geometry
        only, so the two GGE blocks of a forward can share them (computed here when absent)."""
        h = self.graph(coords, features, knn)
        if not self.geometric:
            return h
        if normals is None:
            raise ValueError("GGE with geometric encoding needs the superpoint normals")
        g = self.ppf(coords, normals, ppf_input)
        n = h.shape[0]
        x = segment_instance_norm(self.fuse1(torch.cat([g, h], dim=1)), [n], inplace=True, slope=0.2)
        return segment_instance_norm(self.fuse2(x), [n], inplace=True, slope=0.2)
