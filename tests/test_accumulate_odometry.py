"""Motion fusion (Eq. 4), dynamic-point removal and KISS-ICP odometry on known trajectories."""

import numpy as np
import pytest
import trimesh
from scipy.spatial.transform import Rotation

from superlidar.accumulate import (accumulate_static, fuse_deskewed, fuse_with_poses, fused_stamp,
                                   remove_dynamic_points)
from superlidar.errors import InputError
from superlidar.io import ImuSample
from superlidar.odometry import GyroAttitude, Odometry, pose_stamps, read_tum, run_odometry, write_tum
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


def accelerating_pose(t):
    """x = 0.5 t + 0.75 t^2 (1.5 m/s^2), yaw 0.2 rad/s: relative poses depend on when they hold.
    A time gives a 4x4 pose, an array of N times (N, 4, 4)."""
    t = np.asarray(t, float)
    T = np.zeros(t.shape + (4, 4))
    c, s = np.cos(0.2 * t), np.sin(0.2 * t)
    T[..., 0, 0], T[..., 0, 1], T[..., 1, 0], T[..., 1, 1] = c, -s, s, c
    T[..., 2, 2] = T[..., 3, 3] = 1.0
    T[..., 0, 3], T[..., 1, 3] = 0.5 * t + 0.75 * t ** 2, 0.05 * t
    return T


