"""The densification network of the paper (Sec. III-C): U-Net + AFM -> (L2, D2) -> DCM -> L3.

* Input: ``intensity`` L1 (B, 1, H, W) in [0, 1] and ``depth`` D1 (B, 1, H, W) in metres, 0 where
  empty. Depth is normalised inside the model as ``D1 / depth_scale`` (``depth_scale`` = 40 m, the
  MID-360's range at 10 % reflectivity); D2 comes out in metres again.
* Encoder: four blocks of two 3x3 conv + ReLU, each followed by 2x average pooling; the Adaptive
  Fusion Module (AFM) at 1/16 resolution; decoder: four blocks of a 2x2 transposed convolution,
  concatenation of the encoder skip and two 3x3 conv + ReLU; a 1x1 head gives
  ``L2 = sigmoid(.)`` (in [0, 1]) and ``D2 = depth_scale * softplus(.)`` (positive metres).
* Dynamic Compensation Module (DCM, Eq. 9-10): D2 is back-projected along every pixel's unit
  bearing, normals come from local PCA of the 3x3 neighbourhood (smallest eigenvector, closed
  form), ``cos(alpha) = |d . n|``, and a three-layer 3x3 CNN on (L2, R, cos alpha) predicts the
  positive per-pixel parameters (xi, beta, gamma, lambda, kappa) of
  ``L3 = L2 g(R) / (cos(alpha) kappa)``, ``g(R) = (xi R^2 + beta R + gamma) exp(-lambda R) / eta(R)``.

Panorama wrap (``circular=True``): every convolution pads the azimuth (W) circularly and the rows with
zeros. The network halves the image four times, so it runs on a width that is a multiple of 16: an
image whose width is not (1380 = 86.25 * 16) is first extended by wrapping its own opposite
columns (1380 -> 1392: 6 columns from each edge copied to the other side), run with circular
padding on that strip and cropped back. Pixels within 6 columns of the seam see exact neighbours;
deeper features see a seam that skips 12 columns (3 deg) instead of wrapping exactly. With a width
that is a multiple of 16 the wrap is exact (rolling the input rolls the output). Rows that are not
a multiple of 16 are zero-padded at the bottom and cropped.

Versions: checkpoints record ``model_version``. Version 1 (the first shipped weights) mapped the
DCM outputs with softplus, hard-clamped L3, took normals on 2x2 blocks and let the L3 loss reach
L2/D2; :func:`densifier.infer.build_from_checkpoint` rebuilds those with
``dcm_param="softplus", l3_bound="clamp", normal_stride=2`` so they keep their trained behaviour.
Version 2 (``MODEL_VERSION``) is the default described above.

Precision: the U-Net runs under the caller's autocast (bf16 on CPUs with AMX); the deformable
convolution (no bf16 kernel in torchvision) and the whole DCM (normals, exp, division) run in fp32.
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn as nn
import torch.nn.functional as F
from torchvision.ops import DeformConv2d

DEPTH_SCALE = 40.0
MODEL_VERSION = 2
V1_KWARGS = {"dcm_param": "softplus", "l3_bound": "clamp", "normal_stride": 2}


# --------------------------------------------------------------------------------------------- #
# padding helpers


def wrap_w(x: torch.Tensor, p: int) -> torch.Tensor:
    """Extend W by ``p`` columns on each side taken from the opposite edge (azimuth wrap; an image
    narrower than ``p`` is tiled)."""
    if not p:
        return x
    W = x.shape[-1]
    if p > W:
        reps = -(-p // W)
        t = torch.cat([x] * (2 * reps + 1), -1)
        return t[..., reps * W - p:(reps + 1) * W + p]
    return _WrapW.apply(x, p)


def cat_wrap_w(tensors, p: int) -> torch.Tensor:
    """``wrap_w(torch.cat(tensors, 1), p)`` in one copy instead of two (a channels-last result):
    the decoder's skip concatenation and its block's azimuth wrap, at inference (no backward).
    The full-resolution level of a panorama, 2 x 16 channels at 240 x 1392: 12.5 against 22.6 ms
    on 2 threads of an Ice Lake Xeon (ad hoc, 20 calls each), bit for bit the same; the whole
    shipped panorama 192 -> 175 ms with its int8 calibration, 381 -> 356 in fp32 (alternated in
    one process, 16 forwards each, the same outputs bit for bit)."""
    B, _, H, W = tensors[0].shape
    out = torch.empty((B, sum(t.shape[1] for t in tensors), H, W + 2 * p), dtype=tensors[0].dtype,
                      device=tensors[0].device, memory_format=torch.channels_last)
    c = 0
    for t in tensors:
        part, c = out[:, c:c + t.shape[1]], c + t.shape[1]
        part[..., p:p + W] = t
        if p:
            part[..., :p] = t[..., W - p:]
            part[..., W + p:] = t[..., :p]
    return out


class _WrapW(torch.autograd.Function):
    """``cat([x[..., -p:], x, x[..., :p]], -1)`` with a backward that folds the 2p edge columns'
    gradient into a copy of the centre's, instead of autograd's full-size zero tensor per slice
    (that slice backward was 39 % of a CPU training step)."""

    @staticmethod
    def forward(ctx, x, p):
        ctx.p = p
        W = x.shape[-1]
        return torch.cat([x[..., W - p:], x, x[..., :p]], -1)

    @staticmethod
    def backward(ctx, g):
        p = ctx.p
        W = g.shape[-1] - 2 * p
        gx = g[..., p:p + W].clone(memory_format=torch.preserve_format)
        gx[..., W - p:] += g[..., :p]
        gx[..., :p] += g[..., p + W:]
        return gx, None


class Conv(nn.Module):
    """k x k convolution (dilation ``d``): rows zero-padded, W padding wrapped when ``circular``
    (zeros otherwise)."""

    def __init__(self, cin: int, cout: int, k: int = 3, dilation: int = 1, circular: bool = True):
        super().__init__()
        self.p = dilation * (k // 2)
        self.circular = circular
        # W padded outside the convolution under bf16 autocast: oneDNN's bf16 channels-last
        # kernels were ~10x slower with the padding inside (measured on 4 x 240 x 480 views)
        self.conv = nn.Conv2d(cin, cout, k, dilation=dilation, padding=(self.p, 0))

    def forward(self, x):
        if not self.p:
            return self.conv(x)
        if self.circular:
            return self.conv(wrap_w(x, self.p))
        if torch.is_autocast_enabled(x.device.type):
            return self.conv(F.pad(x, (self.p, self.p, 0, 0)))
        # fp32: zeros padded inside the convolution, no padded copy of the input: the views
        # model 140 -> 112 ms a 240 x 480 view on 2 threads of an AVX2 EPYC (alternated, 3 x 10
        # forwards; the same outputs to 1e-6), where the copies' fill and copy were 13 % of the time
        return F.conv2d(x, self.conv.weight, self.conv.bias, 1, (self.p, self.p), self.conv.dilation)


def relu_(x: torch.Tensor) -> torch.Tensor:
    """ReLU in place, on a fresh convolution or sum output that nothing else reads (their
    backward passes do not need it): no new full-size tensor per ReLU, which on CPU is a fresh
    allocation and its page faults. fp32 panorama 329 -> 311 ms median on 2 threads of an AVX2
    EPYC, the same outputs bit for bit (12 forwards of each on the shipped weights, alternated,
    the order swapped every pair; ad hoc, 2026-12-18); the views, whose tensors are smaller, the
    same within noise."""
    return torch.relu_(x)


def conv_chain(convs, x, wrapped: bool = False):
    """``convs`` (:class:`Conv`) in a row with a ReLU between each two (none after the last).

    Circular ones wrap W once, by the sum of their paddings (``wrapped``: ``x`` comes so
    already, e.g. from :func:`cat_wrap_w`), and then run without W padding:
    a convolution of a periodic row is periodic, so this is exactly (bit for bit, on the shipped
    weights) what wrapping before each gives, with one copy of the tensor instead of one per
    convolution: 162 -> 157 ms median for a bf16 panorama on one thread, 141 -> 137 on two (the
    two forwards alternated in one process, 9-15 times)."""
    if convs[0].circular:
        x = x if wrapped else wrap_w(x, sum(c.p for c in convs))
        run = [c.conv for c in convs]          # rows padded inside, W not
    else:
        run = list(convs)
    for i, f in enumerate(run):
        x = f(x) if i == 0 else f(relu_(x))
    return x


class DoubleConv(nn.Module):
    """Two 3x3 conv + ReLU (the paper's encoder/decoder block body)."""

    def __init__(self, cin: int, cout: int, circular: bool):
        super().__init__()
        self.c1 = Conv(cin, cout, 3, circular=circular)
        self.c2 = Conv(cout, cout, 3, circular=circular)
        self.wrap = self.c1.p + self.c2.p if circular else 0   # columns it wraps W by

    def forward(self, x, wrapped: bool = False):
        return relu_(conv_chain((self.c1, self.c2), x, wrapped))


# --------------------------------------------------------------------------------------------- #
# AFM


class AdaptiveFusion(nn.Module):
    """Adaptive Fusion Module (Sec. III-C): parallel 3x3 convolutions dilated at ``rates`` and a
    deformable 3x3 convolution (on a 1x1-reduced copy of the features, a quarter of the channels)
    whose offsets come from a learned 3x3 branch (zero-initialised, so it starts as a regular
    convolution); the branch outputs are concatenated, fused by a 1x1
    convolution and added to the input (residual)."""

    def __init__(self, channels: int, rates=(1, 2, 4, 6), branch: int | None = None,
                 circular: bool = True):
        super().__init__()
        b = branch or max(8, channels // 2)
        self.circular = circular
        self.dilated = nn.ModuleList([Conv(channels, b, 3, dilation=r, circular=circular) for r in rates])
        self.offset = nn.Conv2d(channels, 2 * 9, 3, padding=1)
        nn.init.zeros_(self.offset.weight)
        nn.init.zeros_(self.offset.bias)
        self.reduce = nn.Conv2d(channels, max(8, channels // 4), 1)  # cheaper deformable branch
        self.deform = DeformConv2d(max(8, channels // 4), b, 3, padding=1)
        self.fuse = nn.Conv2d(b * (len(rates) + 1), channels, 1)
        self.margin = 4 if circular else 0  # columns wrapped around first (offsets may reach past 1)

    def _deformable(self, x):
        m = self.margin
        with torch.autocast(device_type=x.device.type, enabled=False):  # no bf16 deform kernel
            xp = wrap_w(x.float(), m)
            y = self.deform(relu_(self.reduce(xp)), self.offset(xp))
        return y[..., m:y.shape[-1] - m] if m else y

    def forward(self, x):
        outs = [relu_(c(x)) for c in self.dilated]
        outs.append(relu_(self._deformable(x)).to(outs[0].dtype))
        return relu_(x + self.fuse(torch.cat(outs, 1)))


# --------------------------------------------------------------------------------------------- #
# DCM


def eta_torch(R: torch.Tensor, r_d: float, d: float, D: float, S_d: float) -> torch.Tensor:
    """Near-distance factor, Eq. 7: ``eta(R) = 1 - exp(-2 r_d^2 (R + d)^2 / (D^2 S_d^2))``."""
    return -torch.expm1(-2.0 * r_d ** 2 * (R + d) ** 2 / (D ** 2 * S_d ** 2))


def eta_constants() -> dict:
    """Eq. 7 constants (r_d, d, D, S_d) and the gain C of the simulator's intensity model
    (:class:`superlidar.intensity.IntensityModel`)."""
    try:
        from superlidar.intensity import IntensityModel  # the sim core's physical model
        m = IntensityModel()
        return {"r_d": float(m.r_d), "d": float(m.d), "D": float(m.D), "S_d": float(m.S_d),
                "C": float(m.C)}
    except (ImportError, AttributeError):
        # the authors' calibration values (anchors-densification.md, reflecctance_calib.cpp)
        return {"r_d": 0.001, "d": 0.05, "D": 0.1, "S_d": 0.1, "C": 255.0 * DEPTH_SCALE ** 2}


def _cross(a, b) -> torch.Tensor:
    """Cross products (..., 3) of vectors given as component triples: less than half the time
    of ``torch.linalg.cross`` on stacked (..., 3) rows (41,520 vectors: 0.18 against 0.41 ms on
    2 threads of an Ice Lake Xeon, ad hoc), the same to 6e-8."""
    return torch.stack([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2],
                        a[0] * b[1] - a[1] * b[0]], -1)


def smallest_eigvec_sym3(c: torch.Tensor, eps: float = 1e-12) -> torch.Tensor:
    """Unit eigenvector of the smallest eigenvalue of symmetric 3x3 matrices, closed form.

    ``c`` is (..., 6) = (a00, a11, a22, a01, a02, a12). Eigenvalues by the trigonometric
    solution of the characteristic cubic; the eigenvector is the sign-aligned sum of the cross
    products of the rows of ``A - lambda_min I`` (each is parallel to it). Degenerate neighbourhoods (all points equal, or on a line) give NaN-free
    zeros, which callers replace.
    """
    a00, a11, a22, a01, a02, a12 = c.unbind(-1)
    q = (a00 + a11 + a22) / 3.0
    p1 = a01 ** 2 + a02 ** 2 + a12 ** 2
    p2 = (a00 - q) ** 2 + (a11 - q) ** 2 + (a22 - q) ** 2 + 2.0 * p1
    p = torch.sqrt(torch.clamp(p2 / 6.0, min=0.0))
    ps = torch.clamp(p, min=1e-30)
    b00, b11, b22 = (a00 - q) / ps, (a11 - q) / ps, (a22 - q) / ps
    b01, b02, b12 = a01 / ps, a02 / ps, a12 / ps
    det = b00 * (b11 * b22 - b12 * b12) - b01 * (b01 * b22 - b12 * b02) + b02 * (b01 * b12 - b11 * b02)
    r = torch.clamp(det / 2.0, -1.0, 1.0)
    phi = torch.acos(r) / 3.0
    lam = q + 2.0 * p * torch.cos(phi + 2.0 * math.pi / 3.0)  # smallest eigenvalue
    r0 = (a00 - lam, a01, a02)
    r1 = (a01, a11 - lam, a12)
    r2 = (a02, a12, a22 - lam)
    c01, c02, c12 = _cross(r0, r1), _cross(r0, r2), _cross(r1, r2)
    # all three are parallel to the eigenvector when lambda_min is simple: add them sign-aligned
    # to the first (no argmax/gather; a zero candidate adds nothing)
    s02 = torch.where((c01 * c02).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    v = c01 + s02 * c02
    s12 = torch.where((v * c12).sum(-1, keepdim=True) < 0, -1.0, 1.0)
    v = v + s12 * c12
    n = v.norm(dim=-1, keepdim=True)
    scale = ((a00 + a11 + a22) ** 2)[..., None]
    good = n > eps * torch.clamp(scale, min=1e-30)
    return torch.where(good, v / torch.clamp(n, min=1e-30), torch.zeros_like(v))


def pca_normals(points: torch.Tensor, circular: bool, k: int = 3, stride: int = 1) -> torch.Tensor:
    """Per-pixel unit normals (B, 3, H, W) of a point image (B, 3, H, W) by local PCA.

    ``stride=1``: the k x k neighbourhood of every pixel. ``stride=s`` (2, 4, 8): one PCA per s x s
    block over the 2s x 2s window centred on that block, shared by the block's pixels: s^2 fewer
    eigen-solves, and a wider fit that a few centimetres of noise in the predicted depth D2 do not
    turn into random normals (with 3x3 windows at 1380 columns, 4.5 cm apart at 10 m, they did).
    W wraps when ``circular``; border rows (and columns otherwise) are replicated. The covariance
    ``E[p p^T] - E[p] E[p]^T`` comes from box filters; in fp32 its cancellation error at 40 m is
    ~1e-4 m^2 against a neighbourhood spread of ~2e-2 m^2 (a normal error of ~0.3 deg).
    Degenerate neighbourhoods give the zero vector.
    """
    P = points.float()
    B, _, H, W = P.shape
    x, y, z = P[:, 0], P[:, 1], P[:, 2]
    f = torch.cat([P, torch.stack([x * x, y * y, z * z, x * y, x * z, y * z], 1)], 1)
    if stride == 1:
        p = k // 2
        f = F.pad(wrap_w(f, p), (0, 0, p, p), mode="replicate") if circular else \
            F.pad(f, (p, p, p, p), mode="replicate")
        E = F.avg_pool2d(f, k, stride=1)
    elif stride in (2, 4, 8):
        q = stride // 2
        eh, ew = (-H) % stride, (-W) % stride
        f = F.pad(f, (0, ew, 0, eh), mode="replicate") if (eh or ew) else f
        f = F.pad(wrap_w(f, q), (0, 0, q, q), mode="replicate") if circular and not ew else \
            F.pad(f, (q, q, q, q), mode="replicate")
        # the 2s x 2s windows at stride s as 2 x 2 means of s x s block means: the same means
        # (to 3e-7), 2.7 against 5.0 ms on a panorama's 9 channels (ad hoc, Ice Lake, 2 threads)
        E = F.avg_pool2d(F.avg_pool2d(f, stride), 2, stride=1)
    else:
        raise ValueError("stride must be 1, 2, 4 or 8")
    m = E[:, :3]
    cov = E[:, 3:] - torch.stack([m[:, 0] * m[:, 0], m[:, 1] * m[:, 1], m[:, 2] * m[:, 2],
                                  m[:, 0] * m[:, 1], m[:, 0] * m[:, 2], m[:, 1] * m[:, 2]], 1)
    v = smallest_eigvec_sym3(cov.permute(0, 2, 3, 1)).permute(0, 3, 1, 2)
    if stride > 1:
        v = v.repeat_interleave(stride, dim=2).repeat_interleave(stride, dim=3)[:, :, :H, :W]
    return v.contiguous()


def compensate(L2: torch.Tensor, R: torch.Tensor, cos_alpha: torch.Tensor, xi, beta, gamma, lam,
               kappa, eta: torch.Tensor) -> torch.Tensor:
    """Eq. 9-10: ``L3 = L2 * (xi R^2 + beta R + gamma) exp(-lambda R) / eta(R) / (cos(alpha) kappa)``."""
    g = (xi * R * R + beta * R + gamma) * torch.exp(-lam * R) / eta
    return L2 * g / (cos_alpha * kappa)


def saturate(x: torch.Tensor, top: float = 4.0) -> torch.Tensor:
    """Identity up to ``top / 2``, then a smooth (tanh) approach to ``top``: bounds L3 without
    the zero gradient of a hard clamp (a hard clamp would freeze pixels that start too bright)."""
    knee = 0.5 * top
    return torch.where(x <= knee, x, knee + knee * torch.tanh((x - knee) / knee))


class DynamicCompensation(nn.Module):
    """Dynamic Compensation Module (Sec. III-C, Eq. 9-10), computed in fp32.

    The CNN sees (L2, R / depth_scale, cos alpha) and its five outputs ``o`` become
    ``e = exp(o0 + 6 tanh(o / 6))``: positive, log-scale, within a factor e^6 of the starting
    point ``o0`` = (0, -9, -12, -6, 0) (an unbounded softplus or exp let the parameters collapse
    while the U-Net was still untrained), then fixed scales: ``xi = x0 e``, ``beta = x0 s e``,
    ``gamma = x0 s^2 e``, ``lambda = e / s``, ``kappa = e + 1e-3`` (s = depth_scale, ``x0 = 255 / C`` from the
    intensity model's gain, so that at initialisation, xi = x0 and the rest ~0, L3 is the
    physical inverse of Eq. 6: ``rho = I R^2 / (C eta cos alpha)``). Safety: ``R >= r_min``, ``cos(alpha) >= cos_min``, ``eta >= 1e-4``,
    L3 (>= 0 by construction) saturates smoothly above l3_max / 2 towards l3_max (:func:`saturate`). L2, R and the normals enter without gradient: as in the paper, where
    the DCM's CNN is trained on its own compensation target with an L1 loss, the U-Net learns
    from the L2/D2 losses only (letting the L3 loss bend L2 and D2 made both worse in training)
    and the DCM learns to compensate what it is given. The small CNN
    follows the caller's bf16 autocast; everything after it (Eq. 9-10) is fp32.
    """

    def __init__(self, hidden: int = 16, depth_scale: float = DEPTH_SCALE, cos_min: float = 0.1,
                 r_min: float = 0.1, l3_max: float = 4.0, circular: bool = True,
                 eta_params: dict | None = None, normal_window: int = 3, normal_stride: int = 4,
                 param: str = "exp", bound: str = "soft"):
        super().__init__()
        self.depth_scale = float(depth_scale)
        self.cos_min, self.r_min, self.l3_max = float(cos_min), float(r_min), float(l3_max)
        self.circular = circular
        self.normal_window, self.normal_stride = int(normal_window), int(normal_stride)
        if param not in ("exp", "softplus") or bound not in ("soft", "clamp"):
            raise ValueError("param: exp|softplus, bound: soft|clamp")
        self.param, self.bound = param, bound  # softplus + clamp: checkpoints of model version 1
        params = dict(eta_params or eta_constants())
        self.xi_scale = 255.0 / float(params.pop("C", 255.0 * self.depth_scale ** 2))
        self.eta_params = {k: float(params[k]) for k in ("r_d", "d", "D", "S_d")}
        self.c1 = Conv(3, hidden, 3, circular=circular)
        self.c2 = Conv(hidden, hidden, 3, circular=circular)
        self.c3 = Conv(hidden, 5, 3, circular=circular)
        # start at the physical inverse: e(xi) = 1, beta, gamma, lambda ~ 0, kappa = 1
        nn.init.normal_(self.c3.conv.weight, std=1e-3)
        nn.init.zeros_(self.c3.conv.bias)
        self.log_init = (0.0, -9.0, -12.0, -6.0, 0.0)
        self.log_span = 6.0
        self.int8_cnn = None   # c1-c3 in int8 when set (densifier/int8.py)

    def parameters_from(self, L2, R, cos_alpha, autocast: bool = False):
        """The five positive per-pixel parameters (xi, beta, gamma, lambda, kappa), each (B,1,H,W)."""
        x = torch.cat([L2, R / self.depth_scale, cos_alpha], 1)
        with torch.autocast(device_type=x.device.type, dtype=torch.bfloat16, enabled=autocast):
            o = conv_chain((self.c1, self.c2, self.c3), x) if self.int8_cnn is None else self.int8_cnn(x)
        if self.param == "softplus":
            o = F.softplus(o.float())
        else:
            o0 = torch.tensor(self.log_init, device=o.device).view(1, 5, 1, 1)
            o = torch.exp(o0 + self.log_span * torch.tanh(o.float() / self.log_span))
        s, x0 = self.depth_scale, self.xi_scale
        xi, beta, gamma, lam, kappa = o.unbind(1)
        return (x0 * xi[:, None], x0 * s * beta[:, None], x0 * s * s * gamma[:, None],
                lam[:, None] / s, kappa[:, None] + 1e-3)

    def forward(self, L2, D2, bearings):
        cnn_bf16 = torch.is_autocast_enabled(L2.device.type) and \
            torch.get_autocast_dtype(L2.device.type) == torch.bfloat16
        with torch.autocast(device_type=L2.device.type, enabled=False):
            L2, D2 = L2.detach().float(), D2.float()
            R = torch.clamp(D2.detach(), min=self.r_min)
            with torch.no_grad():
                pts = bearings * R
                n = pca_normals(pts, self.circular, self.normal_window, self.normal_stride)
                cos = (bearings * n).sum(1, keepdim=True).abs()
                cos = torch.where(n.abs().sum(1, keepdim=True) > 0, cos, torch.ones_like(cos))
                cos = torch.clamp(cos, self.cos_min, 1.0)
            xi, beta, gamma, lam, kappa = self.parameters_from(L2, R, cos, cnn_bf16)
            eta = torch.clamp(eta_torch(R, **self.eta_params), min=1e-4)
            L3 = compensate(L2, R, cos, xi, beta, gamma, lam, kappa, eta)
            L3 = saturate(L3, self.l3_max) if self.bound == "soft" else torch.clamp(L3, 0.0, self.l3_max)
        return L3, {"cos_alpha": cos, "normals": n, "xi": xi, "beta": beta, "gamma": gamma,
                    "lambda": lam, "kappa": kappa, "eta": eta}


# --------------------------------------------------------------------------------------------- #
# bearings


def unit_bearings(geometry: str, height: int, width: int, fov_up_deg: float = 52.0,
                  fov_down_deg: float = -7.0, hfov_deg: float = 90.0) -> np.ndarray:
    """(3, H, W) unit ray of every pixel centre, from :mod:`superlidar.projection`.

    ``geometry="pano"``: the panorama; ``"view"``: a virtual camera, in its own frame (all four
    views share it; ``cos(alpha)`` does not depend on the frame the rays and normals are in).
    """
    from superlidar.projection import PanoramicProjection, VirtualCameraRig

    if geometry == "pano":
        b = PanoramicProjection(width=width, height=height, fov_up_deg=fov_up_deg,
                                fov_down_deg=fov_down_deg).pixel_bearings()
    elif geometry == "view":
        b = VirtualCameraRig(width=width, height=height, hfov_deg=hfov_deg, yaws_deg=(0,),
                             fov_up_deg=fov_up_deg, fov_down_deg=fov_down_deg,
                             pitch_deg=0.0).pixel_bearings("front")
    else:
        raise ValueError(f"unknown geometry {geometry!r} (pano or view)")
    return np.ascontiguousarray(b.transpose(2, 0, 1), dtype=np.float32)


# --------------------------------------------------------------------------------------------- #
# the network


def _box_sum(x: torch.Tensor, k: int, dim: int) -> torch.Tensor:
    """Sums of ``k`` consecutive entries along ``dim`` (the output is k - 1 shorter)."""
    c = torch.cumsum(x, dim)
    c = torch.cat([torch.zeros_like(c.narrow(dim, 0, 1)), c], dim)
    n = c.shape[dim] - k
    return c.narrow(dim, k, n) - c.narrow(dim, 0, n)


def normalized_fill(x: torch.Tensor, valid: torch.Tensor, sizes, circular: bool) -> torch.Tensor:
    """The mask and a fixed normalized convolution of every channel of ``x`` at each box size k:
    ``box_k(x m) / box_k(m)`` (0 where no return falls in the box). It gives the U-Net's first
    layer what pNCNN computes with learned kernels: each hidden pixel's estimate from the returns
    around it, at several reaches (Knutsson and Westin's normalized convolution with box
    applicability). W wraps when ``circular``; rows are zero-padded. Returns
    (B, 1 + C len(sizes), H, W)."""
    with torch.no_grad(), torch.autocast(device_type=x.device.type, enabled=False):
        m = valid.float()
        out = [m]
        xm = torch.cat([x.float() * m, m], 1)
        for k in sizes:
            p = k // 2
            # box sums from cumulative sums along each axis (O(1) a pixel whatever k)
            rows = _box_sum(F.pad(xm, (0, 0, p, p)), k, dim=2)
            box = _box_sum(wrap_w(rows, p) if circular else F.pad(rows, (p, p, 0, 0)), k, dim=3)
            w = box[:, -1:]   # returns in the box: an integer count, exact in float32
            out.append(torch.where(w > 0.5, box[:, :-1] / w.clamp(min=1.0), 0.0))
        return torch.cat(out, 1).to(x.dtype)


def measured_passthrough(intensity, depth, L2, D2, gate_logits):
    """Blend the measured returns into the network's prediction: ``L2 = g_I L1 + (1 - g_I) L2_net``
    and ``D2 = g_D D1 + (1 - g_D) D2_net`` with per-pixel gates ``g = sigmoid(logit)`` where the
    input has a return (``D1 > 0``) and 0 elsewhere. A U-Net that regresses every pixel smooths
    away thin bright structures (lane paint is 1-3 px wide in a 480 px view); the gate lets a
    measured return through unchanged where the network trusts it (the mask that normalized
    convolution, pNCNN, propagates explicitly), and lets it learn to reject returns that motion
    or occlusion has misplaced."""
    valid = (depth > 0).to(L2.dtype)
    g = torch.sigmoid(gate_logits.float()) * valid
    g_i, g_d = g[:, 0:1], g[:, 1:2]
    return g_i * intensity.float() + (1 - g_i) * L2, g_d * depth.float() + (1 - g_d) * D2


class SuperDensifier(nn.Module):
    """U-Net + AFM + DCM (paper Sec. III-C). ``forward(intensity, depth) -> dict`` with
    ``"intensity"`` (L2), ``"depth"`` (D2, metres) and, with the DCM, ``"compensated"`` (L3). ``width`` is the first block's channel count (then 2x, 4x, 8x).

    ``geometry`` ("pano" or "view") and the field of view pick the per-pixel bearings the DCM
    back-projects with; they are built for each input size on first use and cached.
    """

    def __init__(self, width: int = 16, afm: bool = True, dcm: bool = True, circular: bool = True,
                 geometry: str = "pano", fov_up_deg: float = 52.0, fov_down_deg: float = -7.0,
                 hfov_deg: float = 90.0, depth_scale: float = DEPTH_SCALE, afm_rates=(1, 2, 4, 6),
                 dcm_hidden: int = 16, cos_min: float = 0.1, eta_params: dict | None = None,
                 normal_stride: int = 4, dcm_param: str = "exp", l3_bound: str = "soft",
                 passthrough: bool = False, prefill: tuple = ()):
        super().__init__()
        self.width, self.use_afm, self.use_dcm, self.circular = int(width), bool(afm), bool(dcm), bool(circular)
        self.passthrough = bool(passthrough)
        self.prefill = tuple(int(k) for k in prefill)
        self.geometry = geometry
        self.fov = dict(fov_up_deg=float(fov_up_deg), fov_down_deg=float(fov_down_deg),
                        hfov_deg=float(hfov_deg))
        self.depth_scale = float(depth_scale)
        c = [self.width, 2 * self.width, 4 * self.width, 8 * self.width]
        cin0 = 2 + (1 + 2 * len(self.prefill) if self.prefill else 0)
        self.enc = nn.ModuleList([DoubleConv(cin0 if i == 0 else c[i - 1], c[i], self.circular) for i in range(4)])
        self.pool = nn.AvgPool2d(2)
        self.afm = AdaptiveFusion(c[3], tuple(afm_rates), circular=self.circular) if self.use_afm else nn.Identity()
        ups, decs = [], []
        cin = c[3]
        for i in reversed(range(4)):
            ups.append(nn.ConvTranspose2d(cin, c[i], 2, stride=2))
            decs.append(DoubleConv(2 * c[i], c[i], self.circular))
            cin = c[i]
        self.up, self.dec = nn.ModuleList(ups), nn.ModuleList(decs)
        # head: L2 and D2 logits, and with ``passthrough`` the two gate logits (start at g = 1/2)
        self.head = nn.Conv2d(c[0], 4 if self.passthrough else 2, 1)
        self._head_bias = (0.0, math.log(math.expm1(10.0 / self.depth_scale))) + \
            ((0.0, 0.0) if self.passthrough else ())  # D2 starts ~10 m
        self.dcm = DynamicCompensation(dcm_hidden, self.depth_scale, cos_min, circular=self.circular,
                                       eta_params=eta_params, normal_stride=normal_stride,
                                       param=dcm_param, bound=l3_bound) if self.use_dcm else None
        self._bearings: dict = {}
        self.pano_width = None   # set when trained on crops of a panorama this wide (not saved)
        for m in self.modules():
            if isinstance(m, (nn.Conv2d, nn.ConvTranspose2d)) and m is not getattr(self.afm, "offset", None) \
                    and (self.dcm is None or m is not self.dcm.c3.conv):
                nn.init.kaiming_normal_(m.weight, nonlinearity="relu")
                if m.bias is not None:
                    nn.init.zeros_(m.bias)
        with torch.no_grad():
            self.head.bias.copy_(torch.tensor(self._head_bias))

    def bearings(self, height: int, width: int, device, dtype=torch.float32) -> torch.Tensor:
        key = (height, width, str(device))
        if key not in self._bearings:
            # a crop of ``pano_width`` columns: its first columns' rays (any other crop is this one
            # turned about z, which leaves cos(alpha) as it is)
            full = self.pano_width if self.geometry == "pano" and self.pano_width else width
            b = unit_bearings(self.geometry, height, max(full, width), **self.fov)[..., :width]
            self._bearings[key] = torch.from_numpy(np.ascontiguousarray(b)).to(device=device, dtype=dtype)[None]
        return self._bearings[key]

    def _pad(self, x):
        """Pad to multiples of 16: W by wrapping (circular) or zeros, H by zeros at the bottom."""
        H, W = x.shape[-2:]
        ph, pw = (-H) % 16, (-W) % 16
        left = pw // 2
        if pw:
            if self.circular:
                x = torch.cat([x[..., W - left:], x, x[..., :pw - left]], -1) if left else \
                    torch.cat([x, x[..., :pw]], -1)
            else:
                x = F.pad(x, (left, pw - left, 0, 0))
        if ph:
            x = F.pad(x, (0, 0, 0, ph))
        return x, (H, W, left)

    def unet(self, intensity, depth):
        x = torch.cat([intensity, depth / self.depth_scale], 1)
        if self.prefill:
            x = torch.cat([x, normalized_fill(x, depth > 0, self.prefill, self.circular)], 1)
        x, (H, W, left) = self._pad(x)
        x = x.contiguous(memory_format=torch.channels_last)  # ~2-3x faster convs on CPU
        skips = []
        for blk in self.enc:
            x = blk(x)
            skips.append(x)
            x = self.pool(x)
        x = self.afm(x)
        for up, dec, skip in zip(self.up, self.dec, reversed(skips)):
            if self.circular and not torch.is_grad_enabled():   # concatenated and wrapped in one copy
                x = dec(cat_wrap_w([up(x), skip], dec.wrap), wrapped=True)
            else:
                x = dec(torch.cat([up(x), skip], 1))
        out = self.head(x)[..., :H, left:left + W].float()
        L2 = torch.sigmoid(out[:, 0:1])
        D2 = F.softplus(out[:, 1:2]) * self.depth_scale
        if self.passthrough:
            L2, D2 = measured_passthrough(intensity, depth, L2, D2, out[:, 2:4])
        return L2, D2

    def forward(self, intensity: torch.Tensor, depth: torch.Tensor, return_aux: bool = False) -> dict:
        L2, D2 = self.unet(intensity, depth)
        out = {"intensity": L2, "depth": D2}
        if self.dcm is not None:
            b = self.bearings(L2.shape[-2], L2.shape[-1], L2.device)
            L3, aux = self.dcm(L2, D2, b)
            out["compensated"] = L3
            if return_aux:
                out["aux"] = aux
        return out


def count_parameters(model: nn.Module) -> int:
    return sum(p.numel() for p in model.parameters())
