"""Rigid KPConv (Thomas et al. 2019) and the KP-FCNN residual blocks, as gathers and matmuls.

A KPConv output at query x is  sum_k sum_j h_k(y_j - x) f_j W_k  over the neighbours y_j of x,
with the linear influence h_k(d) = max(0, 1 - |d - p_k| / sigma) of kernel point p_k. The
influences depend only on geometry, so they are computed once per pyramid level and
neighbour list (``KernelInfluence``) and shared by every layer that convolves there.

Neighbour lists are (M, K) int64 indices into the supports, padded with N (the support count):
padded entries get a far-away coordinate, hence zero influence, and zero features.
"""

from __future__ import annotations

import functools
import math

import numpy as np
import torch
from torch import nn

from .. import _native
from .kernel_points import kernel_points
from .layers import Unary, safe_index, segment_instance_norm

__all__ = ["KernelInfluence", "KPConv", "SimpleBlock", "ResidualBlock", "max_pool", "torch_influence"]

_FAR = 1e6


def _native_ok(*tensors: torch.Tensor) -> bool:
    """The native loops serve CPU tensors when no gradient is being recorded through them."""
    if any(t.device.type != "cpu" for t in tensors):
        return False
    return not (torch.is_grad_enabled() and any(t.requires_grad for t in tensors))


def _modifiable_pair(x: torch.Tensor, skip: torch.Tensor) -> bool:
    """x may be overwritten (no gradient is being recorded through x or skip)."""
    return not (torch.is_grad_enabled() and (x.requires_grad or skip.requires_grad))


def _numpy(t: torch.Tensor, dtype) -> np.ndarray:
    return t.detach().to(dtype).contiguous().numpy()


def torch_influence(queries, supports, neighbors, kernel_pts: torch.Tensor, sigma: float) -> torch.Tensor:
    """The (M, P, K) influences in torch ops (the GPU path; the CPU uses the native loop)."""
    kp = kernel_pts.to(queries.device, queries.dtype)
    padded = torch.cat([supports, supports.new_full((1, 3), _FAR)], dim=0)
    rel = padded[neighbors] - queries[:, None, :]  # (M, K, 3)
    # |rel - p|^2 expanded: the (M, K, P) distances need one matmul, no (M, K, P, 3) tensor.
    dist2 = (rel * rel).sum(-1, keepdim=True) - 2.0 * rel @ kp.T + (kp * kp).sum(-1)
    dist = dist2.clamp_min(0.0).sqrt_()
    return (1.0 - dist / sigma).clamp_min_(0.0).transpose(1, 2).contiguous()


class KernelInfluence:
    """Linear kernel-point influences of one neighbour list: a (M, P, K) tensor, P kernel points.

    Args:
        queries: (M, 3) float query points.
        supports: (N, 3) float support points.
        neighbors: (M, K) int64 support indices, padded with N.
        radius: convolution radius (kernel points lie within KERNEL_RATIO * radius).
        sigma: influence extent of each kernel point.
        num_kernel_points: P.
    """

    def __init__(self, queries, supports, neighbors, radius: float, sigma: float, num_kernel_points: int):
        kp_np = kernel_points(num_kernel_points, radius)
        n = supports.shape[0]
        if queries.device.type == "cpu":  # geometry never needs a gradient: one native pass
            weights = _native.kernel_influence(_numpy(queries, torch.float32), _numpy(supports, torch.float32),
                                               _numpy(neighbors, torch.int64), kp_np, float(sigma),
                                               torch.get_num_threads())
            self.weights = torch.from_numpy(weights)
        else:
            self.weights = torch_influence(queries, supports, neighbors, torch.from_numpy(kp_np), sigma)
        self.raw_neighbors = neighbors  # with the sentinel, for the native loops
        self.num_supports = n

    @functools.cached_property
    def neighbors(self) -> torch.Tensor:
        """The list without padding (``safe_index``), for torch gathers: padding has zero
        weight. Built only when a torch path asks, not on native CPU inference."""
        return safe_index(self.raw_neighbors, self.num_supports)


