"""pNCNN: probabilistic normalized convolution (Eldesokey et al., CVPR 2020), reimplemented from
the equations of the papers (Eldesokey et al. 2018, 2019, 2020), on both intensity and depth.

Normalized convolution with confidence propagation, per output channel j:

    x_j' = sum_i conv(x_i * c_i, W_ji) / (sum_i conv(c_i, W_ji) + eps) + b_j
    c_j' = sum_i conv(c_i, W_ji) / sum(W_j)

with non-negative weights ``W = softplus(V, beta=10)``. Downsampling keeps, in each 2 x 2 cell,
the sample of highest confidence (its data value follows its argmax) and divides the confidence by
4; upsampling is nearest. The network is the NConv U-Net (5 x 5 nconvs at four scales with the
second and third reused at the coarse scales, 3 x 3 nconvs after each skip concatenation, a 1 x 1
nconv out), one for the intensity and one for the depth (pNCNN completes depth alone; a shared
normalized convolution would average intensities with depths), fed by an input-confidence
estimator (a small U-Net, softplus) and followed by an output-confidence estimator on the
propagated confidences (pNCNN's second network).
Inputs are (intensity, depth / 50 m); the input confidence is the estimator's output times the
return mask (no return = no confidence). :meth:`PNCNN.prob_loss` is pNCNN's training loss
``mean(c (t - mu)^2 - log c)`` over the valid target pixels.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import nn

from densifier.baselines._common import DEPTH_SCALE, check_inputs, crop, pad_to

_EPS = 1e-20


class NConv2d(nn.Module):
    """Normalized convolution with confidence output (the equations above)."""

    def __init__(self, cin: int, cout: int, k: int):
        super().__init__()
        self.k = k
        self.raw = nn.Parameter(torch.empty(cout, cin, k, k))
        nn.init.kaiming_uniform_(self.raw, a=5 ** 0.5)
        self.bias = nn.Parameter(torch.full((cout,), 0.01))

    def forward(self, x: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        w = F.softplus(self.raw, beta=10)
        p = self.k // 2
        denom = F.conv2d(c, w, padding=p)
        num = F.conv2d(x * c, w, padding=p)
        xo = num / (denom + _EPS) + self.bias.view(1, -1, 1, 1)
        co = denom / w.sum(dim=(1, 2, 3)).view(1, -1, 1, 1)
        return xo, co


def conf_pool(x: torch.Tensor, c: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """2 x 2 downsampling by confidence: each cell keeps its most confident sample."""
    cm, idx = F.max_pool2d(c, 2, 2, return_indices=True)
    b, ch = x.shape[:2]
    xd = x.flatten(2).gather(2, idx.flatten(2)).view_as(cm)
    return xd, cm / 4.0


def _up(t: torch.Tensor, like: torch.Tensor) -> torch.Tensor:
    return F.interpolate(t, size=like.shape[-2:], mode="nearest")


class NConvUNet(nn.Module):
    def __init__(self, cin: int = 2, cout: int = 2, channels: int = 4):
        super().__init__()
        n = channels
        self.nconv1 = NConv2d(cin, n, 5)
        self.nconv2 = NConv2d(n, n, 5)
        self.nconv3 = NConv2d(n, n, 5)
        self.nconv4 = NConv2d(2 * n, n, 3)
        self.nconv5 = NConv2d(2 * n, n, 3)
        self.nconv6 = NConv2d(2 * n, n, 3)
        self.nconv7 = NConv2d(n, cout, 1)

    def forward(self, x0, c0):
        x1, c1 = self.nconv3(*self.nconv2(*self.nconv1(x0, c0)))
        x2, c2 = self.nconv3(*self.nconv2(*conf_pool(x1, c1)))
        x3, c3 = self.nconv3(*self.nconv2(*conf_pool(x2, c2)))
        x4, c4 = self.nconv3(*self.nconv2(*conf_pool(x3, c3)))
        x, c = self.nconv4(torch.cat([_up(x4, x3), x3], 1), torch.cat([_up(c4, c3), c3], 1))
        x, c = self.nconv5(torch.cat([_up(x, x2), x2], 1), torch.cat([_up(c, c2), c2], 1))
        x, c = self.nconv6(torch.cat([_up(x, x1), x1], 1), torch.cat([_up(c, c1), c1], 1))
        return self.nconv7(x, c)


def _double_conv(cin: int, cout: int) -> nn.Sequential:
    return nn.Sequential(nn.Conv2d(cin, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True),
                         nn.Conv2d(cout, cout, 3, padding=1), nn.BatchNorm2d(cout), nn.ReLU(inplace=True))


class ConfidenceUNet(nn.Module):
    """pNCNN's confidence estimator: a 3-level U-Net (max-pool down, bilinear up), softplus out."""

    def __init__(self, cin: int, cout: int = 1, width: int = 32):
        super().__init__()
        w = width
        self.inc = _double_conv(cin, w)
        self.down1, self.down2, self.down3 = _double_conv(w, w), _double_conv(w, 2 * w), _double_conv(2 * w, 2 * w)
        self.up1, self.up2, self.up3 = _double_conv(4 * w, w), _double_conv(2 * w, w), _double_conv(2 * w, w)
        self.out = nn.Conv2d(w, cout, 1)

    def forward(self, x):
        x1 = self.inc(x)
        x2 = self.down1(F.max_pool2d(x1, 2))
        x3 = self.down2(F.max_pool2d(x2, 2))
        x4 = self.down3(F.max_pool2d(x3, 2))
        up = lambda t, s: F.interpolate(t, size=s.shape[-2:], mode="bilinear", align_corners=False)  # noqa: E731
        y = self.up1(torch.cat([up(x4, x3), x3], 1))
        y = self.up2(torch.cat([up(y, x2), x2], 1))
        y = self.up3(torch.cat([up(y, x1), x1], 1))
        return F.softplus(self.out(y))


