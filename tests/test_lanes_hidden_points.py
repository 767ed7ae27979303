"""apps/lanes/visible.py: lane points hidden from the sensor, against a road and a car built by hand."""

import numpy as np

from apps.lanes.tusimple import points_to_tusimple
from apps.lanes.visible import VisibilityConfig, ground_plane, mark_visible, on_every_row
from superlidar.projection import VirtualCameraRig

PITCH = np.radians(15.0)
HEIGHT = 1.7
# the road in the sensor frame of a sensor 1.7 m up, pitched 15 deg forward: n . p + d = 0
ROAD_N = np.array([-np.sin(PITCH), 0.0, np.cos(PITCH)])
ROAD_D = HEIGHT


def _road_depth(rig):
    """Range to the road along every pixel of the front view (0 where the ray misses it)."""
    b = rig.pixel_bearings("front")
    nb = b @ ROAD_N
    return np.where(nb < -1e-6, -ROAD_D / np.where(nb == 0, 1, nb), 0.0)


def test_ground_plane_is_found_among_outliers():
    rng = np.random.default_rng(1)
    u, v = rng.uniform(-10, 10, 600), rng.uniform(2, 30, 600)
    e1 = np.cross(ROAD_N, [0, 1.0, 0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(ROAD_N, e1)
    road = -ROAD_D * ROAD_N + u[:, None] * e2 + v[:, None] * e1 + rng.normal(0, 0.02, (600, 1)) * ROAD_N
    clutter = rng.uniform([-10, -10, -2], [30, 10, 4], (300, 3))
    n, d = ground_plane(np.vstack([road, clutter]), VisibilityConfig(seed=3))
    if n @ ROAD_N < 0:
        n, d = -n, -d
    assert np.degrees(np.arccos(min(1.0, n @ ROAD_N))) < 1.0
    assert abs(d - ROAD_D) < 0.02
    assert ground_plane(clutter[:20]) is None          # too few points for a plane of 50


def test_points_behind_a_car_are_hidden_and_the_rest_seen():
    rig = VirtualCameraRig()
    depth = _road_depth(rig)
    H, W = depth.shape
    rows = np.arange(150, 236, 2, dtype=np.float64)
    lane = np.stack([np.full(len(rows), W / 2 + 40.0), rows], 1)   # a lane of points (x, y)
    depth[170:191, int(W / 2) + 20:int(W / 2) + 60] = 4.0             # a car 4 m away hides them
    assert (_road_depth(rig)[170:191, int(W / 2) + 40] > 4.0 / 0.93 + 0.5).all()   # (it does)
    out = mark_visible([{"points": lane, "score": 0.9}], depth, rig)
    assert out[0]["score"] == 0.9
    pts = out[0]["points"]                                           # tested on every row
    np.testing.assert_array_equal(pts[:, 1], np.arange(150, 235))
    assert (pts[:, 0] == W / 2 + 40.0).all()
    np.testing.assert_array_equal(out[0]["visible"], (pts[:, 1] < 170) | (pts[:, 1] > 190))
    # no road in the view (everything 2 m away, a wall): no plane, every point left visible
    wall = mark_visible([{"points": lane}], np.full((H, W), 2.0), rig)
    assert wall[0]["visible"].all()


def test_a_lane_is_resampled_on_every_row_with_its_ends_kept():
    # points a strip apart (3.3 rows) with continuous ends, x = 100 + 0.5 y
    y = np.array([57.4, 60.0, 63.3, 66.6, 69.2])
    out = on_every_row(np.stack([100 + 0.5 * y, y], 1)[::-1], 240)   # any order in
    np.testing.assert_allclose(out[:, 1], np.r_[57.4, np.arange(58, 70), 69.2])
    np.testing.assert_allclose(out[:, 0], 100 + 0.5 * out[:, 1])


def test_hidden_points_leave_their_rows_absent_in_tusimple():
    pts = np.array([[50.0, 100], [52, 120], [54, 150], [56, 160], [58, 200]])
    vis = np.array([True, True, False, True, True])
    hs = [100, 120, 148, 152, 156, 160, 200]
    # nearest point by row: 100, 120, 150 (hidden), 150 (hidden), 160, 160, 200
    assert points_to_tusimple(pts, hs, 480, visible=vis) == [50.0, 52.0, -2, -2, 55.2, 56.0, 58.0]
    assert points_to_tusimple(pts, hs, 480) == [50.0, 52.0, 53.9, 54.4, 55.2, 56.0, 58.0]
