"""Anchors, lane encoding/decoding and NMS of the LaneATT lane detector (hand-worked numbers)."""

import numpy as np
import pytest
import torch

from apps.lanes.anchors import BOTTOM_ANGLES, decode_points, LEFT_ANGLES, RIGHT_ANGLES, generate_anchors, row_ys
from apps.lanes.data import apply_affine, lanes_to_targets
from apps.lanes.model import anchor_distances, proposal_rows, target_rows
from apps.lanes.nms import lane_nms
from apps.lanes.tusimple import points_to_tusimple

H, W = 240, 480


def test_anchor_counts_and_angle_sets():
    a = generate_anchors(H, W)
    assert len(a) == 6 * 72 * 2 + 15 * 128 == 2784
    assert sorted(set(a.angle[a.side == 0])) == sorted(LEFT_ANGLES)
    assert sorted(set(a.angle[a.side == 1])) == sorted(RIGHT_ANGLES)
    assert sorted(set(a.angle[a.side == 2])) == sorted(BOTTOM_ANGLES)
    # every (origin, angle) pair exists once per side
    assert (a.side == 0).sum() == 72 * 6 and (a.side == 2).sum() == 128 * 15


def test_anchors_start_on_the_borders():
    a = generate_anchors(H, W)
    ys = row_ys(H)
    # rows: y_k = 239 (1 - k/71) (pixel centres at integers); row 0 the bottom row, 71 the top
    assert ys[0] == 239 and ys[-1] == 0 and ys[1] == pytest.approx(239 - 239 / 71)
    left, right, bottom = (a.side == 0), (a.side == 1), (a.side == 2)
    k = np.arange(len(a))
    x_at_start = a.xs[k, a.start]
    # left anchors start at x = 0, right ones at x = W - 1, at their origin row; 1 row apart
    assert np.allclose(x_at_start[left], 0.0, atol=1e-3)
    assert np.allclose(x_at_start[right], W - 1, atol=1e-3)
    assert sorted(set(a.start[left])) == list(range(72))
    # bottom anchors start at row 0 at x = 479 i / 127, i = 0..127, corners included
    assert np.all(a.start[bottom] == 0)
    xb = np.unique(np.round(x_at_start[bottom], 3))
    assert np.allclose(xb, np.arange(128) * 479 / 127, atol=1e-3)


def test_anchor_direction_matches_its_angle():
    a = generate_anchors(H, W)
    # bottom anchor from the lower-left corner at 30 deg: x(y=0) = 479 / tan 30 = 829.65 px
    i = np.flatnonzero((a.side == 2) & (a.origin[:, 0] == 0.0) & (a.angle == 30.0))[0]
    assert a.xs[i, -1] == pytest.approx(829.65, abs=1e-2)
    # the vertical bottom anchor keeps its x at every row
    j = np.flatnonzero((a.side == 2) & (a.angle == 90.0))
    assert np.allclose(a.xs[j].std(1), 0.0, atol=1e-3)
    # right anchors go up-left, left anchors up-right
    assert np.all(np.diff(a.xs[a.side == 1][:, :5], axis=1) < 0)
    assert np.all(np.diff(a.xs[a.side == 0][:, :5], axis=1) > 0)
    # length: the 30 deg anchor from the lower-left corner leaves the image at x = 479, i.e. at
    # y = 239 (1 - tan 30) = 101.0 px -> rows with k = 71 (1 - y/239) <= 71 tan 30 = 40.99,
    # i.e. k = 0..40: 41 rows
    assert a.length[i] == 41


