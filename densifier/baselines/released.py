"""The authors' released network (IMRL/Super-LiDAR-Intensity ``net.py::DualChannelNet``, read as a
description only): Sparse-to-Dense on (I, D) followed by an *additive quadratic* compensation

    I_com = I + (alpha * D^2 + beta * D + gamma),

with alpha, beta, gamma each predicted by one 5 x 5 conv on the 2-channel (I, D) output. The
release builds its AFM modules but never calls them; they are left out here. D is the network's
depth output in network units (metres / 50; the release uses per-image min-max depth).
"""

from __future__ import annotations

import torch
from torch import nn

from densifier.baselines._common import DEPTH_SCALE, check_inputs, crop, pad_to
from densifier.baselines.s2d import SparseToDense


class ReleasedNet(nn.Module):
    """``forward(intensity, depth) -> {"intensity", "depth", "compensated"}``."""

    def __init__(self, width: int = 64, resnet: int = 34, circular: bool = False,
                 depth_scale: float = DEPTH_SCALE, **_ignored):
        super().__init__()
        self.circular, self.depth_scale = circular, float(depth_scale)
        self.s2d = SparseToDense(width=width, resnet=resnet, circular=circular, depth_scale=depth_scale)
        self.to_alpha = nn.Conv2d(2, 1, 5, padding=2)
        self.to_beta = nn.Conv2d(2, 1, 5, padding=2)
        self.to_gamma = nn.Conv2d(2, 1, 5, padding=2)
        for conv in (self.to_alpha, self.to_beta, self.to_gamma):
            nn.init.normal_(conv.weight, std=1e-3)
            nn.init.zeros_(conv.bias)

    def forward(self, intensity: torch.Tensor, depth: torch.Tensor) -> dict[str, torch.Tensor]:
        check_inputs(intensity, depth)
        x, hw = pad_to(torch.cat([intensity, depth / self.depth_scale], 1), circular=self.circular)
        out = self.s2d.features(x)
        i, d = out[:, :1], out[:, 1:2]
        comp = i + (self.to_alpha(out) * d * d + self.to_beta(out) * d + self.to_gamma(out))
        return {"intensity": crop(i, hw), "depth": crop(d, hw) * self.depth_scale,
                "compensated": crop(comp, hw)}
