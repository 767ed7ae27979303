"""LiDAR-Net (Dai et al., "LiDAR Intensity Completion: Fully Exploiting the Message from LiDAR
Sensors", Sensors 2022), reimplemented from the paper's description.

Two ResNet encoders, one on (intensity, depth / 50 m) and one on intensity alone, summed level by
level; the summed bottleneck goes through an extra conv pair (8w -> 16w -> 8w) and the
Sparse-to-Dense decoder with the summed skips gives (I, D). An intensity-normalisation
sub-network then turns the completed intensity into a range-normalised one: two 3 x 3 convs read
the completed depth, their maps and the intensity go through three convs (3 -> 16 -> 32 -> 1).
The normalised intensity is returned as ``"compensated"`` (it removes the range dependence, the
role the DCM's L3 plays in the paper).
"""

from __future__ import annotations

import torch
from torch import nn

from densifier.baselines._common import (DEPTH_SCALE, S2DDecoder, check_inputs, conv_bn_relu, crop,
                                         init_weights, pad_to, resnet_layers)


class LidarNet(nn.Module):
    """``forward(intensity, depth) -> {"intensity", "depth", "compensated"}``; any H, W."""

    def __init__(self, width: int = 64, resnet: int = 34, circular: bool = False,
                 depth_scale: float = DEPTH_SCALE, **_ignored):
        super().__init__()
        w = width
        self.circular, self.depth_scale = circular, float(depth_scale)
        self.conv1_di = conv_bn_relu(2, w)
        self.conv1_i = conv_bn_relu(1, w)
        self.layers_di = resnet_layers(w, resnet)
        self.layers_i = resnet_layers(w, resnet)
        self.conv6 = conv_bn_relu(8 * w, 8 * w, stride=2)
        self.encodef = nn.Sequential(conv_bn_relu(8 * w, 16 * w), conv_bn_relu(16 * w, 8 * w))
        self.decoder = S2DDecoder(w, 2)
        self.conv_normal1 = nn.Conv2d(1, 1, 3, padding=1)
        self.conv_normal2 = nn.Conv2d(1, 1, 3, padding=1)
        self.norm_net = nn.Sequential(conv_bn_relu(3, 16, bn=False), conv_bn_relu(16, 32, bn=False),
                                      nn.Conv2d(32, 1, 3, padding=1))
        init_weights(self)
        self.decoder.reset_head()

    def forward(self, intensity: torch.Tensor, depth: torch.Tensor) -> dict[str, torch.Tensor]:
        check_inputs(intensity, depth)
        x, hw = pad_to(torch.cat([intensity, depth / self.depth_scale], 1), circular=self.circular)
        a, b = self.conv1_di(x), self.conv1_i(x[:, :1])
        y = a + b
        skips = [y]
        for ldi, li in zip(self.layers_di, self.layers_i):
            a, b = ldi(a), li(b)
            y = a + b
            skips.append(y)
        out = self.decoder(self.encodef(self.conv6(y)), tuple(skips))
        i, d = out[:, :1], out[:, 1:2]
        n1 = self.conv_normal1(d)
        n2 = self.conv_normal2(torch.relu(n1))
        comp = i + self.norm_net(torch.cat([i, n1, n2], 1))
        return {"intensity": crop(i, hw), "depth": crop(d, hw) * self.depth_scale,
                "compensated": crop(comp, hw)}
