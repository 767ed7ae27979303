"""Numpy-drawn lane images with known lanes, for tests, speed runs and smoke training.

A flat road seen by a forward camera: lanes are straight or gently curved strokes converging to a
vanishing point, painted brighter than the asphalt, with noise; depth grows towards the horizon.
"""

from __future__ import annotations

import cv2
import numpy as np


def draw_lane_image(rng: np.random.Generator, img_h: int = 240, img_w: int = 480,
                    n_lanes: int | None = None, curve: float | None = None):
    """(intensity (H, W) [0, 1], depth (H, W) m, lanes: list of (M, 2) (x, y) polylines)."""
    n_lanes = int(rng.integers(2, 5)) if n_lanes is None else n_lanes
    curve = float(rng.uniform(-0.4, 0.4)) if curve is None else curve
    horizon = img_h * rng.uniform(0.25, 0.4)
    vx = img_w * rng.uniform(0.4, 0.6)
    spacing = img_w * rng.uniform(0.35, 0.5)
    first = img_w / 2 - spacing * (n_lanes - 1) / 2 + rng.uniform(-0.1, 0.1) * spacing
    inten = np.full((img_h, img_w), 0.12, np.float32) + rng.normal(0, 0.03, (img_h, img_w)).astype(np.float32)
    rows = np.arange(img_h, dtype=np.float64)
    depth = np.where(rows > horizon, 1.5 * img_h / np.maximum(rows - horizon, 1.0), 40.0)
    depth = np.repeat(np.clip(depth, 0.5, 40.0)[:, None], img_w, 1).astype(np.float32)
    inten[: int(horizon)] = 0.05
    lanes = []
    top = horizon + img_h * 0.08
    ys = np.linspace(img_h - 1, top, 40)
    for i in range(n_lanes):
        xb = first + i * spacing
        t = (ys - horizon) / (img_h - horizon)          # 1 at the bottom, 0 at the horizon
        xs = vx + (xb - vx) * t + curve * img_w * (1 - t) ** 2 * 0.5
        keep = (xs >= 0) & (xs < img_w)
        if keep.sum() < 5:
            continue
        pts = np.stack([xs[keep], ys[keep]], 1)
        width = max(1, int(round(img_w / 160)))
        cv2.polylines(inten, [np.round(pts).astype(np.int32)], False, 0.8, thickness=width)
        lanes.append(pts)
    return np.clip(inten, 0, 1), depth, lanes


def tusimple_record(lanes, h_samples, img_w: int, raw_file: str) -> dict:
    """TuSimple record of polylines at ``h_samples``."""
    from apps.lanes.tusimple import points_to_tusimple

    out = [points_to_tusimple(p, h_samples, img_w) for p in lanes]
    return {"lanes": [l for l in out if any(v >= 0 for v in l)], "h_samples": list(h_samples),
            "raw_file": raw_file}
