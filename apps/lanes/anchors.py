"""LaneATT line anchors and the lane representation shared by the model, the loss and decoding.

Pixel coordinates follow the TuSimple labels of the dataset builder: pixel (row r, column c) has
its centre at (x, y) = (c, r), so an image spans x in [0, W - 1] and y in [0, H - 1] at pixel
centres. A lane is ``S = 72`` x positions at fixed rows ``y_k = (H - 1) (1 - k / (S - 1))``,
``k = 0`` at the bottom row and ``k = S - 1`` at the top row (LaneATT, Tabelini et al. 2021,
Sec. 3.1). Rows where the lane does not exist are NaN.

Anchors are straight lines that start on the left, right or bottom border of the image at the
Line-CNN / LaneATT angle sets. As in LaneATT, an anchor's angle lives in the normalised image
square (x / (W - 1), y / (H - 1)), so ``x(y) = (W - 1) (x0 + (y0 - y / (H - 1)) / tan(angle))``
for a normalised origin ``(x0, y0)`` (y down, angle measured from the +x axis, lanes going up).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

LEFT_ANGLES = (72.0, 60.0, 49.0, 39.0, 30.0, 22.0)
RIGHT_ANGLES = (108.0, 120.0, 131.0, 141.0, 150.0, 158.0)
BOTTOM_ANGLES = (165.0, 150.0, 141.0, 131.0, 120.0, 108.0, 100.0, 90.0, 80.0, 72.0, 60.0, 49.0,
                 39.0, 30.0, 15.0)


def row_ys(img_h: int, n_offsets: int = 72) -> np.ndarray:
    """Pixel y of the ``n_offsets`` lane rows, bottom (y = H - 1) to top (y = 0)."""
    return (img_h - 1.0) * (1.0 - np.arange(n_offsets) / (n_offsets - 1.0))


def y_to_strip(y: np.ndarray, img_h: int, n_offsets: int = 72) -> np.ndarray:
    """Continuous row index k of pixel y (inverse of :func:`row_ys`)."""
    return (1.0 - np.asarray(y, dtype=np.float64) / (img_h - 1.0)) * (n_offsets - 1.0)


@dataclass
class AnchorSet:
    """All anchors of one image size.

    ``xs`` (N, S) pixel x of each anchor line at every row (not clipped to the image);
    ``start`` (N,) the row index where the anchor enters the image; ``length`` (N,) how many
    consecutive rows from ``start`` lie inside ``0 <= x <= W - 1``; ``origin`` (N, 2) normalised
    (x0, y0); ``angle`` (N,) degrees; ``side`` (N,) 0 left, 1 right, 2 bottom.
    """

    xs: np.ndarray
    start: np.ndarray
    length: np.ndarray
    origin: np.ndarray
    angle: np.ndarray
    side: np.ndarray
    img_h: int
    img_w: int

    def __len__(self) -> int:
        return len(self.xs)

    def subset(self, ids: np.ndarray) -> "AnchorSet":
        ids = np.asarray(ids, dtype=np.int64)
        return AnchorSet(self.xs[ids], self.start[ids], self.length[ids], self.origin[ids],
                         self.angle[ids], self.side[ids], self.img_h, self.img_w)


def anchor_line(x0: float, y0: float, angle_deg: float, img_h: int, img_w: int,
                n_offsets: int = 72) -> np.ndarray:
    """Pixel x at every lane row of the line from normalised origin (x0, y0) at ``angle_deg``."""
    ys = 1.0 - np.arange(n_offsets) / (n_offsets - 1.0)
    return (img_w - 1.0) * (x0 + (y0 - ys) / np.tan(np.deg2rad(angle_deg)))


def generate_anchors(img_h: int = 240, img_w: int = 480, n_offsets: int = 72,
                     n_side_origins: int = 72, n_bottom_origins: int = 128) -> AnchorSet:
    """Left (x0 = 0), right (x0 = 1) and bottom (y0 = 1) anchors at the LaneATT angles.

    Origins are evenly spaced along each border, corners included (72 per side and 128 along
    the bottom in LaneATT: 6 * 72 * 2 + 15 * 128 = 2784 anchors).
    """
    rows = []
    for side, x0, angles in ((0, 0.0, LEFT_ANGLES), (1, 1.0, RIGHT_ANGLES)):
        for y0 in np.linspace(1.0, 0.0, n_side_origins):
            rows += [(side, x0, y0, a) for a in angles]
    for x0 in np.linspace(1.0, 0.0, n_bottom_origins):
        rows += [(2, x0, 1.0, a) for a in BOTTOM_ANGLES]
    meta = np.array(rows, dtype=np.float64)
    side, x0, y0, ang = meta.T
    ys = 1.0 - np.arange(n_offsets) / (n_offsets - 1.0)
    xs = (img_w - 1.0) * (x0[:, None] + (y0[:, None] - ys[None]) / np.tan(np.deg2rad(ang))[:, None])
    start = np.clip(np.round((1.0 - y0) * (n_offsets - 1)), 0, n_offsets - 1).astype(np.int64)
    k = np.arange(n_offsets)[None]
    inside = (xs >= -1e-6) & (xs <= img_w - 1 + 1e-6) & (k >= start[:, None])
    # consecutive inside rows from the start: cumulative product along the rows above it
    run = np.cumprod(np.where(k >= start[:, None], inside, True), axis=1) & (k >= start[:, None])
    length = run.sum(1).astype(np.int64)
    return AnchorSet(xs.astype(np.float32), start, length, np.stack([x0, y0], 1), ang,
                     side.astype(np.int64), img_h, img_w)


def cut_indices(anchors: AnchorSet, fmap_h: int, fmap_w: int) -> tuple[np.ndarray, np.ndarray]:
    """Feature-map cells each anchor passes through (LaneATT anchor-based feature pooling).

    For feature row ``r`` (centre y = (r + 0.5) H / fmap_h - 0.5) the anchor's column is
    ``floor((x(y) + 0.5) * fmap_w / W)``. Returns flat indices ``r * fmap_w + c`` (N, fmap_h) and a
    validity mask (N, fmap_h) (False where the anchor is outside the image at that row).
    """
    H, W = anchors.img_h, anchors.img_w
    y = (np.arange(fmap_h) + 0.5) * H / fmap_h - 0.5
    yn = y / (H - 1.0)
    x0, y0 = anchors.origin[:, 0:1], anchors.origin[:, 1:2]
    x = (W - 1.0) * (x0 + (y0 - yn[None]) / np.tan(np.deg2rad(anchors.angle))[:, None])
    c = np.floor((x + 0.5) * fmap_w / W)
    valid = (c >= 0) & (c < fmap_w)
    c = np.clip(c, 0, fmap_w - 1).astype(np.int64)
    return (np.arange(fmap_h)[None] * fmap_w + c).astype(np.int64), valid


def lane_points_to_xs(points: np.ndarray, img_h: int, img_w: int, n_offsets: int = 72) -> np.ndarray:
    """Resample a lane polyline ``points`` (M, 2) of (x, y) pixels at the lane rows.

    Linear interpolation of x over y inside the polyline's y range; NaN outside it and where the
    interpolated x leaves the image ``[0, W - 1]``.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(1)]
    xs = np.full(n_offsets, np.nan)
    if len(pts) < 2:
        return xs.astype(np.float32)
    order = np.argsort(pts[:, 1], kind="stable")
    px, py = pts[order, 0], pts[order, 1]
    py, uniq = np.unique(py, return_index=True)
    px = px[uniq]
    if len(py) < 2:
        return xs.astype(np.float32)
    ys = row_ys(img_h, n_offsets)
    inside = (ys >= py[0]) & (ys <= py[-1])
    xs[inside] = np.interp(ys[inside], py, px)
    xs[(xs < 0) | (xs > img_w - 1)] = np.nan
    return xs.astype(np.float32)


