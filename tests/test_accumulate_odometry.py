"""Motion fusion (Eq. 4), dynamic-point removal and KISS-ICP odometry on known trajectories."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from superlidar.accumulate import accumulate_static, fuse_with_poses, remove_dynamic_points
from superlidar.odometry import Odometry, read_tum, run_odometry, write_tum
from superlidar.scan import Scan


def pose(x=0.0, y=0.0, z=0.0, yaw_deg=0.0, roll_deg=0.0, pitch_deg=0.0):
    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("xyz", [roll_deg, pitch_deg, yaw_deg], degrees=True).as_matrix()
    T[:3, 3] = [x, y, z]
    return T


def wall_scan(world_T_sensor, wall_x=10.0, n=2000, seed=0, stamp=0.0):
    """Points of the plane x = wall_x (world), seen from the sensor, in the sensor frame."""
    rng = np.random.default_rng(seed)
    world = np.c_[np.full(n, wall_x), rng.uniform(-5, 5, n), rng.uniform(-1, 3, n)]
    sensor = (world - world_T_sensor[:3, 3]) @ world_T_sensor[:3, :3]
    return Scan(sensor, rng.uniform(0, 255, n), np.full(n, stamp), stamp)


def test_fusion_with_known_poses_puts_a_wall_at_one_depth():
    poses = [pose(x=0.1 * i, yaw_deg=2.0 * i) for i in range(5)]
    scans = [wall_scan(T, seed=i, stamp=0.1 * i) for i, T in enumerate(poses)]
    fused = fuse_with_poses(scans, poses, remove_dynamic=False)
    # In the newest frame (x = 0.4, yaw 8 deg) the wall x = 10 is the line
    # cos(8) x' - sin(8) y' = 10 - 0.4 in sensor coordinates.
    a = np.deg2rad(8.0)
    dist = np.cos(a) * fused.xyz[:, 0] - np.sin(a) * fused.xyz[:, 1]
    np.testing.assert_allclose(dist, 9.6, atol=1e-4)
    assert len(fused) == 5 * 2000
    # static accumulation of the same sweeps smears the wall over the 0.4 m travelled
    smeared = accumulate_static(scans)
    assert np.ptp(smeared.xyz[:, 0]) > 0.3


def test_dynamic_ghosts_are_removed_and_static_points_kept():
    static = wall_scan(np.eye(4), n=20000, seed=1)
    # a car 5 m ahead in the older sweep, gone in the newest: the newest sees the wall behind it
    car = np.c_[np.full(300, 5.0), np.random.default_rng(2).uniform(-1, 1, 300),
                np.random.default_rng(3).uniform(0, 1.5, 300)]
    older = Scan(np.r_[static.xyz[:10000], car], np.zeros(10300), np.zeros(10300), 0.0)
    newest = Scan(static.xyz[10000:], np.zeros(10000), np.full(10000, 0.1), 0.1)
    keep = remove_dynamic_points([older], newest)
    assert keep[:10000].mean() > 0.999          # the wall stays
    assert keep[10000:].mean() < 0.2            # most of the ghost car goes
    fused = fuse_with_poses([older, newest], [np.eye(4), np.eye(4)])
    assert fused.extra["dynamic_removed"] == int((~keep).sum())


def room_mesh():
    room = trimesh.creation.box(extents=(24.0, 16.0, 5.0))
    room.apply_translation((4.0, 1.0, 1.5))
    parts = [room]
    for cx, cy, sx, sy, h in [(6, 4, 1.0, 2.0, 2.0), (-3, -4, 2.0, 1.0, 3.0), (10, -3, 1.5, 1.5, 1.0),
                              (1, 5, 0.5, 0.5, 4.0), (12, 6, 3.0, 0.4, 2.5)]:
        b = trimesh.creation.box(extents=(sx, sy, h))
        b.apply_translation((cx, cy, -1.0 + h / 2))
        parts.append(b)
    return trimesh.util.concatenate(parts)


def cast_sweep(mesh, world_T_sensor, rng, n=20000, stamp=0.0):
    az = rng.uniform(-np.pi, np.pi, n)
    el = np.deg2rad(rng.uniform(-7, 52, n))
    d_sensor = np.c_[np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
    d_world = d_sensor @ world_T_sensor[:3, :3].T
    origins = np.repeat(world_T_sensor[None, :3, 3], n, axis=0)
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    hits, ray_idx, _ = RayMeshIntersector(mesh).intersects_location(origins, d_world, multiple_hits=False)
    sensor = (hits - world_T_sensor[:3, 3]) @ world_T_sensor[:3, :3]
    return Scan(sensor, np.full(len(sensor), 50.0), np.full(len(sensor), stamp), stamp)


def test_kiss_icp_recovers_a_known_trajectory():
    mesh = room_mesh()
    rng = np.random.default_rng(0)
    truth = [pose(x=0.12 * i, y=0.02 * i, yaw_deg=1.5 * i, roll_deg=0.5 * np.sin(i), pitch_deg=0.3 * i)
             for i in range(20)]
    scans = [cast_sweep(mesh, T, rng, stamp=0.1 * i) for i, T in enumerate(truth)]
    est = run_odometry(scans, voxel_size=0.25, max_range=40.0)
    for T_true, T_est in zip(truth, est):
        err = np.linalg.inv(T_true) @ T_est       # truth[0] is the identity, as is est[0]
        assert np.linalg.norm(err[:3, 3]) < 0.05
        assert np.degrees(Rotation.from_matrix(err[:3, :3]).magnitude()) < 0.5


def test_tum_round_trip(tmp_path):
    poses = [pose(x=1.0, y=-2.0, z=0.5, yaw_deg=30, roll_deg=5, pitch_deg=-3), pose(x=2.0)]
    write_tum(tmp_path / "t.tum", [0.5, 0.6], poses)
    stamps, back = read_tum(tmp_path / "t.tum")
    np.testing.assert_allclose(stamps, [0.5, 0.6])
    np.testing.assert_allclose(back, np.stack(poses), atol=1e-8)
    first = (tmp_path / "t.tum").read_text().split()
    assert [float(v) for v in first[1:4]] == [1.0, -2.0, 0.5]


def test_bad_tum_and_empty_sweep_are_input_errors(tmp_path):
    from superlidar.errors import InputError

    (tmp_path / "bad.tum").write_text("0 1 2 3\n")
    with pytest.raises(InputError):
        read_tum(tmp_path / "bad.tum")
    with pytest.raises(InputError):
        Odometry().register(Scan(np.zeros((0, 3)), np.zeros(0), np.zeros(0), 0.0))
