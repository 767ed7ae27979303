"""Pieces shared by the learned baselines: input scaling, padding to a multiple of 32 (circular in
azimuth for a panorama) and the ResNet-BasicBlock encoder / transposed-conv decoder blocks of
Sparse-to-Dense (Ma et al. 2019)."""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

DEPTH_SCALE = 50.0  # metres -> network units: depth / 50 (the MID-360 reaches 40-70 m)
MULTIPLE = 32


def pad_to(x: torch.Tensor, multiple: int = MULTIPLE, circular: bool = False) -> tuple[torch.Tensor, tuple[int, int]]:
    """Pad (B, C, H, W) at the bottom and right to multiples of ``multiple``; the right side
    wraps around (``circular``, a 360 deg panorama) or is zero (an image with edges)."""
    h, w = x.shape[-2:]
    ph, pw = (-h) % multiple, (-w) % multiple
    if pw:
        if circular:
            reps = -(-pw // w)  # a narrow panorama may need more than one turn
            x = torch.cat([x] + [x] * reps, dim=-1)[..., : w + pw]
        else:
            x = F.pad(x, (0, pw, 0, 0))
    if ph:
        x = F.pad(x, (0, 0, 0, ph))
    return x, (h, w)


def crop(x: torch.Tensor, hw: tuple[int, int]) -> torch.Tensor:
    return x[..., : hw[0], : hw[1]]


def check_inputs(intensity: torch.Tensor, depth: torch.Tensor) -> None:
    if intensity.ndim != 4 or intensity.shape[1] != 1 or intensity.shape != depth.shape:
        raise ValueError(f"need intensity and depth of shape (B, 1, H, W), got "
                         f"{tuple(intensity.shape)} and {tuple(depth.shape)}")


def conv_bn_relu(cin: int, cout: int, k: int = 3, stride: int = 1, bn: bool = True) -> nn.Sequential:
    layers: list[nn.Module] = [nn.Conv2d(cin, cout, k, stride, k // 2, bias=not bn)]
    if bn:
        layers.append(nn.BatchNorm2d(cout))
    layers.append(nn.LeakyReLU(0.2, inplace=True))
    return nn.Sequential(*layers)


def convt_bn_relu(cin: int, cout: int, stride: int = 2) -> nn.Sequential:
    """Up-projection of S2D's decoder: 3 x 3 transposed conv (x2 when stride 2) + BN + LeakyReLU."""
    return nn.Sequential(
        nn.ConvTranspose2d(cin, cout, 3, stride, 1, output_padding=stride - 1, bias=False),
        nn.BatchNorm2d(cout), nn.LeakyReLU(0.2, inplace=True))


RESNET_BLOCKS = {18: (2, 2, 2, 2), 34: (3, 4, 6, 3)}


def resnet_layers(width: int = 64, resnet: int = 34) -> nn.ModuleList:
    """torchvision ResNet-18/34 ``layer1..layer4`` (BasicBlock, random init, no download), with the
    base width 64 scaled to ``width``: channels w, 2w, 4w, 8w at strides 1, 2, 4, 8.
    At width 64 this is exactly ``torchvision.models.resnet34(weights=None).layer1..4``."""
    from torchvision.models.resnet import BasicBlock, conv1x1

    if resnet not in RESNET_BLOCKS:
        raise ValueError(f"resnet must be one of {sorted(RESNET_BLOCKS)}, got {resnet}")
    layers = nn.ModuleList()
    cin = width
    for i, n in enumerate(RESNET_BLOCKS[resnet]):
        cout, stride = width * 2 ** i, (1 if i == 0 else 2)
        down = None
        if stride != 1 or cin != cout:
            down = nn.Sequential(conv1x1(cin, cout, stride), nn.BatchNorm2d(cout))
        blocks = [BasicBlock(cin, cout, stride, down)]
        blocks += [BasicBlock(cout, cout) for _ in range(n - 1)]
        layers.append(nn.Sequential(*blocks))
        cin = cout
    return layers


def init_weights(module: nn.Module) -> None:
    """Kaiming-normal convs, unit BN, zero biases."""
    for m in module.modules():
        if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)):
            nn.init.kaiming_normal_(m.weight, mode="fan_out", nonlinearity="leaky_relu", a=0.2)
            if m.bias is not None:
                nn.init.zeros_(m.bias)
        elif isinstance(m, nn.BatchNorm2d):
            nn.init.ones_(m.weight)
            nn.init.zeros_(m.bias)


class S2DDecoder(nn.Module):
    """S2D's decoder: five transposed-conv stages with concatenated encoder skips and a 1 x 1 head.

    ``skips`` = (conv1 [w, /1], layer1 [w, /1], layer2 [2w, /2], layer3 [4w, /4], layer4 [8w, /8]),
    ``x`` = conv6 output [8w, /16]."""

    def __init__(self, width: int, out_channels: int = 2):
        super().__init__()
        w = width
        self.convt5 = convt_bn_relu(8 * w, 4 * w)
        self.convt4 = convt_bn_relu(12 * w, 2 * w)
        self.convt3 = convt_bn_relu(6 * w, w)
        self.convt2 = convt_bn_relu(3 * w, w)
        self.convt1 = convt_bn_relu(2 * w, w, stride=1)
        self.head = nn.Conv2d(2 * w, out_channels, 1)

    def reset_head(self) -> None:
        """Small head weights (N(0, 1e-3), as S2D initialises), so outputs start near 0."""
        nn.init.normal_(self.head.weight, std=1e-3)
        nn.init.zeros_(self.head.bias)

    def forward(self, x: torch.Tensor, skips: tuple[torch.Tensor, ...]) -> torch.Tensor:
        c1, l1, l2, l3, l4 = skips
        y = torch.cat([self.convt5(x), l4], 1)
        y = torch.cat([self.convt4(y), l3], 1)
        y = torch.cat([self.convt3(y), l2], 1)
        y = torch.cat([self.convt2(y), l1], 1)
        y = torch.cat([self.convt1(y), c1], 1)
        return self.head(y)
