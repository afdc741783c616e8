"""Rigid KPConv (Thomas et al. 2019) and the KP-FCNN blocks, as the authors' GCNet defines them.

A KPConv output at query x is

    (1 / n_x) * sum_k sum_j h_k(y_j - x) f_j W_k,    h_k(d) = max(0, 1 - sqrt(|d - p_k|^2 + 1e-8) / sigma)

over the neighbours y_j of x, with n_x the number of neighbours whose feature row sums to more
than 0 (at least 1): the release's normalisation, which is data dependent, so it is recomputed
from the features at every call. Every KPConv owns its kernel points p_k (a state-dict entry,
loaded with the weights, never regenerated: the release rotates and jitters them per layer).

Neighbour lists are (M, K) int64 indices into the supports, padded with N (the support count).
Padding contributes nothing to the sum; in the max-pool shortcut it counts as a zero feature
row, as in the release (a padded row's maximum is clamped at 0).
"""

from __future__ import annotations

import math

import numpy as np
import torch
from torch import nn

from .. import _native
from .kernel_points import kernel_points as default_kernel_points
from .layers import Unary, gather_rows, segment_instance_norm

__all__ = ["KPConv", "SimpleBlock", "ResnetBlock", "max_pool", "torch_influence", "INFLUENCE_EPS"]

_FAR = 1e6
# Added to every squared point-to-kernel-point distance before the square root (the release's).
INFLUENCE_EPS = 1e-8


def _native_ok(*tensors: torch.Tensor) -> bool:
    """The native loops serve CPU tensors when no gradient is being recorded through them."""
    if any(t.device.type != "cpu" for t in tensors):
        return False
    return not (torch.is_grad_enabled() and any(t.requires_grad for t in tensors))


def _numpy(t: torch.Tensor, dtype) -> np.ndarray:
    return t.detach().to(dtype).contiguous().numpy()


def torch_influence(queries, supports, neighbors, kernel_pts: torch.Tensor, sigma: float) -> torch.Tensor:
    """The (M, P, K) influences in torch ops (GPU; the CPU uses the native loop). Differences
    are formed explicitly, not by expanding |a - b|^2, so small distances keep their digits."""
    kp = kernel_pts.to(queries.device, queries.dtype)
    padded = torch.cat([supports, supports.new_full((1, 3), _FAR)], dim=0)
    rel = padded[neighbors] - queries[:, None, :]  # (M, K, 3)
    diff = rel[:, :, None, :] - kp  # (M, K, P, 3)
    dist = ((diff * diff).sum(-1) + INFLUENCE_EPS).sqrt_()
    return (1.0 - dist / sigma).clamp_min_(0.0).transpose(1, 2).contiguous()


def influence(queries, supports, neighbors, kernel_pts: torch.Tensor, sigma: float) -> torch.Tensor:
    """Kernel-point influences (M, P, K) of one neighbour list; geometry never needs a gradient."""
    if queries.device.type == "cpu":
        return torch.from_numpy(_native.kernel_influence(
            _numpy(queries, torch.float32), _numpy(supports, torch.float32), _numpy(neighbors, torch.int64),
            _numpy(kernel_pts, torch.float32), float(sigma), torch.get_num_threads(), eps=INFLUENCE_EPS))
    return torch_influence(queries, supports, neighbors, kernel_pts.detach(), sigma)