class KPConv(nn.Module):
    """Rigid KPConv with sum aggregation; weights (P, C_in, C_out), no bias."""

    def __init__(self, in_dim: int, out_dim: int, num_kernel_points: int = 15):
        super().__init__()
        self.in_dim, self.out_dim, self.num_kernel_points = in_dim, out_dim, num_kernel_points
        self.weight = nn.Parameter(torch.empty(num_kernel_points, in_dim, out_dim))
        # Kaiming-uniform over the fan-in of one output (all kernel points x input channels).
        bound = 1.0 / math.sqrt(num_kernel_points * in_dim)
        nn.init.uniform_(self.weight, -bound, bound)

    def forward(self, features: torch.Tensor, influence: KernelInfluence) -> torch.Tensor:
        if features.shape[0] != influence.num_supports:
            raise ValueError(f"KPConv got {features.shape[0]} support features for {influence.num_supports} supports")
        if influence.weights.shape[1] != self.num_kernel_points:
            raise ValueError("influence computed for a different number of kernel points")
        if _native_ok(features, influence.weights) and features.dtype == torch.float32:
            # Streams each neighbour's features once instead of materialising (M, K, C_in).
            weighted = torch.from_numpy(_native.kernel_aggregate(
                _numpy(features, torch.float32), _numpy(influence.raw_neighbors, torch.int64),
                influence.weights.numpy(), torch.get_num_threads()))
        else:
            gathered = features[influence.neighbors]  # (M, K, C_in)
            weighted = torch.bmm(influence.weights, gathered)  # (M, P, C_in)
        flat = weighted.reshape(weighted.shape[0], -1)
        return flat @ self.weight.reshape(-1, self.out_dim)


def max_pool(features: torch.Tensor, influence_or_neighbors) -> torch.Tensor:
    """Max over each query's neighbours (padding never wins): a KernelInfluence's list, or a
    padding-free (``safe_index``) neighbour tensor."""
    if isinstance(influence_or_neighbors, KernelInfluence):
        if _native_ok(features) and features.dtype == torch.float32:
            return torch.from_numpy(_native.neighbor_max(_numpy(features, torch.float32),
                                                         _numpy(influence_or_neighbors.raw_neighbors, torch.int64),
                                                         torch.get_num_threads()))
        influence_or_neighbors = influence_or_neighbors.neighbors
    return features[influence_or_neighbors].max(dim=1).values


class SimpleBlock(nn.Module):
    """KPConv -> per-cloud instance norm -> LeakyReLU(0.1): the first layer of the encoder."""

    def __init__(self, in_dim: int, out_dim: int, num_kernel_points: int = 15):
        super().__init__()
        self.conv = KPConv(in_dim, out_dim, num_kernel_points)

    def forward(self, features, influence: KernelInfluence, lengths) -> torch.Tensor:
        return segment_instance_norm(self.conv(features, influence), lengths, inplace=True, slope=0.1)


class ResidualBlock(nn.Module):
    """KP-FCNN bottleneck residual block: unary (C_in -> C_out/4), KPConv, unary (-> C_out),
    plus a shortcut (max-pooled over the neighbours when strided, a unary when widths differ).

    ``strided=True`` convolves from level l onto the points of level l + 1 (the influence then
    belongs to the pooling neighbour list)."""

    def __init__(self, in_dim: int, out_dim: int, *, strided: bool = False, num_kernel_points: int = 15):
        super().__init__()
        mid = out_dim // 4
        self.strided = strided
        self.reduce = Unary(in_dim, mid) if in_dim != mid else None
        self.conv = KPConv(mid, mid, num_kernel_points)
        self.expand = nn.Linear(mid, out_dim, bias=False)
        self.shortcut = nn.Linear(in_dim, out_dim, bias=False) if in_dim != out_dim else None

    def forward(self, features, influence: KernelInfluence, in_lengths, out_lengths) -> torch.Tensor:
        x = self.reduce(features, in_lengths) if self.reduce is not None else features
        x = segment_instance_norm(self.conv(x, influence), out_lengths, inplace=True, slope=0.1)
        x = segment_instance_norm(self.expand(x), out_lengths, inplace=True)
        skip = max_pool(features, influence) if self.strided else features
        if self.shortcut is not None:
            skip = segment_instance_norm(self.shortcut(skip), out_lengths, inplace=True)
        if _modifiable_pair(x, skip):
            return nn.functional.leaky_relu_(x.add_(skip), 0.1)
        return nn.functional.leaky_relu(x + skip, 0.1)
