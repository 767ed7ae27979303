"""Detected lanes kept only where the sensor sees the road (a post-processing step after the
refinement).

The lane labels hold only the points the sensor sees: a lane point counts where the view's
depth, within one column of it, is not nearer than the point (``superlidar.sim.dataset
.lane_labels``: ``depth >= 0.93 r - 0.3``); a car in front hides the lane behind it. The lane
model draws whole lanes, through cars and past the last visible point. Here each detected
point's range ``r`` on the road is predicted from a ground plane fitted to the view's own depth
(RANSAC over the lower half of the view, no labels, no mount calibration), and the point is
marked invisible where the depth beside it is nearer than that (the labels' rule), on every
pixel row of the lane as the labels test it (:func:`on_every_row`). Invisible
points stay in the lane's polyline (drawing and 3D are unchanged); the TuSimple rows they
cover are written as absent (:func:`apps.lanes.tusimple.points_to_tusimple`, ``visible``).
On the lane test split it takes the TuSimple accuracy from 83.45 to 83.82 % and FDR / FNR from
27.08 / 24.29 to 26.17 / 23.38 % (validation: 85.22 -> 85.60, 32.25 -> 31.00, 28.72 -> 27.53) for
about 3 ms a frame (EVALUATION.md, Lanes); testing every row rather than the lane's own points
(a strip, 3.3 rows, apart) took the eleventh model's val split from 93.36 / 8.42 / 8.25 to
93.52 / 7.92 / 7.75 % (``evaluation/lanes_postprocess.py``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from apps.lanes.refine import rows_of


@dataclass
class VisibilityConfig:
    lower_share: float = 0.5      # rows of the view below this share of its height fit the road
    stride: int = 6               # every stride-th row and column of them
    iterations: int = 100         # RANSAC planes (drawn at once; a road over half the points:
                                  # no clean sample in 100 draws once in 600,000 frames)
    tolerance: float = 0.1        # m from the plane for an inlier
    min_up: float = 0.5           # |normal . sensor z| of an accepted plane (tilt under 60 deg)
    min_inliers: int = 50
    scale: float = 0.93           # the labels' rule: visible where depth >= scale * r - slack
    slack: float = 0.3
    seed: int = 0


def ground_plane(points: np.ndarray, cfg: VisibilityConfig | None = None
                 ) -> tuple[np.ndarray, float] | None:
    """``(n, d)`` with ``n . p + d = 0`` of the plane most of ``points`` (M, 3) lie on within
    ``tolerance`` (RANSAC, then least squares on its inliers), its normal within the tilt limit
    of the sensor's z; None when no such plane holds ``min_inliers`` points."""
    cfg = cfg or VisibilityConfig()
    P = np.asarray(points, np.float64)
    if len(P) < max(3, cfg.min_inliers):
        return None
    rng = np.random.default_rng(cfg.seed)
    S = P[rng.integers(0, len(P), (cfg.iterations, 3))]       # (I, 3, 3); a repeat is degenerate
    n = np.cross(S[:, 1] - S[:, 0], S[:, 2] - S[:, 0])
    norm = np.linalg.norm(n, axis=1)
    ok = (norm > 1e-9) & (np.abs(n[:, 2]) >= cfg.min_up * np.maximum(norm, 1e-12))
    if not ok.any():
        return None
    n = n[ok] / norm[ok, None]
    d = -np.einsum("ij,ij->i", n, S[ok, 0])
    counts = (np.abs(P @ n.T + d) < cfg.tolerance).sum(0)
    k = int(np.argmax(counts))
    inl = P[np.abs(P @ n[k] + d[k]) < cfg.tolerance]
    if len(inl) < cfg.min_inliers:
        return None
    c = inl.mean(0)
    normal = np.linalg.svd(inl - c, full_matrices=False)[2][2]
    return normal, float(-normal @ c)


def on_every_row(points: np.ndarray, height: int) -> np.ndarray:
    """A lane polyline (K, 2) (x, y) resampled on every pixel row of its extent, its two
    (continuous) ends kept: the labels test every row, and a lane's points lie a strip (3.3 rows)
    apart, so testing them alone moves the lane's far end by up to a strip."""
    pts = np.asarray(points, np.float64).reshape(-1, 2)
    if len(pts) < 2:
        return pts
    ys, xs = rows_of(pts, height)
    o = np.argsort(pts[:, 1])
    y = np.r_[pts[o[0], 1], ys, pts[o[-1], 1]]
    x = np.r_[pts[o[0], 0], xs, pts[o[-1], 0]]
    y, k = np.unique(y, return_index=True)
    return np.stack([x[k], y], 1)


def mark_visible(lanes: list[dict], depth: np.ndarray, rig, view: str = "front",
                 cfg: VisibilityConfig | None = None) -> list[dict]:
    """Each lane dict with its ``points`` resampled on every pixel row (:func:`on_every_row`)
    and ``visible`` added: (K,) bool per point ((K, 2) x, y, pixel centres at integers).
    ``depth`` (H, W) metres is the view's (densified) depth; where no road plane is found every
    point stays visible."""
    if not lanes:
        return lanes
    cfg = cfg or VisibilityConfig()
    depth = np.nan_to_num(np.asarray(depth, np.float64))
    H, W = depth.shape
    r, c = np.meshgrid(np.arange(int(H * cfg.lower_share), H, cfg.stride),
                       np.arange(0, W, cfg.stride), indexing="ij")
    ranges = depth[r, c].reshape(-1)
    P = rig.bearings(r.reshape(-1) + 0.5, c.reshape(-1) + 0.5, view) * ranges[:, None]
    P = P[ranges > 0.5]
    plane = ground_plane(P, cfg)
    out = []
    for lane in lanes:
        pts = on_every_row(lane["points"], H)
        vis = np.ones(len(pts), bool)
        if plane is not None and len(pts):
            n, d = plane
            b = rig.bearings(pts[:, 1] + 0.5, pts[:, 0] + 0.5, view)
            nb = b @ n
            hits = nb * -d > 1e-9                       # the ray meets the plane in front
            road = np.where(hits, -d / np.where(nb == 0, 1.0, nb), np.inf)   # range to the road
            y = np.clip(np.rint(pts[:, 1]).astype(np.int64), 0, H - 1)
            x = np.clip(np.rint(pts[:, 0]).astype(np.int64), 0, W - 1)
            near = np.max(np.stack([depth[y, np.clip(x + k, 0, W - 1)] for k in (-1, 0, 1)], -1), -1)
            vis = ~hits | (near >= cfg.scale * road - cfg.slack)
        out.append(dict(lane, points=pts, visible=vis))
    return out