def cast_moving_sweep(mesh, pose_at, rng, stamp, n=20000, period=0.1):
    """A sweep whose every ray leaves the sensor pose at its own firing time (in [stamp, stamp +
    period)) and whose point is expressed in the sensor frame of that time, like a real MID-360."""
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    t = np.sort(rng.uniform(stamp, stamp + period, n))
    T = pose_at(t)
    az, el = rng.uniform(-np.pi, np.pi, n), np.deg2rad(rng.uniform(-7, 52, n))
    d_sensor = np.c_[np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
    d_world = np.einsum("nij,nj->ni", T[:, :3, :3], d_sensor)
    hits, ray, _ = RayMeshIntersector(mesh).intersects_location(T[:, :3, 3], d_world, multiple_hits=False)
    sensor = np.einsum("nji,nj->ni", T[ray, :3, :3], hits - T[ray, :3, 3])
    return Scan(sensor, np.full(len(ray), 50.0), t[ray], stamp)


def test_odometry_poses_hold_at_the_end_of_their_sweeps():
    """KISS-ICP deskews each sweep to its last point: with an accelerating sensor the poses match
    the truth at ``pose_stamps`` (the sweeps' last point times) and not at the sweep stamps."""
    mesh = room_mesh()
    rng = np.random.default_rng(1)
    scans = [cast_moving_sweep(mesh, accelerating_pose, rng, 0.1 * i) for i in range(16)]
    est = run_odometry(scans, voxel_size=0.25, max_range=40.0)
    t_pose = pose_stamps(scans)
    np.testing.assert_allclose(t_pose, 0.1 * np.arange(16) + 0.1, atol=1e-3)
    def errors(times):   # translation of est vs the truth read at ``times``, in the first frame
        ref = np.linalg.inv(accelerating_pose(times[0]))
        return np.array([np.linalg.norm((np.linalg.inv(ref @ accelerating_pose(t)) @ T)[:3, 3])
                         for t, T in zip(times, est)])

    at_end, at_stamp = errors(t_pose), errors([s.stamp for s in scans])
    # measured: at most 2.8 cm at the ends (KISS-ICP's constant-velocity deskew under 1.5 m/s^2),
    # 24 cm at the stamps after 1.5 s: 0.75 (1.6^2 - 0.1^2 - 1.5^2) = 0.22 m from x(t) alone
    assert at_end.max() < 0.05
    assert at_stamp[-1] > 0.15 and at_stamp[-1] > 4 * at_end.max()
    # the fused cloud of raw sweeps shows the middle of its newest sweep
    assert abs(fused_stamp(scans[-1]) - (scans[-1].stamp + 0.05)) < 1e-3
    assert fused_stamp(Scan(np.zeros((3, 3)), np.zeros(3), None, 7.0)) == 7.0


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


# a sensor driving at 1.5 m/s, turning 10 deg/s and rocking 1 deg in roll and pitch at 3 Hz
def _attitude(t):
    t = np.atleast_1d(t)
    ph = 2 * np.pi * 3.0 * t
    return Rotation.from_euler("zyx", np.c_[np.radians(10.0) * t, np.radians(1.0) * np.sin(ph + 1.0),
                                            np.radians(1.0) * np.sin(ph)])


def _position(t):
    t = np.atleast_1d(t)
    return np.c_[1.5 * t, 0.2 * t, np.zeros_like(t)]


def _ideal_imu(times, h=1e-4):
    """Gyro readings of the rocking drive: the body rate by central differences of its attitude."""
    w = (_attitude(times - h).inv() * _attitude(times + h)).as_rotvec() / (2 * h)
    return [ImuSample(float(t), wi, np.zeros(3)) for t, wi in zip(times, w)]


def _rocking_sweeps(n=4000, seed=0):
    """Five 0.1 s sweeps of points 5-20 m away, each point seen from the pose at its own time,
    the poses at the sweeps' ends (as KISS-ICP's hold), and the world points."""
    rng = np.random.default_rng(seed)
    world = rng.normal(size=(5 * n, 3))
    world *= rng.uniform(5, 20, (5 * n, 1)) / np.linalg.norm(world, axis=1, keepdims=True)
    scans, poses = [], []
    for i in range(5):
        t = np.sort(rng.uniform(0.1 * i, 0.1 * i + 0.1, n))
        X = world[i * n:(i + 1) * n]
        scans.append(Scan(_attitude(t).inv().apply(X - _position(t)), np.full(n, 100.0), t, 0.1 * i))
        T = np.eye(4)
        T[:3, :3] = _attitude(t.max()).as_matrix()[0]
        T[:3, 3] = _position(t.max())[0]
        poses.append(T)
    return scans, poses, world


def test_gyro_attitude_integrates_a_constant_rate():
    w = np.array([0.0, 0.1, 0.5])
    gyro = GyroAttitude([ImuSample(t, w, np.zeros(3)) for t in np.arange(10.0, 11.0, 0.005)])
    # 0.5 s at (0, 0.1, 0.5) rad/s is a turn of 0.255 rad about that axis, between samples too
    got = gyro.at([10.0, 10.5, 10.5025])
    np.testing.assert_allclose(got[1].as_rotvec(), w * 0.5, atol=1e-9)
    np.testing.assert_allclose((got[1].inv() * got[2]).as_rotvec(), w * 0.0025, atol=1e-12)
    with pytest.raises(InputError, match="IMU samples"):
        GyroAttitude([ImuSample(0.0, w, np.zeros(3))])


def test_gyro_rotate_to_is_the_composed_rotation_per_point():
    rng = np.random.default_rng(2)
    times = np.arange(0.0, 0.5, 0.005)
    gyro = GyroAttitude([ImuSample(t, rng.normal(0, 0.5, 3), np.zeros(3)) for t in times])
    t = rng.uniform(0.0, 0.5, 3000)
    xyz = rng.normal(0, 10, (3000, 3))
    exact = (gyro.at(0.31).inv() * gyro.at(t)).apply(xyz)
    np.testing.assert_allclose(gyro.rotate_to(xyz, t, 0.31), exact, atol=1e-6)   # metres at ~10 m


def test_imu_deskewed_fusion_puts_every_point_where_the_sensor_saw_it_at_the_fused_instant():
    scans, poses, world = _rocking_sweeps()
    t_ref = fused_stamp(scans[-1])
    truth = _attitude(t_ref).inv().apply(world - _position(t_ref))
    gyro = GyroAttitude(_ideal_imu(np.arange(-0.05, 0.6, 0.005)))   # 200 Hz
    fused = fuse_deskewed(scans, poses, gyro, remove_dynamic=False)
    err = np.linalg.norm(fused.xyz - truth, axis=1)
    assert len(fused) == len(world)
    assert err.max() < 3e-3        # measured: 0.55 mm mean, 2.5 mm at most, 5-20 m away
    # whole sweeps by one pose each leave the motion inside each sweep: 0.2 m on average
    whole = np.linalg.norm(fuse_with_poses(scans, poses, remove_dynamic=False).xyz - truth, axis=1)
    assert whole.mean() > 100 * err.mean()


def test_imu_deskewed_fusion_refuses_an_imu_that_misses_the_sweeps():
    scans, poses, _ = _rocking_sweeps(n=200)
    late = GyroAttitude(_ideal_imu(np.arange(0.3, 0.6, 0.005)))
    with pytest.raises(InputError, match="do not cover"):
        fuse_deskewed(scans, poses, late)
    with pytest.raises(InputError, match="2 or more sweeps"):
        fuse_deskewed(scans[:1], poses[:1], late)


# the steady translation: a car-like sensor at 1.5 m/s along its own x axis, turning 0.5 rad/s
# (a 3 m radius) and rocking as above, so a straight line in the world would miss its path
def _turning_attitude(t):
    t = np.atleast_1d(t)
    ph = 2 * np.pi * 3.0 * t
    return Rotation.from_euler("zyx", np.c_[0.5 * t, np.radians(1.0) * np.sin(ph + 1.0),
                                            np.radians(1.0) * np.sin(ph)])


def _turning_drive(t_pose, v_body=(1.5, 0.0, 0.0), h=1e-4, bump=0.0, accelerometer=False,
                   in_g=False, bias=0.0):
    """Poses at ``t_pose`` of the drive ``p' = R(t) v_body`` (integrated at 0.1 ms; a 3 m circle,
    rocking), over a ``bump`` m high (up and down within 0.5 s, 0.25 s before the last pose), and
    its ideal 200 Hz IMU: the gyro, and where ``accelerometer`` the specific force ``R^T (a + g
    z)`` plus ``bias`` m/s^2 on the sensor's z axis (in g where ``in_g``, as livox_ros_driver2
    publishes it; without it, zeros)."""
    from superlidar.odometry import GRAVITY

    t_bump = t_pose[-1] - 0.25

    def bump_rate(t):
        return -2 * (t - t_bump) / 0.15 ** 2 * bump * np.exp(-((t - t_bump) / 0.15) ** 2)

    def vel(t):
        return _turning_attitude(t).apply(np.asarray(v_body)) + np.outer(bump_rate(t), [0, 0, 1])

    fine = np.arange(0.0, t_pose[-1] + 2 * h, h)
    v = vel(fine)
    p = np.concatenate([np.zeros((1, 3)), np.cumsum(0.5 * (v[1:] + v[:-1]) * h, 0)])
    poses = np.repeat(np.eye(4)[None], len(t_pose), 0)
    poses[:, :3, :3] = _turning_attitude(t_pose).as_matrix()
    poses[:, :3, 3] = np.stack([np.interp(t_pose, fine, p[:, j]) for j in range(3)], 1)
    times = np.arange(0.0, t_pose[-1] + 0.05, 0.005)
    w = (_turning_attitude(times - h).inv() * _turning_attitude(times + h)).as_rotvec() / (2 * h)
    acc = (vel(times + h) - vel(times - h)) / (2 * h)
    f = _turning_attitude(times).inv().apply(acc + [0, 0, GRAVITY]) + [0, 0, bias]
    f = f / (GRAVITY if in_g else 1.0) if accelerometer else np.zeros_like(f)
    return poses, GyroAttitude([ImuSample(float(t), wi, fi) for t, wi, fi in zip(times, w, f)])


def _bumpy_drive(t_pose, **kwargs):
    """:func:`_turning_drive` over a 3 cm bump, with the accelerometer."""
    return _turning_drive(t_pose, bump=0.03, accelerometer=True, **kwargs)


def _window_error(poses, truth, k=5):
    """Oldest-to-newest translation of a k-sweep window against the truth's, in the newest frame."""
    rel = lambda P: (P[-k, :3, 3] - P[-1, :3, 3]) @ P[-1, :3, :3]
    return float(np.linalg.norm(rel(poses) - rel(truth)))


def test_steady_positions_keep_an_exact_turning_drive_and_average_out_noise():
    from superlidar.odometry import STEADY_HISTORY, steady_positions

    t_pose = 0.1 + 0.1 * np.arange(20)
    truth, gyro = _turning_drive(t_pose)
    # exact positions on a 3 m circle (rocking): the model holds, the fit returns them
    fit = steady_positions(truth, t_pose, gyro)
    assert np.abs(fit[-STEADY_HISTORY:, :3, 3] - truth[-STEADY_HISTORY:, :3, 3]).max() < 1e-4   # 1.6 um
    np.testing.assert_array_equal(fit[:-STEADY_HISTORY], truth[:-STEADY_HISTORY])   # older kept
    np.testing.assert_array_equal(fit[:, :3, :3], truth[:, :3, :3])                 # rotations kept
    # a straight world line through the same 12 positions misses the circle by centimetres
    t = t_pose[-12:]
    A = np.stack([np.ones(12), t], 1)
    line = A @ np.linalg.lstsq(A, truth[-12:, :3, 3], rcond=None)[0]
    assert np.abs(line - truth[-12:, :3, 3]).max() > 0.02     # measured: 5.3 cm
    # 3 cm of independent noise per position (KISS-ICP's step jitter): the window's error
    # falls to about a quarter (sqrt(2) sigma for two raw poses against ~0.33 sigma for the
    # fitted slope over 1.1 s; measured over 50 draws: 1.6 cm against 7.1, 0.22 of it)
    rng = np.random.default_rng(0)
    raw, steady = [], []
    for _ in range(50):
        noisy = truth.copy()
        noisy[:, :3, 3] += rng.normal(0, 0.03, (len(truth), 3))
        raw.append(_window_error(noisy, truth))
        steady.append(_window_error(steady_positions(noisy, t_pose, gyro), truth))
    assert np.mean(steady) < 0.45 * np.mean(raw)
    # fewer than 3 poses: nothing to fit, returned as they are
    np.testing.assert_array_equal(steady_positions(truth[:2], t_pose[:2], gyro), truth[:2])


def test_steady_positions_take_a_bump_from_the_accelerometer():
    from superlidar.odometry import steady_positions

    t_pose = 0.1 + 0.1 * np.arange(120)          # 12 s: the IMU's gravity reading over 10 s
    truth, imu = _bumpy_drive(t_pose)
    # exact positions: one velocity misses the bump (measured 1.6 cm over the last window), the
    # accelerometer's height follows it (measured 0.56 mm)
    assert _window_error(steady_positions(truth, t_pose, imu, vertical_history=0), truth) > 0.015
    with_acc = steady_positions(truth, t_pose, imu)
    assert _window_error(with_acc, truth) < 1e-3
    np.testing.assert_array_equal(with_acc[:, :3, :3], truth[:, :3, :3])          # rotations kept
    # the same readings in g (livox_ros_driver2's unit) give the same poses
    _, imu_g = _bumpy_drive(t_pose, in_g=True)
    np.testing.assert_allclose(imu_g.f, imu.f, rtol=1e-12)
    np.testing.assert_allclose(steady_positions(truth, t_pose, imu_g), with_acc, atol=1e-9)
    # an uncalibrated accelerometer, 0.3 m/s^2 off along gravity: the reading of gravity is
    # measured, not assumed, so the height holds (measured 0.57 mm; taking the nominal 9.80665
    # instead, ad hoc, the window was 6.0 cm off)
    _, biased = _bumpy_drive(t_pose, bias=0.3)
    assert _window_error(steady_positions(truth, t_pose, biased), truth) < 1e-3
    # 3 cm of noise per position: the accelerometer's height still helps (50 draws; measured
    # 1.4 cm against 2.2 cm mean window error)
    rng = np.random.default_rng(0)
    gyro_only, both = [], []
    for _ in range(50):
        noisy = truth.copy()
        noisy[:, :3, 3] += rng.normal(0, 0.03, (len(truth), 3))
        gyro_only.append(_window_error(steady_positions(noisy, t_pose, imu, vertical_history=0), truth))
        both.append(_window_error(steady_positions(noisy, t_pose, imu), truth))
    assert np.mean(both) < 0.8 * np.mean(gyro_only)
    # without accelerometer readings (all zero) the vertical step is skipped
    no_acc = GyroAttitude([ImuSample(t, w, np.zeros(3)) for t, w in zip(imu.t, imu.w)])
    assert no_acc.f is None
    np.testing.assert_array_equal(steady_positions(truth, t_pose, no_acc),
                                  steady_positions(truth, t_pose, imu, vertical_history=0))
