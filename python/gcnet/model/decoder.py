"""Pyramid hierarchy decoder (PHD, paper section 3.1): three branches from three levels.

With c the coarsest level and widths w_l of the encoder skips:
  h starts from the interacted superpoint features (D + 2 channels) at level c,
  m from the encoder skip at level c - 1, l from the skip at level c - 2.
Every step down is Unary(cat(Up(x), skip_l)) with Up the nearest coarser point; the widths are
w_l / 4 (+1 at level c - 1) and, at level 0, C (+2 for h: overlap and saliency logits) through
a plain linear layer. 3DMatch: h 770 -> 129, 385 -> 64, 192 -> 34; m 512 -> 129, 385 -> 64,
192 -> 32; l 256 -> 64, 192 -> 32.

``branches=("h",)`` (the ablation without PHD) decodes h alone.
"""

from __future__ import annotations

import torch
from torch import nn

from .layers import Unary, gather_rows

__all__ = ["PyramidDecoder"]


def _width(level: int, coarsest: int, skip_widths: list[int], final: int, extra: int) -> int:
    if level == 0:
        return final + extra
    return skip_widths[level] // 4 + (1 if level == coarsest - 1 else 0)


class _Branch(nn.Module):
    def __init__(self, start: int, in_dim: int, coarsest: int, skip_widths: list[int], final: int, extra: int,
                 from_skip: bool):
        super().__init__()
        self.start, self.from_skip = start, from_skip
        self.steps = nn.ModuleList()
        level, dim = start, in_dim
        if from_skip:  # the first MLP acts on the encoder skip in place
            out = _width(level, coarsest, skip_widths, final, extra)
            self.steps.append(Unary(dim, out, plain=level == 0))
            dim = out
        while level > 0:
            level -= 1
            out = _width(level, coarsest, skip_widths, final, extra)
            self.steps.append(Unary(dim + skip_widths[level], out, plain=level == 0))
            dim = out
        self.out_dim = dim

    def forward(self, x, skips, upsampling, lengths):
        level, steps = self.start, iter(self.steps)
        if self.from_skip:
            x = next(steps)(x, lengths[level])
        while level > 0:
            level -= 1
            nearest = upsampling[level][:, 0]
            # Every fine point has a coarse point within reach; the padded gather is the fallback.
            up = x[nearest] if int(nearest.max()) < x.shape[0] else gather_rows(x, nearest[:, None]).squeeze(1)
            x = next(steps)(torch.cat([up, skips[level]], dim=1), lengths[level])
        return x


class PyramidDecoder(nn.Module):
    def __init__(self, coarse_dim: int, skip_widths: list[int], final_feats: int, *, branches=("h", "m", "l")):
        super().__init__()
        coarsest = len(skip_widths) - 1
        if coarsest < 1:
            raise ValueError("the decoder needs at least two pyramid levels")
        self.final_feats = final_feats
        self.branches = nn.ModuleDict()
        self.branches["h"] = _Branch(coarsest, coarse_dim, coarsest, skip_widths, final_feats, 2, from_skip=False)
        for offset, name in ((1, "m"), (2, "l")):
            if name in branches and coarsest - offset >= 0:
                start = coarsest - offset
                self.branches[name] = _Branch(start, skip_widths[start], coarsest, skip_widths, final_feats, 0,
                                              from_skip=True)

    def forward(self, coarse, skips, upsampling, lengths) -> dict[str, torch.Tensor]:
        """coarse (N_c, coarse_dim) at the coarsest level; skips[l] (N_l, w_l); upsampling[l]
        (N_l, >=1) nearest level-(l+1) rows; lengths[l] per-cloud counts. Returns L2-normalised
        (N_0, C) "feats_h/m/l" (copies of h for absent branches) and the two logits."""
        h = self.branches["h"](coarse, skips, upsampling, lengths)
        c = self.final_feats
        out = {"feats_h": nn.functional.normalize(h[:, :c], dim=1), "overlap_logits": h[:, c],
               "saliency_logits": h[:, c + 1]}
        for name in ("m", "l"):
            if name in self.branches:
                out[f"feats_{name}"] = nn.functional.normalize(
                    self.branches[name](skips[self.branches[name].start], skips, upsampling, lengths), dim=1)
            else:
                out[f"feats_{name}"] = out["feats_h"]
        return out
