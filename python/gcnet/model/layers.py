"""Small building blocks shared by every part of the network.

Features are stacked point-major tensors (N, C) covering both clouds of a pair. Normalisation
is an instance norm over the segments of ``lengths``: the caller decides what a segment is (the
KPConv encoder and the decoder pass the whole stacked pair, as the release does, or each cloud
under ``norm_scope="cloud"``; the geometry-guided encoding and the attention pass one cloud).
"""

from __future__ import annotations

import torch
from torch import nn

__all__ = ["segment_instance_norm", "Unary", "gather_rows"]

_EPS = 1e-5


def _modifiable(x: torch.Tensor) -> bool:
    return not (torch.is_grad_enabled() and x.requires_grad)


def segment_instance_norm(x: torch.Tensor, lengths: torch.Tensor | list[int], *, inplace: bool = False,
                          slope: float | None = None) -> torch.Tensor:
    """Normalise every channel of ``x`` (N, C) to zero mean / unit variance within each
    segment of ``lengths`` (biased variance, eps 1e-5, as ``nn.InstanceNorm1d``), then apply
    LeakyReLU(``slope``) when a slope is given (0 = ReLU).

    ``inplace=True`` lets the function overwrite ``x`` when no gradient flows through it
    (inference): the statistics are taken per segment and each segment is normalised where it
    lies, which saves the concatenation of the normalised segments (a third of the cost)."""
    sizes = [int(v) for v in lengths]
    if sum(sizes) != x.shape[0]:
        raise ValueError(f"lengths sum to {sum(sizes)} but x has {x.shape[0]} rows")
    if inplace and _modifiable(x) and x.is_contiguous():
        for part in torch.split(x, sizes, dim=0):
            if part.shape[0] > 1:
                mean, var = torch.batch_norm_update_stats(part, None, None, 0.0)
                part.sub_(mean).mul_(torch.rsqrt(var + _EPS))
            else:
                part.zero_()
        return x if slope is None else nn.functional.leaky_relu_(x, slope)
    # batch_norm in training mode without running statistics is exactly a per-channel
    # normalisation over the rows, in one fused pass (var_mean + sub + mul took 3x as long).
    parts = [nn.functional.batch_norm(part, None, None, training=True, eps=_EPS) if part.shape[0] > 1
             else part - part for part in torch.split(x, sizes, dim=0) if part.shape[0] > 0]
    out = x if not parts else torch.cat(parts, dim=0) if len(parts) > 1 else parts[0]
    return out if slope is None else nn.functional.leaky_relu(out, slope)


class Unary(nn.Module):
    """Linear -> instance norm over the segments of ``lengths`` -> LeakyReLU(0.1);
    ``plain=True`` gives a biased Linear alone (the last layer of a branch)."""

    def __init__(self, in_dim: int, out_dim: int, *, plain: bool = False, slope: float = 0.1):
        super().__init__()
        self.plain = plain
        self.linear = nn.Linear(in_dim, out_dim, bias=plain)
        self.slope = slope

    def forward(self, x: torch.Tensor, lengths) -> torch.Tensor:
        x = self.linear(x)
        if self.plain:
            return x
        return segment_instance_norm(x, lengths, inplace=True, slope=self.slope)


def gather_rows(x: torch.Tensor, index: torch.Tensor, fill: float = 0.0) -> torch.Tensor:
    """``x`` (N, C) gathered by ``index`` (M, K) with the sentinel N mapping to ``fill``:
    returns (M, K, C)."""
    padded = torch.cat([x, x.new_full((1, x.shape[1]), fill)], dim=0)
    return padded[index]
