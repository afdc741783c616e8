"""The KP-FCNN encoder, built from the configuration's block list as the release builds it.

Walking the encoder part of ``config.blocks`` ("simple", "resnetb", "resnetb_strided"):
"simple" is a KPConv 1 -> first_feats / 2; every "resnetb" maps the running width to the
level's width w_l = first_feats * 2^l; "resnetb_strided" keeps the width, convolves level l
onto level l + 1 and opens the next level (radius and width doubled). 3DMatch: 64, 128 | 128,
256, 256 | 256, 512, 512 | 512, 1024, 1024. Level l convolves with radius
r_l = first_voxel * conv_radius * 2^l and influence extent sigma_l = first_voxel * kp_extent * 2^l.

``forward`` returns the feature map of every level (what enters each strided block, then the
last block's output): the decoder's skips, the last one the superpoint features.
"""

from __future__ import annotations

import torch
from torch import nn

from .config import GCNetConfig
from .kpconv import ResnetBlock, SimpleBlock

__all__ = ["KPFCNNEncoder", "encoder_widths", "encoder_blocks"]


def encoder_blocks(config: GCNetConfig) -> list[str]:
    blocks = config.blocks
    return blocks[: blocks.index("nearest_upsample")]


def encoder_widths(config: GCNetConfig) -> list[int]:
    """Feature width of every level's output (the decoder's skip widths)."""
    return [config.network.first_feats * 2**level for level in range(config.inputs.num_levels)]


class KPFCNNEncoder(nn.Module):
    def __init__(self, config: GCNetConfig):
        super().__init__()
        kp = config.network.num_kernel_points
        self.block_names = encoder_blocks(config)
        self.blocks = nn.ModuleList()
        self.levels: list[int] = []  # the level each block reads from
        level, in_dim, out_dim = 0, 1, config.network.first_feats
        for index, name in enumerate(self.block_names):
            voxel = config.inputs.first_voxel * 2**level
            radius, sigma = voxel * config.inputs.conv_radius, voxel * config.network.kp_extent
            if name == "simple":
                self.blocks.append(SimpleBlock(in_dim, out_dim // 2, radius, sigma, kp, rotation_seed=index))
                in_dim = out_dim // 2
            else:
                strided = name == "resnetb_strided"
                self.blocks.append(ResnetBlock(in_dim, out_dim, radius, sigma, strided=strided, num_kernel_points=kp,
                                               rotation_seed=index))
                in_dim = out_dim
            self.levels.append(level)
            if name == "resnetb_strided":
                level, out_dim = level + 1, out_dim * 2

    def forward(self, batch: dict, norm_lengths: list) -> list[torch.Tensor]:
        """``norm_lengths[l]``: the instance-norm segments of level l (the pair, or each cloud)."""
        points, neighbors, pools = batch["points"], batch["neighbors"], batch["subsampling"]
        x = batch["features"]
        skips = []
        for name, level, block in zip(self.block_names, self.levels, self.blocks):
            if name == "simple":
                x = block(x, points[level], points[level], neighbors[level], norm_lengths[level])
            elif name == "resnetb_strided":
                skips.append(x)
                x = block(x, points[level + 1], points[level], pools[level], norm_lengths[level],
                          norm_lengths[level + 1])
            else:
                x = block(x, points[level], points[level], neighbors[level], norm_lengths[level],
                          norm_lengths[level])
        skips.append(x)
        return skips
