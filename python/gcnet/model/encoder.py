"""The KP-FCNN encoder: L strided levels over the native KPConv pyramid.

Widths for first_feats = 128 (3DMatch): level 0: KPConv 1 -> 64, residual 64 -> 128;
level l >= 1: strided residual (C -> C) from level l - 1, then residual C -> 2C and 2C -> 2C.
So 128 -> 256 -> 512 -> 1024 over four levels. Returns the feature map of every level: the
skips the decoder needs and the coarsest ("superpoint") features.
"""

from __future__ import annotations

import torch
from torch import nn

from .config import GCNetConfig
from .kpconv import KernelInfluence, ResidualBlock, SimpleBlock

__all__ = ["KPFCNNEncoder", "level_influences", "encoder_widths"]


def encoder_widths(config: GCNetConfig) -> list[int]:
    """Feature width at the output of every level."""
    return [config.first_feats * 2**level for level in range(config.num_levels)]


def level_influences(batch: dict, config: GCNetConfig) -> tuple[list[KernelInfluence], list[KernelInfluence]]:
    """Kernel influences of every level's conv neighbours and every pooling list.

    Level l convolves with radius r_l = first_voxel * conv_radius * 2^l and influence extent
    sigma_l = kp_extent * first_voxel * 2^l; the strided conv into level l + 1 uses level l's."""
    conv, pool = [], []
    for level in range(config.num_levels):
        voxel = config.first_voxel * 2**level
        radius, sigma = voxel * config.conv_radius, voxel * config.kp_extent
        pts = batch["points"][level]
        conv.append(KernelInfluence(pts, pts, batch["neighbors"][level], radius, sigma, config.num_kernel_points))
        if level + 1 < config.num_levels:
            pool.append(KernelInfluence(batch["points"][level + 1], pts, batch["subsampling"][level], radius, sigma,
                                        config.num_kernel_points))
    return conv, pool


class KPFCNNEncoder(nn.Module):
    def __init__(self, config: GCNetConfig):
        super().__init__()
        kp = config.num_kernel_points
        widths = encoder_widths(config)
        self.first = SimpleBlock(1, config.first_feats // 2, kp)
        self.first_residual = ResidualBlock(config.first_feats // 2, widths[0], num_kernel_points=kp)
        self.levels = nn.ModuleList()
        for level in range(1, config.num_levels):
            c = widths[level - 1]
            self.levels.append(nn.ModuleList([
                ResidualBlock(c, c, strided=True, num_kernel_points=kp),
                ResidualBlock(c, 2 * c, num_kernel_points=kp),
                ResidualBlock(2 * c, 2 * c, num_kernel_points=kp),
            ]))

    def forward(self, batch: dict, conv: list[KernelInfluence], pool: list[KernelInfluence]) -> list[torch.Tensor]:
        lengths = batch["lengths"]
        x = self.first(batch["features"], conv[0], lengths[0])
        x = self.first_residual(x, conv[0], lengths[0], lengths[0])
        skips = [x]
        for level, (strided, widen, keep) in enumerate(self.levels, start=1):
            x = strided(x, pool[level - 1], lengths[level - 1], lengths[level])
            x = widen(x, conv[level], lengths[level], lengths[level])
            x = keep(x, conv[level], lengths[level], lengths[level])
            skips.append(x)
        return skips
