"""Image metrics for densified intensity, in the two protocols every table reports side by side.

All images are float (H, W) intensities on [0, 1] (raw reflectivity / 255, DESIGN.md).

* ``"masked"`` (ours): only pixels where the ground truth has a return (``valid``), on the fixed
  global scale (raw / 255); the prediction is clipped to [0, 1]. SSIM is the mean of the SSIM map
  over the valid pixels.
* ``"paper"`` (the authors' code, ``dataset.py::psnr`` of IMRL/Super-LiDAR-Intensity): all pixels of
  the image; the ground truth is min-max normalised per image to [0, 1]
  (``(x - min) / (max - min + 1e-8)``), as their dataset loader does, and the prediction is mapped
  by the same affine transform (their network is trained and read in that space) and is neither
  clipped nor re-normalised. PSNR = ``20 log10(1 / RMSE)``, 100 when the RMSE is 0. Their code has
  no SSIM; we use the standard one (below) on the same two arrays, over the whole image.

SSIM is Wang et al. (2004) with an 11 x 11 Gaussian window of sigma 1.5, K1 = 0.01, K2 = 0.03,
data range 1, population (not sample) covariances and reflected borders; with no mask the map's
5-pixel border is left out of the mean. This equals
``skimage.metrics.structural_similarity(gaussian_weights=True, sigma=1.5,
use_sample_covariance=False, data_range=1)``.
"""

from __future__ import annotations

import numpy as np

PROTOCOLS = ("masked", "paper")
METRICS = ("psnr", "ssim", "rmse", "mae")
PSNR_CAP = 100.0  # what the authors' psnr() returns for a perfect image

_SIGMA = 1.5
_RADIUS = 5  # int(3.5 * sigma + 0.5): an 11-tap window, skimage's truncate = 3.5
_K1, _K2 = 0.01, 0.03


def _pair(pred, gt):
    pred = np.asarray(pred, dtype=np.float64)
    gt = np.asarray(gt, dtype=np.float64)
    if pred.shape != gt.shape or pred.ndim != 2:
        raise ValueError(f"need two (H, W) images of one shape, got {pred.shape} and {gt.shape}")
    return pred, gt


def _sel(err: np.ndarray, mask) -> np.ndarray:
    if mask is None:
        return err.ravel()
    mask = np.asarray(mask, dtype=bool)
    if mask.shape != err.shape:
        raise ValueError(f"mask shape {mask.shape} != image shape {err.shape}")
    return err[mask]


def mse(pred, gt, mask=None) -> float:
    pred, gt = _pair(pred, gt)
    e = _sel((pred - gt) ** 2, mask)
    return float(e.mean()) if e.size else float("nan")


def rmse(pred, gt, mask=None) -> float:
    """Root mean squared error over ``mask`` (all pixels when None)."""
    return float(np.sqrt(mse(pred, gt, mask)))


def mae(pred, gt, mask=None) -> float:
    """Mean absolute error over ``mask`` (all pixels when None)."""
    pred, gt = _pair(pred, gt)
    e = _sel(np.abs(pred - gt), mask)
    return float(e.mean()) if e.size else float("nan")


def psnr(pred, gt, mask=None, data_range: float = 1.0) -> float:
    """Peak signal-to-noise ratio ``20 log10(data_range / RMSE)`` in dB; 100 when RMSE is 0."""
    r = rmse(pred, gt, mask)
    if np.isnan(r):
        return float("nan")
    if r == 0.0:
        return PSNR_CAP
    return float(20.0 * np.log10(data_range / r))


def _gauss_filter(img: np.ndarray) -> np.ndarray:
    import cv2

    x = np.arange(-_RADIUS, _RADIUS + 1, dtype=np.float64)
    k = np.exp(-0.5 * (x / _SIGMA) ** 2)
    k /= k.sum()
    return cv2.sepFilter2D(img, cv2.CV_64F, k, k, borderType=cv2.BORDER_REFLECT)


def ssim_map(pred, gt, data_range: float = 1.0) -> np.ndarray:
    """Per-pixel SSIM (Wang et al. 2004, Eq. 13) with the 11 x 11, sigma 1.5 Gaussian window."""
    x, y = _pair(pred, gt)
    c1, c2 = (_K1 * data_range) ** 2, (_K2 * data_range) ** 2
    mx, my = _gauss_filter(x), _gauss_filter(y)
    vx = _gauss_filter(x * x) - mx * mx
    vy = _gauss_filter(y * y) - my * my
    cxy = _gauss_filter(x * y) - mx * my
    return ((2 * mx * my + c1) * (2 * cxy + c2)) / ((mx * mx + my * my + c1) * (vx + vy + c2))


def ssim(pred, gt, mask=None, data_range: float = 1.0) -> float:
    """Mean SSIM: over the image less a 5-pixel border (mask None, skimage's convention), or over
    the ``mask`` pixels of the full map."""
    s = ssim_map(pred, gt, data_range)
    if mask is None:
        p = _RADIUS
        inner = s[p:-p, p:-p] if min(s.shape) > 2 * p else s
        return float(inner.mean())
    v = _sel(s, mask)
    return float(v.mean()) if v.size else float("nan")


def minmax(img: np.ndarray, ref: np.ndarray | None = None) -> np.ndarray:
    """The authors' per-image normalisation ``(x - min) / (max - min + 1e-8)``, with min and max
    taken from ``ref`` (``img`` itself when None)."""
    img = np.asarray(img, dtype=np.float64)
    ref = img if ref is None else np.asarray(ref, dtype=np.float64)
    lo, hi = float(ref.min()), float(ref.max())
    return (img - lo) / (hi - lo + 1e-8)


def _four(pred, gt, mask) -> dict[str, float]:
    return {"psnr": psnr(pred, gt, mask), "ssim": ssim(pred, gt, mask),
            "rmse": rmse(pred, gt, mask), "mae": mae(pred, gt, mask)}


def score(pred, gt, valid) -> dict[str, dict[str, float]]:
    """Both protocols for one image: ``{"masked": {psnr, ssim, rmse, mae}, "paper": {...}}``.

    ``valid`` marks the pixels where the ground truth has a return (e.g. ``dense_depth > 0``).
    """
    pred, gt = _pair(pred, gt)
    valid = np.asarray(valid, dtype=bool)
    masked = _four(np.clip(pred, 0.0, 1.0), gt, valid)
    paper = _four(minmax(pred, gt), minmax(gt), None)
    return {"masked": masked, "paper": paper}


def mean_scores(scores: list[dict[str, dict[str, float]]]) -> dict[str, dict[str, float]]:
    """Per-image average of :func:`score` results (the authors average PSNR per image too)."""
    out: dict[str, dict[str, float]] = {}
    for proto in PROTOCOLS:
        out[proto] = {}
        for m in METRICS:
            vals = np.array([s[proto][m] for s in scores if proto in s], dtype=np.float64)
            vals = vals[np.isfinite(vals)]
            out[proto][m] = float(vals.mean()) if vals.size else float("nan")
    return out
