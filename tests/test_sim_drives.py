"""Drives: speeds, stops, mount, and the synthesised IMU checked against the trajectory."""

from types import SimpleNamespace

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from superlidar.errors import InputError
from superlidar.sim.drives import GRAVITY, ImuNoise, make_drive

SQUARE = SimpleNamespace(name="square", drive_path=[(0, 0), (40, 0), (40, 25), (0, 25), (0, 0)])


@pytest.mark.parametrize("speed", [0.7, 1.5])
def test_cruise_speed_matches_request(speed):
    d = make_drive(SQUARE, speed=speed, seed=3, n_stops=0)
    # the middle of the first 40 m straight (well away from the corners' smoothing)
    t = np.linspace(0, d.duration, 20000)
    base = d.base_pose_at(t)
    x, y = base[:, 0, 3], base[:, 1, 3]
    sel = (x > 12) & (x < 28) & (np.abs(y) < 1)
    v = np.hypot(np.gradient(x, t), np.gradient(y, t))[sel]
    assert sel.sum() > 100
    assert np.median(v) == pytest.approx(speed, rel=0.01)
    assert v.max() < speed * 1.02


def test_stops_are_stationary_and_last_long_enough():
    d = make_drive(SQUARE, seed=1, n_stops=3, stop_seconds=7.0)
    assert len(d.stops) == 3
    for t0, t1 in d.stops:
        assert t1 - t0 == pytest.approx(7.0)
        P = d.pose_at(np.linspace(t0, t1, 71))
        assert np.abs(P - P[0]).max() == 0.0
        w, f = d.imu_ideal(np.linspace(t0 + 0.01, t1 - 0.01, 50))
        assert np.abs(w).max() < 1e-9
        # at rest the accelerometer feels gravity only: R^T (0, 0, g)
        np.testing.assert_allclose(f, (P[0, :3, :3].T @ [0, 0, GRAVITY])[None].repeat(50, 0),
                                   atol=1e-6)


def test_mount_height_and_pitch():
    d = make_drive(SQUARE, seed=2, n_stops=1, mount_height=1.8, mount_pitch_deg=15.0,
                   roughness=0.0)
    T = d.pose_at(np.mean(d.stops[0]))
    assert T[2, 3] == pytest.approx(1.8, abs=1e-9)      # flat ground, no roughness
    fwd = T[:3, 0]                                      # sensor x axis in the world
    assert np.degrees(np.arcsin(-fwd[2])) == pytest.approx(15.0, abs=1e-6)  # pitched down
    assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)


def test_uneven_ground_moves_pitch_roll_and_height():
    d = make_drive(SQUARE, seed=5, n_stops=0)
    t = np.linspace(2, d.duration - 2, 3000)
    T = d.pose_at(t)
    eul = Rotation.from_matrix(T[:, :3, :3]).as_euler("ZYX", degrees=True)
    assert 0.2 < np.std(eul[:, 1]) < 3 and 0.2 < np.std(eul[:, 2]) < 3   # pitch, roll wobble
    assert 0.003 < np.std(T[:, 2, 3]) < 0.05                               # bumps of cm


def test_imu_integrates_back_to_the_trajectory_rotation():
    d = make_drive(SQUARE, speed=1.5, seed=4, n_stops=0)
    rate = 200.0
    # a span with a turn in it: the first corner
    turn = np.flatnonzero(np.abs(d.imu_ideal(np.arange(0, d.duration, 0.05))[0][:, 2]) > 0.2)[0]
    t0 = turn * 0.05 - 0.5
    for noise, tol in ((None, 2e-3), (ImuNoise(), 2.5e-2)):
        imu = d.imu(rate=rate, seed=0, noise=noise, t0=t0, t1=t0 + 2.0)
        R = np.eye(3)
        for s in imu:  # midpoint-free zero-order hold of the body rate: dR = exp(w dt)
            R = R @ Rotation.from_rotvec(s.angular_velocity / rate).as_matrix()
        Ta, Tb = d.pose_at(t0), d.pose_at(t0 + len(imu) / rate)
        truth = Ta[:3, :3].T @ Tb[:3, :3]
        angle_true = np.linalg.norm(Rotation.from_matrix(truth).as_rotvec())
        err = np.linalg.norm(Rotation.from_matrix(R.T @ truth).as_rotvec())
        assert angle_true > 0.3           # the span really turns
        assert err < tol, (noise, err)


def test_imu_accelerometer_sees_centripetal_acceleration_in_a_turn():
    d = make_drive(SQUARE, speed=1.5, seed=4, n_stops=0, roughness=0.0)
    t = np.arange(1.0, d.duration - 1.0, 0.01)
    w, f = d.imu_ideal(t)
    v = d.speed_at(t)
    # level ground: lateral specific force = v * yaw rate (centripetal), vertical = g
    turning = np.abs(w[:, 2]) > 0.3
    np.testing.assert_allclose(f[turning, 1], v[turning] * w[turning, 2], rtol=0.02, atol=0.01)
    np.testing.assert_allclose(f[:, 2], GRAVITY, atol=1e-3)


def test_imu_samples_rate_and_noise_level():
    d = make_drive(SQUARE, seed=0, n_stops=1, stop_seconds=10.0)
    t0, t1 = d.stops[0]
    imu = d.imu(rate=200, seed=7, t0=t0, t1=t1)
    assert len(imu) == 2000
    assert np.allclose(np.diff([s.stamp for s in imu]), 0.005)
    g = np.array([s.angular_velocity for s in imu])
    # white noise 1e-4 * sqrt(200) = 1.41e-3 rad/s per sample around a slowly varying bias
    assert np.std(np.diff(g, axis=0), axis=0) / np.sqrt(2) == pytest.approx([1.414e-3] * 3, rel=0.1)


def test_car_drive_and_bad_input():
    car = make_drive(SQUARE, kind="car", seed=0, n_stops=0)
    t = np.linspace(0, car.duration, 5000)
    v = np.linalg.norm(np.gradient(car.base_pose_at(t)[:, :2, 3], t, axis=0), axis=1)
    assert v.max() == pytest.approx(6.0, rel=0.02)
    assert car.pose_at(10.0)[2, 3] == pytest.approx(1.7, abs=0.1)
    with pytest.raises(InputError):
        make_drive(SQUARE, kind="boat")
    with pytest.raises(InputError):
        make_drive(SimpleNamespace(name="x", drive_path=[(1, 1)]))