def _positive_rows(features: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
    """(M, 1) count of each query's neighbours whose feature row sums to more than 0, at least 1."""
    positive = (features.detach().sum(dim=1) > 0).to(features.dtype)
    padded = torch.cat([positive, positive.new_zeros(1)])
    return padded[neighbors].sum(dim=1, keepdim=True).clamp_min_(1.0)


class KPConv(nn.Module):
    """Rigid KPConv with sum aggregation: ``weights`` (P, C_in, C_out), ``kernel_points`` (P, 3)
    (a parameter without gradient, as in the release), no bias.

    Args:
        in_dim, out_dim: feature widths.
        radius: the convolution radius (the neighbour search radius of the layer).
        sigma: influence extent of each kernel point.
        num_kernel_points: P.
        rotation_seed: fresh kernel points are the shared disposition rotated about z by an angle
            drawn from this seed (loaded weights replace them).
    """

    def __init__(self, in_dim: int, out_dim: int, radius: float, sigma: float, num_kernel_points: int = 15,
                 rotation_seed: int = 0):
        super().__init__()
        self.in_dim, self.out_dim, self.num_kernel_points = in_dim, out_dim, num_kernel_points
        self.radius, self.sigma = float(radius), float(sigma)
        self.weights = nn.Parameter(torch.empty(num_kernel_points, in_dim, out_dim))
        nn.init.kaiming_uniform_(self.weights, a=math.sqrt(5))
        angle = np.random.default_rng(rotation_seed).uniform(0.0, 2.0 * np.pi)
        c, s = math.cos(angle), math.sin(angle)
        rotation = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]], dtype=np.float32)
        points = default_kernel_points(num_kernel_points, radius) @ rotation
        self.kernel_points = nn.Parameter(torch.from_numpy(points.astype(np.float32)), requires_grad=False)

    def forward(self, queries, supports, features: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
        """queries (M, 3), supports (N, 3), features (N, C_in), neighbors (M, K) -> (M, C_out)."""
        if features.shape[0] != supports.shape[0]:
            raise ValueError(f"KPConv got {features.shape[0]} support features for {supports.shape[0]} supports")
        weights = influence(queries, supports, neighbors, self.kernel_points, self.sigma)
        if _native_ok(features) and features.dtype == torch.float32:
            # Streams each neighbour's features once instead of materialising (M, K, C_in).
            weighted = torch.from_numpy(_native.kernel_aggregate(
                _numpy(features, torch.float32), _numpy(neighbors, torch.int64), weights.numpy(),
                torch.get_num_threads()))
        else:
            gathered = gather_rows(features, neighbors)  # (M, K, C_in), zero rows for padding
            weighted = torch.bmm(weights.to(features.dtype), gathered)  # (M, P, C_in)
        out = weighted.reshape(weighted.shape[0], -1) @ self.weights.reshape(-1, self.out_dim)
        counts = _positive_rows(features, neighbors)
        return out / counts if out.requires_grad else out.div_(counts)


def max_pool(features: torch.Tensor, neighbors: torch.Tensor) -> torch.Tensor:
    """Max over each query's neighbours (M, K) with padding as a zero row (the release's)."""
    n = features.shape[0]
    padded_rows = (neighbors == n).any(dim=1, keepdim=True)
    if _native_ok(features) and features.dtype == torch.float32:
        best = torch.from_numpy(_native.neighbor_max(_numpy(features, torch.float32), _numpy(neighbors, torch.int64),
                                                     torch.get_num_threads()))
        return torch.where(padded_rows, best.clamp_min(0.0), best)
    return gather_rows(features, neighbors).max(dim=1).values


class SimpleBlock(nn.Module):
    """KPConv (C_in -> C_out) -> instance norm -> LeakyReLU(0.1): the first encoder block."""

    def __init__(self, in_dim: int, out_dim: int, radius: float, sigma: float, num_kernel_points: int = 15,
                 rotation_seed: int = 0):
        super().__init__()
        self.conv = KPConv(in_dim, out_dim, radius, sigma, num_kernel_points, rotation_seed)

    def forward(self, features, queries, supports, neighbors, norm_lengths) -> torch.Tensor:
        return segment_instance_norm(self.conv(queries, supports, features, neighbors), norm_lengths, inplace=True,
                                     slope=0.1)


class ResnetBlock(nn.Module):
    """KP-FCNN bottleneck residual block: unary (C_in -> C_out/4, omitted when equal), KPConv,
    norm + LeakyReLU, linear (-> C_out) + norm, plus a shortcut (max-pooled over the
    neighbours when strided, linear + norm when the widths differ), then LeakyReLU(0.1).

    A strided block convolves from level l onto the points of level l + 1 through the pooling
    list; the caller passes those queries and neighbours."""

    def __init__(self, in_dim: int, out_dim: int, radius: float, sigma: float, *, strided: bool = False,
                 num_kernel_points: int = 15, rotation_seed: int = 0):
        super().__init__()
        mid = out_dim // 4
        self.strided = strided
        self.reduce = Unary(in_dim, mid) if in_dim != mid else None
        self.conv = KPConv(mid, mid, radius, sigma, num_kernel_points, rotation_seed)
        self.expand = nn.Linear(mid, out_dim, bias=False)
        self.shortcut = nn.Linear(in_dim, out_dim, bias=False) if in_dim != out_dim else None

    def forward(self, features, queries, supports, neighbors, in_norm_lengths, out_norm_lengths) -> torch.Tensor:
        x = self.reduce(features, in_norm_lengths) if self.reduce is not None else features
        x = segment_instance_norm(self.conv(queries, supports, x, neighbors), out_norm_lengths, inplace=True,
                                  slope=0.1)
        x = segment_instance_norm(self.expand(x), out_norm_lengths, inplace=True)
        skip = max_pool(features, neighbors) if self.strided else features
        if self.shortcut is not None:
            skip = segment_instance_norm(self.shortcut(skip), out_norm_lengths, inplace=True)
        if not (torch.is_grad_enabled() and (x.requires_grad or skip.requires_grad)):
            return nn.functional.leaky_relu_(x.add_(skip), 0.1)
        return nn.functional.leaky_relu(x + skip, 0.1)
