"""Lane labels come from the simulator's geometry, never from the densifier under test: a lane
point the ray-cast depth hides is dropped, a point it shows is kept, whatever a densified depth
says (here built to say the opposite of the geometry at every point)."""

import math

import numpy as np

from apps.lanes.labels import geometry_labels
from superlidar.projection import VirtualCameraRig
from superlidar.sim import textures as tx
from superlidar.sim.dataset import H_SAMPLES, lane_labels
from superlidar.sim.lidar import LidarSimulator
from superlidar.sim.scenes import Builder, Scene

H, PITCH, Y0 = 1.7, math.radians(15.0), -1.8          # sensor height, pitch; the lane's y
WALL_X, WALL_T, WALL_H = 10.0, 0.2, 0.8              # a low wall across the lane


def _scene():
    atlas = tx.Atlas()
    road, wall = atlas.add(tx.uniform("road", 0.5, "road")), atlas.add(tx.uniform("wall", 0.3, "wall"))
    b = Builder(atlas)
    b.quad((-5, -10, 0), (60, -10, 0), (60, 10, 0), (-5, 10, 0), road, origin=(-5, -10, 0),
           u=(1, 0, 0), v=(0, 1, 0))
    b.box((WALL_X, Y0, WALL_H / 2), (WALL_T, 4.0, WALL_H), 0.0, wall)
    mesh, mat, o, u, v = b.build()
    lane = np.array([[0.0, Y0, 0.0], [50.0, Y0, 0.0]])
    return Scene("hand", "hand", 0, mesh, mat, o, u, v, atlas, [], [lane], ["solid"], [(0.0, 0.0)]), lane


def _pose():
    c, s = math.cos(PITCH), math.sin(PITCH)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]      # x axis tilted 15 deg down
    T[2, 3] = H
    return T


def _ground_ahead(y: float) -> float:
    """Distance X ahead where sample row y (continuous y + 0.5) meets the ground (as in
    test_lanes_build: elevation phi in the sensor frame, pitch t)."""
    phi = math.radians(-7.0 + (239 - (y + 0.5)) / 240 * 59.0)
    c, s = math.cos(PITCH), math.sin(PITCH)
    return H * (c + math.tan(phi) * s) / (s - math.tan(phi) * c)


def test_occluded_points_are_dropped_and_visible_kept_whatever_the_densifier_says():
    scene, lane = _scene()
    rig, T = VirtualCameraRig(), _pose()
    sim = LidarSimulator(scene, condition="night", noise=False)
    (labels,), (_, depth, _) = geometry_labels(sim, [lane], T, rig, 0.0)
    # by hand: the sight line to (X, Y0, 0) passes the wall's near face (x = 9.9) at height
    # H (1 - 9.9 / X), under its top (0.8 m) for X < 9.9 H / (H - 0.8) = 18.7 m; just behind the
    # wall the labels' tolerance (depth >= 0.93 r - 0.3) still counts a point seen
    hidden, seen = [], []
    for k, y in enumerate(H_SAMPLES):
        X = _ground_ahead(y)                             # < 0 above the horizon
        if 11.5 <= X <= 18.0:
            hidden.append(k)
        elif 5.0 <= X <= 9.5 or 19.5 <= X <= 30.0:
            seen.append(k)
    assert len(hidden) >= 5 and len(seen) >= 10
    lab = np.array(labels)
    assert (lab[hidden] == -2).all()                     # occluded by the wall: dropped
    assert (lab[seen] >= 0).all()                        # in sight: kept
    # a densified depth built to say the opposite: far (100 m) where the wall hides the lane,
    # 0.5 m where the road is in sight; judged on it, the labels would be the opposite
    liar = np.where(depth > 0, 100.0, 0.0).astype(np.float32)
    rows = np.array(H_SAMPLES)
    liar[rows[seen]] = 0.5
    (lied,) = lane_labels([lane], T, rig, "front", depth=liar)
    lied = np.array(lied)
    assert (lied[hidden] >= 0).all() and (lied[seen] == -2).all()
    # the labels never see it: geometry_labels takes no densified depth, and a replay's labels
    # (apps.lanes.replay.WorldLaneLabels) and the lane dataset's (build_street) are geometry_labels
    (again,), _ = geometry_labels(sim, [lane], T, rig, 0.0)
    np.testing.assert_array_equal(np.array(again), lab)


def test_world_lanes_without_their_scene_are_refused(tmp_path):
    """A ``<bag>.lanes.json`` from before the scene's truth was written cannot be judged on
    geometry: one clear error, not labels from a densifier."""
    import json

    import pytest

    from apps.lanes.replay import WorldLaneLabels
    from superlidar.errors import InputError

    lanes = tmp_path / "bag.lanes.json"
    lanes.write_text(json.dumps({"frame": "world", "scene": "street", "styles": [],
                                 "lanes": [[[0, -1.8, 0], [50, -1.8, 0]]]}))
    (tmp_path / "bag.gt.tum").write_text("1700000000.0 0 0 1.7 0 0 0 1\n")
    with pytest.raises(InputError, match="no scene to judge"):
        WorldLaneLabels(lanes, tmp_path / "bag.gt.tum", VirtualCameraRig())
