"""Geometry-guided encoding (GGE, paper section 3.3) on the superpoints of both clouds.

G: a PointNet over the point pair features of every superpoint's neighbours (within the PPF
   radius, at most K, the superpoint itself included): input (x_i, x_j - x_i, PPF_ij),
   10 channels, 1x1 layers [D, 2D, D], max over the neighbours. Only the real (unpadded) pairs
   are computed; the max is a scatter-max onto their superpoint.
H: the semantic branch, two DGCNN EdgeConvs on the k nearest superpoints (self excluded):
   edge features cat(f_j - f_i, f_i); H = MLP(cat(f, h1, h2)).
Output: MLP(cat(G, H)) 2D -> 2D -> D; with ``geometric=False`` (the ablation without GGE) H alone.

Shapes: coords (N, 3), features (N, D), lengths (B,) superpoints per cloud; PPF inputs as in
the batch ("ppf_neighbors" (N, K) padded with N, "ppf" (N, K, 4)).
"""

from __future__ import annotations

import torch
from torch import nn

from .layers import segment_instance_norm

__all__ = ["GGE", "spatial_knn", "EdgeConv"]


def spatial_knn(coords: torch.Tensor, lengths, k: int) -> torch.Tensor:
    """(N, k') int64 indices of the k nearest other points of the same cloud (k' = min(k, the
    smallest cloud size - 1), at least 1; a cloud of one point lists itself)."""
    sizes = [int(v) for v in lengths]
    k_eff = max(1, min([k] + [s - 1 for s in sizes if s > 0]))
    out, start = [], 0
    for size in sizes:
        if size == 0:
            continue
        pts = coords[start:start + size]
        dist = torch.cdist(pts, pts)
        if size > 1:
            dist.fill_diagonal_(float("inf"))
        take = min(k_eff, size)
        idx = dist.topk(take, dim=1, largest=False).indices
        if take < k_eff:  # a one-point cloud: repeat itself
            idx = idx.expand(size, k_eff) if size == 1 else torch.cat([idx, idx[:, :1].expand(-1, k_eff - take)], 1)
        out.append(idx + start)
        start += size
    return torch.cat(out, 0) if out else coords.new_zeros((0, k_eff), dtype=torch.long)


def _edge_lengths(lengths, k: int) -> list[int]:
    return [int(v) * k for v in lengths]


class EdgeConv(nn.Module):
    """One EdgeConv: Linear(cat(f_j - f_i, f_i)) -> per-cloud instance norm -> LeakyReLU(0.2)
    -> max over the k neighbours. The linear map is applied to f before gathering
    (W [f_j - f_i; f_i] = W_a f_j + (W_b - W_a) f_i), so it costs N, not N k, products."""

    def __init__(self, in_dim: int, out_dim: int):
        super().__init__()
        self.linear = nn.Linear(2 * in_dim, out_dim, bias=False)
        self.in_dim = in_dim

    def forward(self, features: torch.Tensor, knn: torch.Tensor, lengths) -> torch.Tensor:
        w_a, w_b = self.linear.weight[:, : self.in_dim], self.linear.weight[:, self.in_dim:]
        neighbour_part = features @ w_a.T
        centre_part = features @ (w_b - w_a).T
        edges = neighbour_part[knn] + centre_part[:, None, :]  # (N, k, C)
        n, k, c = edges.shape
        edges = segment_instance_norm(edges.reshape(n * k, c), _edge_lengths(lengths, k), inplace=True, slope=0.2)
        return edges.reshape(n, k, c).max(dim=1).values


class _PairPointNet(nn.Module):
    """PointNet over the valid superpoint pairs: 10 -> D -> 2D -> D, scatter-max per superpoint."""

    def __init__(self, dim: int):
        super().__init__()
        self.l1 = nn.Linear(10, dim, bias=False)
        self.l2 = nn.Linear(dim, 2 * dim, bias=False)
        self.l3 = nn.Linear(2 * dim, dim)

    def forward(self, coords, lengths, ppf_neighbors, ppf) -> torch.Tensor:
        n = coords.shape[0]
        valid = ppf_neighbors < n
        rows, cols = valid.nonzero(as_tuple=True)
        j = ppf_neighbors[rows, cols]
        pair_input = torch.cat([coords[rows], coords[j] - coords[rows], ppf[rows, cols]], dim=1)
        # Pairs are grouped by superpoint row, and rows by cloud, so per-cloud pair counts
        # give the instance-norm segments directly.
        row_counts = valid.sum(1)
        pair_lengths = [int(seg.sum()) for seg in torch.split(row_counts, [int(v) for v in lengths])]
        x = segment_instance_norm(self.l1(pair_input), pair_lengths, inplace=True, slope=0.0)
        x = segment_instance_norm(self.l2(x), pair_lengths, inplace=True, slope=0.0)
        x = self.l3(x)
        out = x.new_full((n, x.shape[1]), float("-inf"))
        out = out.scatter_reduce(0, rows[:, None].expand_as(x), x, reduce="amax", include_self=True)
        return torch.where(torch.isinf(out), torch.zeros_like(out), out)


class GGE(nn.Module):
    """Geometry-guided encoding of D-dimensional superpoint features (D in, D out)."""

    def __init__(self, dim: int, knn: int = 10, *, geometric: bool = True):
        super().__init__()
        self.k = knn
        self.geometric = geometric
        self.edge1 = EdgeConv(dim, dim)
        self.edge2 = EdgeConv(dim, 2 * dim)
        self.semantic_out = nn.Linear(4 * dim, dim, bias=False)
        if geometric:
            self.pointnet = _PairPointNet(dim)
            self.fuse1 = nn.Linear(2 * dim, 2 * dim, bias=False)
            self.fuse2 = nn.Linear(2 * dim, dim)

    def forward(self, coords, features, lengths, ppf_neighbors=None, ppf=None, knn=None) -> torch.Tensor:
        if knn is None:
            knn = spatial_knn(coords, lengths, self.k)
        h1 = self.edge1(features, knn, lengths)
        h2 = self.edge2(h1, knn, lengths)
        h = self.semantic_out(torch.cat([features, h1, h2], dim=1))
        h = segment_instance_norm(h, lengths, inplace=True, slope=0.2)
        if not self.geometric:
            return h
        if ppf_neighbors is None or ppf is None:
            raise ValueError("GGE with geometric encoding needs ppf_neighbors and ppf")
        g = self.pointnet(coords, lengths, ppf_neighbors, ppf)
        fused = segment_instance_norm(self.fuse1(torch.cat([g, h], dim=1)), lengths, inplace=True, slope=0.0)
        return self.fuse2(fused)
