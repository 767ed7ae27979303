"""LiDAR-Iris (Wang et al., IROS 2020), reimplemented from the paper's description.

Iris image: 80 x 360 (1 m rings to 80 m, 1 deg azimuth bins), geometry only; each pixel is an
8-bit code of the heights present: bit ``clamp(ceil(z + z_offset), 0, 7)`` set for every point in the
cell (``z_offset`` = 5 m on KITTI).

Features: a 1-D log-Gabor filter bank along each row (azimuth), applied in the Fourier domain as an
analytic (one-sided) filter ``G(f) = exp(-(log(f / f0))^2 / (2 log(sigma)^2))``, ``f0 = 1 / lambda``,
with ``n_scales = 4`` wavelengths ``lambda = 18 * 1.6^s`` and ``sigma = 0.75``. The binary code is
the signs of the real and imaginary responses at each scale; the mask marks responses of magnitude
below ``1e-4`` (no information).

Distance: the column shift is first estimated by circular cross-correlation of the iris images
(FFT along azimuth), then the masked Hamming distance of the codes is minimised over shifts
``s-2 .. s+2``, for the same and the reversed (180 deg) direction. Similarity = 1 - distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class IrisConfig:
    """Defaults: LiDAR-Iris's on KITTI (HDL-64E 1.73 m above the road, 120 m reach): 80 rings of
    1 m (two thirds of the reach); height bits of 1 m from ``z = -z_offset`` = -5 m, i.e. from
    3.27 m below the ground to 4.73 m above it.
    :func:`~apps.loop_closure.sensor.baseline_configs` keeps both for another mount and sensor:
    on the MID-360 robot mount of ``bench loops`` (0.45 m, 70 m) ``z_offset`` = 3.72 m (the same
    bits at the same heights above the ground; KITTI's 5 m would move every bit 1.28 m up) and
    80 rings of 0.583 m (46.7 m)."""

    rows: int = 80
    cols: int = 360
    ring: float = 1.0
    z_offset: float = 5.0
    n_scales: int = 4
    min_wavelength: float = 18.0
    mult: float = 1.6
    sigma_on_f: float = 0.75
    both_directions: bool = True
    refine: int = 2


class Iris:
    """``describe(xyz, intensity=None) -> dict(code, mask, image)``; ``similarity(a, b)``."""

    name = "iris"

    def __init__(self, config: IrisConfig | None = None):
        self.config = config or IrisConfig()
        c = self.config
        f = np.fft.fftfreq(c.cols)              # cycles per sample
        bank = []
        for s in range(c.n_scales):
            f0 = 1.0 / (c.min_wavelength * c.mult ** s)
            with np.errstate(divide="ignore"):
                g = np.exp(-(np.log(np.where(f > 0, f, 1.0) / f0)) ** 2 / (2 * np.log(c.sigma_on_f) ** 2))
            g[f <= 0] = 0.0                      # analytic signal: positive frequencies only
            bank.append(2.0 * g)
        self._bank = np.stack(bank)              # (S, cols)

    def image(self, xyz: np.ndarray) -> np.ndarray:
        c = self.config
        xyz = np.asarray(xyz, float)
        rho = np.hypot(xyz[:, 0], xyz[:, 1])
        row = np.clip(np.floor(rho / c.ring), 0, c.rows - 1).astype(np.int64)
        yaw = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0]))
        col = np.clip(np.floor((yaw + 180.0) / 360.0 * c.cols + 0.5), 0, c.cols - 1).astype(np.int64) % c.cols
        bit = np.clip(np.ceil(xyz[:, 2] + c.z_offset), 0, 7).astype(np.int64)
        keep = rho < c.rows * c.ring
        img = np.zeros(c.rows * c.cols, np.int64)
        np.bitwise_or.at(img, row[keep] * c.cols + col[keep], (1 << bit[keep]))
        return img.reshape(c.rows, c.cols).astype(np.uint8)

    def describe(self, xyz: np.ndarray, intensity: np.ndarray | None = None) -> dict:
        img = self.image(xyz)
        F = np.fft.fft(img.astype(np.float64), axis=1)               # (rows, cols)
        eo = np.fft.ifft(F[None] * self._bank[:, None, :], axis=2)   # (S, rows, cols)
        code = np.concatenate([eo.real > 0, eo.imag > 0], axis=0)   # (2S, rows, cols)
        mask = np.concatenate([np.abs(eo) < 1e-4] * 2, axis=0)
        return {"code": code, "mask": mask, "image": img}

    def _hamming(self, a: dict, b: dict, shifts: np.ndarray) -> np.ndarray:
        out = np.empty(len(shifts))
        for i, s in enumerate(shifts):
            cb, mb = np.roll(b["code"], s, axis=2), np.roll(b["mask"], s, axis=2)
            valid = ~(a["mask"] | mb)
            n = valid.sum()
            out[i] = ((a["code"] ^ cb) & valid).sum() / n if n else 1.0
        return out

    def similarity(self, a: dict, b: dict) -> tuple[float, int]:
        c = self.config
        Fa = np.fft.fft(a["image"].astype(np.float64), axis=1)
        Fb = np.fft.fft(b["image"].astype(np.float64), axis=1)
        corr = np.fft.ifft(Fa * np.conj(Fb), axis=1).real.sum(0)    # corr[s] = sum a[x] b[x - s]
        s0 = int(np.argmax(corr))
        starts = [s0] + ([(s0 + c.cols // 2) % c.cols] if c.both_directions else [])
        best, best_s = 1.0, s0
        for st in starts:
            sh = (st + np.arange(-c.refine, c.refine + 1)) % c.cols
            d = self._hamming(a, b, sh)
            k = int(np.argmin(d))
            if d[k] < best:
                best, best_s = float(d[k]), int(sh[k])
        return 1.0 - best, best_s
