"""Lateral lane refinement onto the paint ridge (apps/lanes/refine.py), on drawn images whose
paint lies at a known x(y)."""

from __future__ import annotations

import numpy as np

from apps.lanes.refine import RefineConfig, refine_lane, refine_lanes


def _road(paint_x, H: int = 240, W: int = 480, width: float = 3.0, seed: int = 0):
    """Asphalt at 0.1 with noise, and a painted line of ``width`` px at 0.5 centred on paint_x(y)."""
    rng = np.random.default_rng(seed)
    img = 0.1 + 0.01 * rng.standard_normal((H, W))
    xs = np.arange(W)
    for y in range(H):
        img[y, np.abs(xs - paint_x(y)) <= width / 2] = 0.5
    return img.astype(np.float32)


def test_a_lane_beside_the_paint_moves_onto_it():
    paint = lambda y: 200.0 + 0.3 * (y - 120) + 2e-4 * (y - 120) ** 2     # a gentle curve
    img = _road(paint)
    ys = np.arange(60, 240, 4.0)
    drawn = np.stack([paint(ys) + 5.0, ys], 1)                            # 5 px to the right
    out = refine_lane(img, drawn)
    assert np.abs(out[:, 0] - paint(ys)).max() < 0.5
    assert np.array_equal(out[:, 1], ys)                                 # rows untouched


def test_no_paint_leaves_the_lane_as_drawn():
    img = _road(lambda y: -100.0)                                         # paint off the image
    ys = np.arange(60, 240, 4.0)
    drawn = np.stack([250.0 + 0 * ys, ys], 1)
    assert np.array_equal(refine_lane(img, drawn), drawn)


def test_paint_beyond_the_search_window_is_not_reached():
    """The lane moves at most ``half`` px: paint 20 px away is another line, not this one."""
    paint = lambda y: 300.0 + 0 * y
    img = _road(paint)
    ys = np.arange(60, 240, 4.0)
    drawn = np.stack([280.0 + 0 * ys, ys], 1)
    out = refine_lane(img, drawn, RefineConfig(half=8))
    assert np.abs(out[:, 0] - drawn[:, 0]).max() <= 8.0
    assert np.array_equal(out, drawn)                                     # no ridge within 8 px


def test_every_lane_of_a_frame_keeps_its_other_fields():
    img = _road(lambda y: 150.0 + 0 * y)
    ys = np.arange(100, 240, 4.0)
    lanes = [{"points": np.stack([153.0 + 0 * ys, ys], 1), "score": 0.9, "xs": np.zeros(3)}]
    out = refine_lanes(img, lanes)
    assert out[0]["score"] == 0.9 and out[0]["xs"] is lanes[0]["xs"]
    assert np.abs(out[0]["points"][:, 0] - 150.0).max() < 0.5
    assert refine_lanes(img, []) == []


def test_the_edge_of_a_kerb_does_not_pull_a_lane_off_the_paint():
    """A lane drawn between a bright kerb (a wide surface) and the paint 10 px away goes to the
    paint: the kerb's edge is as bright as the kerb beside it, so it is no ridge (the far edge
    line of the demo's street, where the model's lane lay between the two)."""
    img = _road(lambda y: 200.0)
    img[:, :180] = 0.45                                                   # the kerb, 20+ px wide
    ys = np.arange(100, 240, 4.0)
    drawn = np.stack([190.0 + 0 * ys, ys], 1)
    out = refine_lane(img, drawn)
    assert np.abs(out[:, 0] - 200.0).max() < 0.5
    # where only the kerb is in reach, the lane stays as drawn rather than moving onto its edge
    img[:, 190:] = 0.1
    assert np.array_equal(refine_lane(img, drawn), drawn)


def test_a_shifted_and_turned_lane_keeps_its_shape_on_the_paint():
    """The fitted correction is a shift and a turn of the drawn lane (degree 1): a drawn curve
    4 px off and turned by 0.05 px a row lands on the painted curve, and a thin bright post
    15 px away on a fifth of the rows (an outlier of the ridge points) does not bend it."""
    paint = lambda y: 200.0 + 0.3 * (y - 120) + 3e-4 * (y - 120) ** 2
    img = _road(paint)
    img[200:240, 225:227] = 0.6                                           # a post on 40 rows
    ys = np.arange(40, 240, 2.0)
    drawn = np.stack([paint(ys) + 4.0 + 0.05 * (ys - 120), ys], 1)
    out = refine_lane(img, drawn)
    assert np.abs(out[:, 0] - paint(ys)).max() < 0.5
