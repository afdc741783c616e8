"""Cross-attention between the superpoints of the two clouds (paper eq. 4).

F_ca(X) = MLP2(F_X + MLP1(cat(head_1..head_h))),  head_i = softmax(Q_i K_i^T / sqrt(D_i)) V_i
with Q from X and K, V from Y. One module serves both directions (shared weights): X attends
to Y, then Y attends to the updated X.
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
        self.heads = num_heads
        self.q = nn.Linear(dim, dim)
        self.k = nn.Linear(dim, dim)
        self.v = nn.Linear(dim, dim)
        self.merge = nn.Linear(dim, dim)  # MLP1
        self.mlp_in = nn.Linear(dim, 2 * dim, bias=False)  # MLP2 = [D -> 2D -> D]
        self.mlp_out = nn.Linear(2 * dim, dim)

    def attend(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """x (n, D) attends to y (m, D); returns (n, D)."""
        n, d = x.shape
        split = lambda t: t.reshape(t.shape[0], self.heads, d // self.heads).transpose(0, 1)  # noqa: E731
        heads = nn.functional.scaled_dot_product_attention(split(self.q(x)), split(self.k(y)), split(self.v(y)))
        message = self.merge(heads.transpose(0, 1).reshape(n, d))
        hidden = self.mlp_in(x + message)
        hidden = segment_instance_norm(hidden, [n], inplace=True, slope=0.0)
        return self.mlp_out(hidden)

    def forward(self, x: torch.Tensor, y: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        x = self.attend(x, y)
        y = self.attend(y, x)
        return x, y