def test_lane_on_known_line_encodes_to_its_anchor_and_decodes_within_1px():
    a = generate_anchors(H, W)
    y0 = 1 - 35 / 71                        # the left anchor with origin row 35, angle 30 deg
    want = np.flatnonzero((a.side == 0) & (a.start == 35) & (a.angle == 30.0))[0]

    def x_line(y):                          # that anchor, shifted right by 3 px
        return (W - 1) * (y0 - y / (H - 1)) / np.tan(np.deg2rad(30.0)) + 3.0

    ys = np.linspace(y0 * (H - 1) - 1, 60, 30)
    lane = np.stack([x_line(ys), ys], 1)
    lane = lane[lane[:, 0] < W]
    tgt = torch.from_numpy(lanes_to_targets([lane], H, W))[:1]
    d = anchor_distances(torch.from_numpy(a.xs), tgt[:, :-2])[:, 0]
    best = int(d.argmin())
    assert best == want
    assert float(d[best]) == pytest.approx(3.0, abs=1e-3)
    # the neighbouring origins are 479 (1/71) / tan 30 = 11.7 px away: farther than 3 px
    assert float(np.sort(d.numpy())[1]) > 8.0
    # encode: start/length of the target, offsets = target - anchor; decode them back
    start, length, _ = target_rows(tgt)
    # the lane's lower end: y = y0 239 - 1 = 120.18 -> row 71 (1 - 120.18/239) = 35.30 (1/8 row)
    assert float(start[0]) == pytest.approx(35.30, abs=0.125)
    offsets = torch.nan_to_num(tgt[0, :-2] - torch.from_numpy(a.xs[best]))
    xs = proposal_rows(start, length, torch.from_numpy(a.xs[best])[None] + offsets[None], W)[0]
    pts = decode_points(xs.numpy(), float(start[0]), float(start[0] + length[0]), H, W)
    h_samples = np.arange(65, 125, 5)         # inside the lane: y from 60 to 120.18
    got = np.array(points_to_tusimple(pts, h_samples, W))
    assert np.all(got >= 0)
    assert np.max(np.abs(got - x_line(h_samples))) < 1.0


def test_nms_removes_a_duplicate_and_keeps_distinct_lanes():
    ys = row_ys(H)
    base = 100 + 0.5 * (H - ys)
    far = 400 - 0.5 * (H - ys)
    dup = base + 2.0
    upper_only = base.copy()                # same x as `base` but on rows base does not cover
    base_short, upper = base.copy(), upper_only
    base_short[40:] = np.nan
    upper[:40] = np.nan
    xs = torch.tensor(np.stack([base_short, dup, far, upper]), dtype=torch.float32)
    dup_short = xs[1].clone()
    dup_short[40:] = float("nan")
    xs[1] = dup_short
    scores = torch.tensor([0.9, 0.95, 0.7, 0.6])
    keep = lane_nms(xs, scores, threshold=45 * 480 / 640).tolist()
    assert keep == [1, 2, 3]                # 0 duplicates 1 (2 px apart); 3 shares no row with 1
    assert lane_nms(xs, scores, threshold=1.0).tolist() == [1, 0, 2, 3]
    assert lane_nms(xs, scores, threshold=45, top_k=2).tolist() == [1, 2]


def test_flip_and_shift_move_image_and_lanes_together():
    img = np.zeros((2, H, W), np.float32)
    img[0, :, 100] = 1.0                    # a bright column: pixel 100, centre x = 100
    lane = np.stack([np.full(10, 100.0), np.linspace(20, 230, 10)], 1)
    out, lanes = apply_affine(img, [lane], 0.0, 1.0, 0.0, 0.0, flip=True)
    assert np.argmax(out[0, 120]) == 479 - 100
    assert np.allclose(lanes[0][:, 0], 379.0)
    out, lanes = apply_affine(img, [lane], 0.0, 1.0, 10.0, 0.0, flip=False)
    assert np.argmax(out[0, 120]) == 110
    assert np.allclose(lanes[0][:, 0], 110.0)
    # rotation by 90 deg about the image centre (239.5, 119.5): x' = cx + (y - cy),
    # y' = cy - (x - cx) (counter-clockwise on screen): (100, 119.5) -> (239.5, 259.0)
    _, lanes = apply_affine(img, [np.array([[100.0, 119.5]])], 90.0, 1.0, 0.0, 0.0, flip=False)
    assert np.allclose(lanes[0], [[239.5, 259.0]], atol=1e-9)
