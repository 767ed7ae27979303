"""Lateral refinement of detected lanes on the paint (a post-processing step after LaneATT's NMS).

The lane model places most lanes near the paint but not on it: on the validation split, of the
labelled lanes it misses under TuSimple's rule (85 % of the points within 7.5 px at 480 px
width), nine in ten have a detection whose median offset is under three times that tolerance,
and those near misses count twice, as a missed lane and as a false one. Paint reflects more than
asphalt, so the view's intensity has a ridge along each painted line; it stands out most in the
compensated view L3 (63 % of the labelled lane points at least 0.05 above the asphalt beside
them, 35 % in L2: ``benchmarks/lanes_visibility.py`` in git at 538ce9a), which the pipeline
passes even where the model sees L2. For each detected lane, row by row within its vertical extent:

1. on every row within ``half`` px either side of the lane, measure how far each pixel of the
   view (smoothed over three rows) stands above *both* of its sides, the mean of ``side`` px
   that begin ``gap`` px to its left and to its right: a painted line, a few pixels wide, stands
   above both; the edge of a wide bright surface (a kerb, a sidewalk, a car) does not, since one
   of its sides is as bright as itself. Keep the row's best pixel when it stands ``min_contrast``
   above the brighter side: a paint ridge, located to sub-pixel by the centroid of the brightness
   above that side within 2 px of the peak;
2. fit the ridge points' offset from the lane, ``x_ridge - x_lane = poly(y)`` of degree
   ``degree`` (1: a shift and a turn), dropping outliers (three rounds, residual over 2.5 x the
   median, at least 2 px): the lane keeps the shape the model drew and is moved onto the paint,
   so a few ridge points off the line (a car's edge, the far end of another line) cannot bend it;
3. move the lane's points by that offset, at most ``half`` px.

A lane with ridge points on fewer than ``min_fraction`` of its rows (a dashed line seen mostly
between dashes, worn paint, a lane with no paint) is left as the model drew it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class RefineConfig:
    """Defaults chosen on the validation split of the lane dataset (``EVALUATION.md``, Lanes)."""

    half: int = 12                # px either side of the detected lane searched for the ridge
    gap: int = 3                  # a ridge pixel's sides begin this many px from it
    side: int = 4                 # and are the mean of this many px
    min_contrast: float = 0.03    # ridge above its brighter side (the compensated view L3, in [0, 1])
    min_fraction: float = 0.4     # rows with a ridge needed to move the lane
    degree: int = 1               # of the fitted offset (0: a shift, 1: a shift and a turn)


def rows_of(points: np.ndarray, height: int) -> tuple[np.ndarray, np.ndarray]:
    """Integer rows within the lane's extent and the lane's x on them (linear between points)."""
    o = np.argsort(points[:, 1])
    py, px = points[o, 1], points[o, 0]
    ys = np.arange(int(np.ceil(py.min())), int(np.floor(py.max())) + 1)
    ys = ys[(ys >= 0) & (ys < height)]
    return ys, np.interp(ys, py, px)


def prepare(image: np.ndarray, cfg: RefineConfig) -> tuple[np.ndarray, np.ndarray]:
    """The image averaged over three rows (edge rows kept), and that image edge-padded by
    ``half + gap + side`` columns (where a ridge's sides are read near the borders)."""
    img = np.asarray(image, np.float32)
    smooth = img.copy()
    smooth[1:-1] = (img[:-2] + img[1:-1] + img[2:]) / 3.0
    m = cfg.half + cfg.gap + cfg.side
    return smooth, np.pad(smooth, ((0, 0), (m, m)), mode="edge")


def ridge_points(smooth: np.ndarray, wide: np.ndarray, ys: np.ndarray, xs: np.ndarray,
                 cfg: RefineConfig) -> tuple[np.ndarray, np.ndarray]:
    """(rows, sub-pixel x) of the paint ridge found near ``xs`` on rows ``ys`` (:func:`prepare`)."""
    h, g, sd = cfg.half, cfg.gap, cfg.side
    c = np.rint(xs).astype(np.int64)
    ok = (c - h >= 1) & (c + h <= smooth.shape[1] - 2)      # the search window inside the image
    ys, c = ys[ok], c[ok]
    if not len(ys):
        return ys, ys.astype(np.float64)
    cols = c[:, None] + np.arange(-h, h + 1) + (h + g + sd)  # the window's columns in ``wide``
    rows = ys[:, None]
    win = wide[rows, cols]
    left = np.mean([wide[rows, cols - g - j] for j in range(sd)], axis=0)
    right = np.mean([wide[rows, cols + g + j] for j in range(sd)], axis=0)
    level = np.maximum(left, right)
    k = (win - level).argmax(1)
    n = np.arange(len(ys))
    strong = win[n, k] - level[n, k] >= cfg.min_contrast
    # sub-pixel: the centroid of the brightness above the ridge's brighter side within 2 px of
    # the peak (a line several pixels wide has a flat top, where a parabola's vertex is off)
    j = np.clip(k[:, None] + np.arange(-2, 3), 0, 2 * h)
    w = np.maximum(win[n[:, None], j] - level[n, k][:, None], 0.0)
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
    ys, xs = rows_of(points, smooth.shape[0])
    if not len(ys):
        return points
    ry, rx = ridge_points(smooth, wide, ys, xs, cfg)
    if len(ry) < max(5, cfg.min_fraction * len(ys)):
        return points
    coef = fit_ridge(ry.astype(np.float64), rx - np.interp(ry, ys, xs), cfg.degree)
    if coef is None:
        return points
    out = points.copy()
    out[:, 0] += np.clip(np.polyval(coef, points[:, 1]), -cfg.half, cfg.half)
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