class PNCNN(nn.Module):
    """``forward(intensity, depth) -> {"intensity", "depth", "confidence"}``; any H, W."""

    def __init__(self, width: int = 32, channels: int = 4, circular: bool = False,
                 depth_scale: float = DEPTH_SCALE, **_ignored):
        super().__init__()
        self.circular, self.depth_scale = circular, float(depth_scale)
        self.conf_in = ConfidenceUNet(3, 1, width)
        # one NConv U-Net per modality: a normalized convolution is a weighted average of its
        # inputs, so a shared one would average intensities with depths
        self.nconv_intensity = NConvUNet(1, 1, channels)
        self.nconv_depth = NConvUNet(1, 1, channels)
        self.conf_out = ConfidenceUNet(2, 1, width)

    def forward(self, intensity: torch.Tensor, depth: torch.Tensor) -> dict[str, torch.Tensor]:
        check_inputs(intensity, depth)
        mask = (depth > 0).to(depth.dtype)
        x, hw = pad_to(torch.cat([intensity, depth / self.depth_scale, mask], 1), circular=self.circular)
        c0 = self.conf_in(x) * x[:, 2:3]
        xi, ci = self.nconv_intensity(x[:, :1], c0)
        xd, cd = self.nconv_depth(x[:, 1:2], c0)
        conf = self.conf_out(torch.cat([ci, cd], 1))
        return {"intensity": crop(xi, hw), "depth": crop(xd, hw) * self.depth_scale,
                "confidence": crop(conf, hw)}

    def prob_loss(self, out: dict[str, torch.Tensor], intensity: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        """:func:`prob_loss`."""
        return prob_loss(out, intensity, valid)


def prob_loss(out: dict[str, torch.Tensor], intensity: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
    """pNCNN's loss on the intensity: ``mean(c (t - mu)^2 - log(c + 1e-16))`` over ``valid``
    (``superlidar train densifier --set arch=pncnn`` adds it with weight ``w_conf``)."""
    c, mu = out["confidence"].float(), out["intensity"].float()
    v = valid.to(mu.dtype)
    term = c * (intensity - mu) ** 2 - torch.log(c + 1e-16)
    return (term * v).sum() / v.sum().clamp_min(1.0)