FINE = 8  # sub-rows per row when locating a lane's continuous ends


def lane_points_to_target(points: np.ndarray, img_h: int, img_w: int, n_offsets: int = 72) -> np.ndarray:
    """(S + 2,) lane target: x at the S rows (NaN where absent), then the continuous row index of
    the lane's lower and upper ends inside the image, NaN if it has < 2 rows. An end inside the
    image is the polyline's own end; one on a side border is found to 1/8 row."""
    out = np.full(n_offsets + 2, np.nan, np.float32)
    xs = lane_points_to_xs(points, img_h, img_w, n_offsets)
    if np.isfinite(xs).sum() < 2:
        return out
    fine = lane_points_to_xs(points, img_h, img_w, FINE * (n_offsets - 1) + 1)
    k = np.flatnonzero(np.isfinite(fine))
    lo, hi = k[0] / FINE, k[-1] / FINE
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    pts = pts[np.isfinite(pts).all(1)]
    for end in (pts[np.argmax(pts[:, 1])], pts[np.argmin(pts[:, 1])]):
        if 0 <= end[0] <= img_w - 1 and 0 <= end[1] <= img_h - 1:
            c = float(y_to_strip(end[1], img_h, n_offsets))
            if abs(c - lo) < 1.0 / FINE:
                lo = c
            elif abs(c - hi) < 1.0 / FINE:
                hi = c
    out[:n_offsets] = xs
    out[n_offsets:] = (lo, hi)
    return out


def decode_points(xs: np.ndarray, start: float, end: float, img_h: int, img_w: int) -> np.ndarray:
    """(K, 2) (x, y) points of a decoded lane: its valid rows, plus its continuous ends ``start``
    and ``end`` (row indices) extrapolated linearly from the two nearest valid rows."""
    xs = np.asarray(xs, dtype=np.float64)
    S = len(xs)
    k = np.flatnonzero(np.isfinite(xs))
    if len(k) < 2:
        return np.zeros((0, 2))
    kk, xx = [k.astype(np.float64)], [xs[k]]
    for c, (i0, i1) in ((start, (k[0], k[1])), (end, (k[-1], k[-2]))):
        if np.isfinite(c) and abs(c - i0) > 1e-6 and abs(c - i0) < 1.0:
            x = xs[i0] + (xs[i0] - xs[i1]) * (c - i0) / (i0 - i1)
            if 0 <= x <= img_w - 1:
                kk.append(np.array([c]))
                xx.append(np.array([x]))
    kk, xx = np.concatenate(kk), np.concatenate(xx)
    order = np.argsort(kk)
    y = (img_h - 1.0) * (1.0 - kk[order] / (S - 1.0))
    return np.stack([xx[order], y], 1)
