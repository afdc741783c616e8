"""Cross-attention between the superpoints of the two clouds (paper eq. 4), as released.

    message = P(concat_h softmax(Q_h K_h^T / sqrt(D / H)) V_h),   Q = P_q(X), K = P_k(Y), V = P_v(Y)
    out     = MLP(cat(X, message))       MLP: biased 1x1 2D -> 2D, instance norm, ReLU, 1x1 2D -> D

``P`` is the output projection; ``P_q``, ``P_k``, ``P_v`` start as copies of it (the release
deep-copies one layer, so the four are equal at initialisation and trained apart). Heads
interleave the channels: channel c belongs to head c mod H (the release's reshape of (D, N)
into (D / H, H, N)). One module serves both directions with shared weights, the residual
outside: X <- X + out(X, Y), then Y <- Y + out(Y, X).
"""

from __future__ import annotations

import torch
from torch import nn

from .layers import segment_instance_norm

__all__ = ["CrossAttention"]


class CrossAttention(nn.Module):
    def __init__(self, dim: int, num_heads: int = 4):
        super().__init__()
        if dim % num_heads:
            raise ValueError(f"dim ({dim}) must be divisible by num_heads ({num_heads})")
        self.dim, self.heads = dim, num_heads
        self.project = nn.Linear(dim, dim)
        self.q = nn.Linear(dim, dim)
        self.k = nn.Linear(dim, dim)
        self.v = nn.Linear(dim, dim)
        for copy in (self.q, self.k, self.v):
            copy.load_state_dict(self.project.state_dict())
        self.mlp_in = nn.Linear(2 * dim, 2 * dim)
        self.mlp_out = nn.Linear(2 * dim, dim)

    def _split(self, t: torch.Tensor) -> torch.Tensor:
        """(N, D) -> (H, N, D / H) with channel c = d * H + h."""
        n = t.shape[0]
        return t.reshape(n, self.dim // self.heads, self.heads).permute(2, 0, 1)

    def message(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """x (n, D) attends to y (m, D): the block's output (n, D), before the residual."""
        n = x.shape[0]
        heads = nn.functional.scaled_dot_product_attention(self._split(self.q(x)), self._split(self.k(y)),
                                                           self._split(self.v(y)))  # (H, n, D / H)
        merged = self.project(heads.permute(1, 2, 0).reshape(n, self.dim))
        hidden = segment_instance_norm(self.mlp_in(torch.cat([x, merged], dim=1)), [n], inplace=True, slope=0.0)
        return self.mlp_out(hidden)

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = x + self.message(x, y)
        y = y + self.message(y, x)
        return x, y
