"""Lateral refinement of detected lanes on the paint (a post-processing step after LaneATT's NMS).

The lane model places most lanes near the paint but not on it: on the validation split, of the
labelled lanes it misses under TuSimple's rule (85 % of the points within 7.5 px at 480 px
width), nine in ten have a detection whose median offset is under three times that tolerance,
and those near misses count twice, as a missed lane and as a false one. Paint reflects more than
asphalt, so the view's intensity has a ridge along each painted line; it stands out most in the
compensated view L3 (63 % of the labelled lane points at least 0.05 above the asphalt beside
them, 35 % in L2: ``benchmarks/lanes_visibility.py``), which the pipeline passes even where the
model sees L2. For each detected lane, row by row within its vertical extent:

1. look ``half`` px either side of the lane for the brightest pixel of the view (smoothed over
   three rows), and keep it when it stands ``min_contrast`` above the median of the row around
   it (``half + background`` px either side): a paint ridge, located to sub-pixel by the
   centroid of the brightness above that median within 3 px of the peak;
2. fit ``x = poly(y)`` of degree ``degree`` to the kept ridge points, dropping outliers (three
   rounds, residual over 2.5 x the median, at least 2 px);
3. move the lane's points onto the fit, by at most ``half`` px.

A lane with ridge points on fewer than ``min_fraction`` of its rows (a dashed line seen mostly
between dashes, worn paint, a lane with no paint) is left as the model drew it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RefineConfig:
    """Defaults chosen on the validation split of the lane dataset (``EVALUATION.md``, Lanes)."""

    half: int = 8                 # px either side of the detected lane searched for the ridge
    background: int = 14          # further px either side whose median is the asphalt level
    min_contrast: float = 0.05    # ridge above that median (the compensated view L3, in [0, 1])
    min_fraction: float = 0.4     # rows with a ridge needed to move the lane
    degree: int = 2


def _rows_of(points: np.ndarray, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer rows within the lane's extent and the lane's x on them (linear between points)."""
    o = np.argsort(points[:, 1])
    py, px = points[o, 1], points[o, 0]
    ys = np.arange(int(np.ceil(py.min())), int(np.floor(py.max())) + 1)
    ys = ys[(ys >= 0) & (ys < height)]
    return ys, np.interp(ys, py, px)


def prepare(image: np.ndarray, cfg: RefineConfig) -> tuple[np.ndarray, np.ndarray]:
    """The image averaged over three rows (edge rows kept), and that image edge-padded by
    ``half + background`` columns (where the asphalt level of a row is read near the borders)."""
    img = np.asarray(image, np.float32)
    smooth = img.copy()
    smooth[1:-1] = (img[:-2] + img[1:-1] + img[2:]) / 3.0
    m = cfg.half + cfg.background
    return smooth, np.pad(smooth, ((0, 0), (m, m)), mode="edge")


def ridge_points(smooth: np.ndarray, wide: np.ndarray, ys: np.ndarray, xs: np.ndarray,
                 cfg: RefineConfig) -> tuple[np.ndarray, np.ndarray]:
    """(rows, sub-pixel x) of the paint ridge found near ``xs`` on rows ``ys`` (:func:`prepare`)."""
    h, bg = cfg.half, cfg.background
    c = np.rint(xs).astype(np.int64)
    ok = (c - h >= 1) & (c + h <= smooth.shape[1] - 2)      # the search window inside the image
    ys, c = ys[ok], c[ok]
    if not len(ys):
        return ys, ys.astype(np.float64)
    win = smooth[ys[:, None], c[:, None] + np.arange(-h, h + 1)]
    around = wide[ys[:, None], c[:, None] + np.arange(0, 2 * (h + bg) + 1)]
    k = win.argmax(1)
    n = np.arange(len(ys))
    level = np.median(around, axis=1)
    strong = win[n, k] - level >= cfg.min_contrast
    # sub-pixel: the centroid of the brightness above the asphalt level within 3 px of the peak
    # (a line several pixels wide has a flat top, where a parabola's vertex is half a pixel off)
    j = np.clip(k[:, None] + np.arange(-3, 4), 0, 2 * h)
    w = np.maximum(win[n[:, None], j] - level[:, None], 0.0)
    x = c - h + (w * j).sum(1) / np.maximum(w.sum(1), 1e-12)
    return ys[strong], x[strong]


def fit_ridge(ys: np.ndarray, xs: np.ndarray, degree: int) -> np.ndarray | None:
    """Polynomial coefficients of ``x(y)`` fitted with outlier rejection (None: too few points)."""
    keep = np.ones(len(ys), bool)
    coef = None
    for _ in range(3):
        if keep.sum() < degree + 3:
            return None
        coef = np.polyfit(ys[keep], xs[keep], degree)
        res = np.abs(np.polyval(coef, ys) - xs)
        keep = res < max(2.0, 2.5 * float(np.median(res[keep])))
    return coef


def _refine(smooth: np.ndarray, wide: np.ndarray, points: np.ndarray, cfg: RefineConfig) -> np.ndarray:
    points = np.asarray(points, np.float64)
    if len(points) < 3:
        return points
    ys, xs = _rows_of(points, smooth.shape[0])
    if not len(ys):
        return points
    ry, rx = ridge_points(smooth, wide, ys, xs, cfg)
    if len(ry) < max(5, cfg.min_fraction * len(ys)):
        return points
    coef = fit_ridge(ry.astype(np.float64), rx, cfg.degree)
    if coef is None:
        return points
    out = points.copy()
    out[:, 0] = np.clip(np.polyval(coef, points[:, 1]), points[:, 0] - cfg.half, points[:, 0] + cfg.half)
    return out


def refine_lane(image: np.ndarray, points: np.ndarray, cfg: RefineConfig | None = None) -> np.ndarray:
    """The lane's (K, 2) (x, y) points moved onto the paint ridge of ``image`` (H, W) in [0, 1];
    unchanged where no ridge is found."""
    cfg = cfg or RefineConfig()
    return _refine(*prepare(image, cfg), points, cfg)


def refine_lanes(image: np.ndarray, lanes: list[dict], cfg: RefineConfig | None = None) -> list[dict]:
    """:func:`refine_lane` on every decoded lane (dicts with ``points``) of one image, prepared
    once; the rest of each dict kept."""
    if not lanes:
        return lanes
    cfg = cfg or RefineConfig()
    smooth, wide = prepare(image, cfg)
    return [dict(l, points=_refine(smooth, wide, l["points"], cfg)) for l in lanes]
