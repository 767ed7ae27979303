"""Sparse-to-Dense, supervised variant (Ma, Cavalheiro and Karaman, ICRA 2019), on (I, D).

A ResNet encoder (torchvision BasicBlocks, random init: no weights download) whose first conv
takes the two inputs (intensity, depth / 50 m), an extra stride-2 conv (x16 in all), and a decoder
of transposed-conv up-projections with concatenated skips and a 1 x 1 head giving (I, D).
The head is linear as in S2D (no sigmoid, no clamp). ``width`` scales the base width 64 and
``resnet`` picks 18 or 34 blocks, to keep CPU training feasible; width 64 / ResNet-34 is the
paper-sized network (about 26 M parameters).
"""

from __future__ import annotations

import torch
from torch import nn

from densifier.baselines._common import (DEPTH_SCALE, S2DDecoder, check_inputs, conv_bn_relu, crop,
                                         init_weights, pad_to, resnet_layers)


class SparseToDense(nn.Module):
    """``forward(intensity, depth) -> {"intensity", "depth"}``; any H, W (padded to x32 inside)."""

    def __init__(self, width: int = 64, resnet: int = 34, in_channels: int = 2, circular: bool = False,
                 depth_scale: float = DEPTH_SCALE, **_ignored):
        super().__init__()
        self.width, self.circular, self.depth_scale = width, circular, float(depth_scale)
        self.conv1 = conv_bn_relu(in_channels, width)
        self.layers = resnet_layers(width, resnet)
        self.conv6 = conv_bn_relu(8 * width, 8 * width, stride=2)
        self.decoder = S2DDecoder(width, 2)
        init_weights(self)
        self.decoder.reset_head()

    def features(self, x: torch.Tensor) -> torch.Tensor:
        """Padded 2-channel input -> raw 2-channel head output (I, D / scale)."""
        c1 = self.conv1(x)
        skips = [c1]
        y = c1
        for layer in self.layers:
            y = layer(y)
            skips.append(y)
        return self.decoder(self.conv6(y), tuple(skips))

    def forward(self, intensity: torch.Tensor, depth: torch.Tensor) -> dict[str, torch.Tensor]:
        check_inputs(intensity, depth)
        x, hw = pad_to(torch.cat([intensity, depth / self.depth_scale], 1), circular=self.circular)
        out = crop(self.features(x), hw)
        return {"intensity": out[:, :1], "depth": out[:, 1:2] * self.depth_scale}
