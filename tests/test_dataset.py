"""Dataset builder: lane labels, splits, stationary spans, simulated bags, resumable builds."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from superlidar.projection import VirtualCameraRig
from superlidar.sim.dataset import H_SAMPLES, lane_labels, split_scenes, stationary_spans

REPO = Path(__file__).resolve().parents[1]


def _pose(height, pitch_deg, x=0.0, y=0.0):
    th = np.deg2rad(pitch_deg)
    c, s = np.cos(th), np.sin(th)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]      # Ry(+pitch): nose down
    T[:3, 3] = [x, y, height]
    return T


@pytest.mark.parametrize("pitch", [0.0, 15.0])
def test_lane_labels_of_a_straight_lane_match_the_projection_formula(pitch):
    """Lane y = b on flat ground, sensor at height h pitched down: for the elevation phi of a
    row's centre, the ray meets the ground at forward distance X, and the paper's pinhole column
    of (X, b) is the label (pixel-centre convention: minus 0.5)."""
    h, b = 1.7, 1.8
    rig = VirtualCameraRig()
    lane = np.stack([np.linspace(0.0, 120.0, 7), np.full(7, b), np.zeros(7)], -1)
    got = np.array(lane_labels([lane], _pose(h, pitch), rig, "front")[0])
    H, W = 240, 480
    fx, cx = W / (2 * np.tan(np.deg2rad(45))), W / 2
    phi_min, phi_max = np.deg2rad(-7), np.deg2rad(52)
    th = np.deg2rad(pitch)
    c, s = np.cos(th), np.sin(th)
    want = []
    for y in H_SAMPLES:
        phi = phi_min + (H - 1 - (y + 0.5)) / H * (phi_max - phi_min)
        # sensor-frame point of world (X, b, 0): (cX + s h, b, sX - c h); tan(phi) = z / x
        tp = np.tan(phi)
        denom = c * tp - s
        X = -h * (c + s * tp) / denom if denom < 0 else -1
        xf = c * X + s * h
        col = -fx * b / xf + cx - 0.5 if (X > 0 and X <= 120.0 and xf > 0.5) else -2.0
        want.append(col if 0 <= col <= W - 1 else -2.0)
    want = np.array(want)
    assert (want > -2).sum() > 10
    np.testing.assert_array_equal(got == -2, want == -2)
    np.testing.assert_allclose(got[want > -2], want[want > -2], atol=0.02)


def test_lane_labels_occlusion_and_order():
    rig = VirtualCameraRig()
    T = _pose(1.7, 15.0)
    left = np.array([[0, 1.8, 0], [80, 1.8, 0]], float)
    right = np.array([[0, -1.8, 0], [80, -1.8, 0]], float)
    far = np.array([[0, 9.0, 0], [80, 9.0, 0]], float)
    labels = lane_labels([far, left, right], T, rig, "front", max_lanes=2)
    assert len(labels) == 2                                # the two nearest lanes
    lx = [max(v for v in lab if v > -2) for lab in labels]
    bottom = [lab[-1] for lab in labels]
    assert bottom[0] < 240 < bottom[1] and lx[0] < lx[1]   # left lane first
    # a wall 6 m ahead in the depth image hides the lanes beyond it
    depth = np.full((240, 480), 200.0, np.float32)
    rows = np.arange(240)
    phi = np.deg2rad(-7) + (239 - (rows + 0.5)) / 240 * np.deg2rad(59)
    wall = (phi - np.deg2rad(15)) > np.arctan2(-1.7, 6.0)     # rows that see the wall
    depth[wall, :] = 4.0                                         # something nearer there
    occl = lane_labels([left, right], T, rig, "front", depth=depth)
    full = lane_labels([left, right], T, rig, "front")
    for a, b_ in zip(occl, full):
        a, b_ = np.array(a), np.array(b_)
        assert (a > -2).sum() < (b_ > -2).sum()            # far part hidden
        np.testing.assert_allclose(a[a > -2], b_[a > -2])  # near part unchanged
        assert not wall[np.asarray(H_SAMPLES)[a > -2]].any()   # none in the wall's rows


def test_split_by_scene():
    names = [f"s{i:02d}" for i in range(20)]
    street = {"s03", "s07", "s11", "s15", "s19"}
    sp = split_scenes(names, street)
    counts = {k: sum(v == k for v in sp.values()) for k in ("train", "val", "test")}
    assert counts == {"train": 14, "val": 3, "test": 3}
    for split in ("train", "val", "test"):
        assert any(sp[s] == split for s in street)
    assert split_scenes(names, street) == sp                # fixed by names
    assert set(split_scenes(["a", "b"]).values()) == {"train", "val"}


def test_stationary_spans():
    t = np.arange(0, 20, 0.1)
    x = np.where(t < 6, 0.0, np.where(t < 10, (t - 6) * 0.7, np.where(t < 13, 2.8, 2.8 + (t - 13))))
    x = np.where(t >= 14, 3.8, x)                          # still again from 14 s to the end
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    poses[:, 0, 3] = x + np.random.default_rng(0).normal(0, 0.003, len(t))
    spans = stationary_spans(t, poses)
    assert [(round(t[i], 1), round(t[j], 1)) for i, j in spans] == [(0.0, 6.0), (14.0, 19.9)]
    # a slow rotation (0.05 deg/s) is stationary for 4 s only -> no span
    ang = np.deg2rad(0.05) * t
    rot = np.tile(np.eye(4), (len(t), 1, 1))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = np.cos(ang), -np.sin(ang), \
        np.sin(ang), np.cos(ang)
    assert stationary_spans(t[:60], rot[:60]) == []
