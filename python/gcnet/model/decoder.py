"""Pyramid hierarchy decoder (PHD, paper section 3.1), built from the decoder part of the block list.

The decoder blocks form stages, one per "nearest_upsample": stage s brings the features from
level c - s to level c - s - 1 (c the coarsest level), concatenates that level's encoder skip,
then applies the stage's unary blocks. Widths follow the release: the h branch starts at D + 2
channels (the interacted superpoint features, attention and overlap scores); every stage
halves it (integer division) and each unary maps to it; "last_unary" is a plain biased
linear layer to C (+ 2 for h: the overlap and saliency logits).

Branch m starts at stage 0 from the encoder skip of level c - 1 alone (its first unary reads
that skip), branch l at stage 1 from the skip of level c - 2; after their start they follow
h's steps with their own weights. 3DMatch: h 770 -> 129, 385 -> 64, 192 -> 34; m 512 -> 129,
385 -> 64, 192 -> 32; l 256 -> 64, 192 -> 32. ``branches=("h",)`` (the ablation without PHD)
decodes h alone.
"""

from __future__ import annotations

import torch
from torch import nn

from .layers import Unary

__all__ = ["PyramidDecoder", "decoder_stages"]


def decoder_stages(blocks: list[str]) -> list[list[str]]:
    """The unary block names of every stage (the decoder part of ``blocks`` split at upsamplings)."""
    decoder = blocks[blocks.index("nearest_upsample"):]
    stages: list[list[str]] = []
    for name in decoder:
        if name == "nearest_upsample":
            stages.append([])
        else:
            stages[-1].append(name)
    return stages


class _Branch(nn.Module):
    """One decoder branch starting at ``start_stage``, from the upsampled coarse features or
    (``from_skip``) from that stage's encoder skip alone; ``steps[i]`` is its i-th unary."""

    def __init__(self, stages: list[list[str]], start_stage: int, from_skip: bool, coarse_dim: int,
                 skip_widths: list[int], final: int, extra: int):
        super().__init__()
        coarsest = len(skip_widths) - 1
        self.start_stage, self.from_skip = start_stage, from_skip
        self.stage_sizes = [len(stage) for stage in stages[start_stage:]]
        self.steps = nn.ModuleList()
        width = coarse_dim
        in_dim = coarse_dim
        for s, stage in enumerate(stages):
            level = coarsest - s - 1
            first_in = skip_widths[level] if s == start_stage and from_skip else in_dim + skip_widths[level]
            width //= 2
            for u, name in enumerate(stage):
                block_in = first_in if u == 0 else in_dim
                if s >= start_stage:
                    if name == "last_unary":
                        self.steps.append(Unary(block_in, final + extra, plain=True))
                    else:
                        self.steps.append(Unary(block_in, width))
                in_dim = final + extra if name == "last_unary" else width

    def forward(self, coarse, skips, upsampling, norm_lengths):
        coarsest = len(skips) - 1
        steps = iter(self.steps)
        x = coarse
        for s, size in enumerate(self.stage_sizes, start=self.start_stage):
            level = coarsest - s - 1
            if s == self.start_stage and self.from_skip:
                x = skips[level]
            else:
                x = torch.cat([x[upsampling[level][:, 0]], skips[level]], dim=1)
            for _ in range(size):
                x = next(steps)(x, norm_lengths[level])
        return x


class PyramidDecoder(nn.Module):
    def __init__(self, blocks: list[str], coarse_dim: int, skip_widths: list[int], final_feats: int, *,
                 branches=("h", "m", "l")):
        super().__init__()
        stages = decoder_stages(blocks)
        if len(stages) != len(skip_widths) - 1:
            raise ValueError(f"the decoder has {len(stages)} upsamplings for {len(skip_widths)} levels")
        self.final_feats = final_feats
        self.branches = nn.ModuleDict()
        self.branches["h"] = _Branch(stages, 0, False, coarse_dim, skip_widths, final_feats, 2)
        for start, name in ((0, "m"), (1, "l")):
            if name in branches and start < len(stages):
                self.branches[name] = _Branch(stages, start, True, coarse_dim, skip_widths, final_feats, 0)

    def forward(self, coarse, skips, upsampling, norm_lengths) -> dict[str, torch.Tensor]:
        """coarse (N_c, coarse_dim) at the coarsest level; skips[l] (N_l, w_l); upsampling[l]
        (N_l, >=1) nearest level-(l+1) rows; norm_lengths[l] the instance-norm segments.
        Returns "raw_h" (N_0, C + 2) and "raw_m", "raw_l" (N_0, C) before normalisation (copies
        of h's descriptor part for absent branches)."""
        h = self.branches["h"](coarse, skips, upsampling, norm_lengths)
        out = {"raw_h": h}
        for name in ("m", "l"):
            if name in self.branches:
                out[f"raw_{name}"] = self.branches[name](None, skips, upsampling, norm_lengths)
            else:
                out[f"raw_{name}"] = h[:, : self.final_feats]
        return out
