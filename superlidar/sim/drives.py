"""Seeded drives through a scene: where the sensor is at every instant, and what its IMU feels.

A :class:`Drive` is a smooth ground trajectory built from a scene's ``drive_path`` waypoints:

1. **Path.** The waypoint polyline is resampled every 5 cm and smoothed with a Gaussian along its
   arc length (``corner_sigma``: 0.8 m for the robot, 3 m for the car), which rounds corners into
   turns a ground vehicle can drive; heading and curvature come from the smoothed curve. A car
   drive may keep a lateral offset from the path (lane following on a street).
2. **Velocity profile.** Cruise speed, capped in turns by the lateral acceleration limit
   (``v <= sqrt(a_lat / |kappa|)``), with acceleration and braking limits (forward/backward pass on
   a 5 cm grid). Between grid points the acceleration is constant, so ``s(t)`` is exact and
   piecewise quadratic. Stops brake to 0 and dwell ``stop_seconds``; the drive starts standing
   still for ``start_still`` s (an IMU wants that) and ends braking to a halt.
3. **Uneven ground.** A seeded roughness profile along the arc length: a sum of sines plus a few
   Gaussian bumps in height, the pitch that follows the bumps' slope, and small random roll and
   pitch sways (robot: about 1.5 cm and 1 deg; car: a third of that). Everything is a function of
   the distance driven, so a stop is exactly stationary.
   On a scene's ``ground_height`` (a ramp) the base also takes the ground's slope: pitch and roll
   from the height 0.25 m ahead and behind, left and right of it.
4. **Mount.** ``world_T_sensor = world_T_base @ base_T_sensor @ V(t)``; the base sits on the ground
   with ``R = Rz(yaw) Ry(pitch) Rx(roll)``; the sensor is ``mount_height`` above it (and
   ``mount_forward`` ahead), pitched forward (nose down) by ``mount_pitch_deg`` (positive = down,
   so the road is seen close; 15 deg and 1.7 m for the car by default). ``V(t)`` is the mount's
   vibration in the sensor frame (:class:`_Vibration`; none by default): high-frequency jitter of
   RMS ``vibration_m`` per axis and ``vibration_deg`` per rotation axis at cruise speed, scaled
   by the speed (a standing robot does not shake).

:meth:`Drive.imu` synthesises the MID-360's built-in IMU from the trajectory: body angular rate
(from ``log(R(t-h)^T R(t+h)) / 2h``) and specific force ``R^T (a - g)`` with gravity included
(``g = (0, 0, -9.80665)``), in the sensor frame (the IMU is taken at the sensor origin), plus white
noise and a random-walk bias per axis (:class:`ImuNoise`).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from scipy.interpolate import CubicSpline
from scipy.ndimage import gaussian_filter1d
from scipy.spatial.transform import Rotation

from superlidar.errors import InputError
from superlidar.odometry import GRAVITY

_DS = 0.05  # metres between grid points of the path and the velocity profile


@dataclass
class ImuNoise:
    """White noise (density per sqrt(Hz)) and bias of the built-in IMU, per axis.

    Defaults are of the order of the MID-360's ICM-40609 datasheet, a little worse (a robot
    vibrates): gyro 1e-4 rad/s/sqrt(Hz) (1.4e-3 rad/s per sample at 200 Hz), accelerometer
    1.5e-3 m/s^2/sqrt(Hz) (0.021 m/s^2 at 200 Hz); initial biases drawn with sigma 2e-3 rad/s and
    0.03 m/s^2; bias random walks 2e-5 rad/s^2/sqrt(Hz) and 3e-4 m/s^3/sqrt(Hz).
    """

    gyro_noise_density: float = 1.0e-4
    accel_noise_density: float = 1.5e-3
    gyro_bias_sigma: float = 2.0e-3
    accel_bias_sigma: float = 0.03
    gyro_random_walk: float = 2.0e-5
    accel_random_walk: float = 3.0e-4


@dataclass
class DriveConfig:
    """Everything that shapes a drive (defaults: the robot). See :func:`make_drive`."""

    kind: str = "robot"
    speed: float = 0.7
    accel: float = 0.5
    lateral_accel: float = 0.8
    corner_sigma: float = 0.8
    lateral_offset: float = 0.0
    n_stops: int = 2
    stop_seconds: float = 60.0
    start_still: float = 1.0
    mount_height: float = 0.45
    mount_forward: float = 0.0
    mount_pitch_deg: float = 0.0
    roughness: float = 1.0
    laps: int = 1
    vibration_m: float = 0.0          # RMS per axis at cruise speed (m)
    vibration_deg: float = 0.0        # RMS per rotation axis at cruise speed (deg)
    vibration_hz: tuple = (8.0, 30.0)  # band of the vibration's frequencies


def _rot_x(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([o, z, z], -1), np.stack([z, c, -s], -1), np.stack([z, s, c], -1)], -2)


def _rot_y(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, z, s], -1), np.stack([z, o, z], -1), np.stack([-s, z, c], -1)], -2)


def _rot_z(a):
    c, s = np.cos(a), np.sin(a)
    o, z = np.ones_like(a), np.zeros_like(a)
    return np.stack([np.stack([c, -s, z], -1), np.stack([s, c, z], -1), np.stack([z, z, o], -1)], -2)


class _Roughness:
    """Seeded height / pitch / roll profile of uneven ground as functions of arc length s."""

    def __init__(self, rng: np.random.Generator, length: float, scale: float):
        k = 4
        self.scale = scale
        self.wl = rng.uniform(0.4, 4.0, size=(3, k))          # wavelengths (m): z, pitch, roll
        self.ph = rng.uniform(0, 2 * np.pi, size=(3, k))
        amp = rng.uniform(0.5, 1.0, size=(3, k))
        self.amp = amp / np.sqrt((amp ** 2).sum(1, keepdims=True))  # unit RMS*sqrt2 per channel
        self.amp *= np.array([[0.012], [np.deg2rad(0.6)], [np.deg2rad(0.8)]])
        n_bumps = max(1, int(length / 15.0))
        self.bump_s = rng.uniform(0, max(length, 1.0), n_bumps)
        self.bump_h = rng.uniform(0.01, 0.035, n_bumps)
        self.bump_w = rng.uniform(0.15, 0.4, n_bumps)

    def _sines(self, s, ch):
        arg = 2 * np.pi * s[:, None] / self.wl[ch] + self.ph[ch]
        return (self.amp[ch] * np.sin(arg)).sum(1)

    def __call__(self, s):
        """(dz, pitch, roll) at arc lengths s (rad; pitch > 0 is nose down, as REP-103 about y)."""
        s = np.asarray(s, dtype=np.float64)
        d = (s[:, None] - self.bump_s) / self.bump_w
        g = np.exp(-0.5 * d ** 2)
        bump = (self.bump_h * g).sum(1)
        slope = (self.bump_h * g * (-d / self.bump_w)).sum(1)
        z = self._sines(s, 0) + bump
        pitch = -np.arctan(slope) * 0.5 + self._sines(s, 1)   # half the slope: the wheelbase
        roll = self._sines(s, 2)
        return self.scale * z, self.scale * pitch, self.scale * roll


class _Vibration:
    """Seeded mount jitter: per axis (x, y, z, roll, pitch, yaw) a sum of sines of random phase at
    frequencies in ``band`` Hz, scaled so that each axis' RMS over time is ``rms_m`` (translation)
    or ``rms_rad`` (rotation): ``sum a_k sin(...)`` has mean square ``sum a_k^2 / 2``."""

    def __init__(self, rng: np.random.Generator, rms_m: float, rms_rad: float, band=(8.0, 30.0),
                 k: int = 5):
        self.f = rng.uniform(band[0], band[1], size=(6, k))
        self.ph = rng.uniform(0, 2 * np.pi, size=(6, k))
        amp = rng.uniform(0.5, 1.0, size=(6, k))
        amp *= np.sqrt(2.0) / np.sqrt((amp ** 2).sum(1, keepdims=True))   # unit RMS per axis
        self.amp = amp * np.array([[rms_m]] * 3 + [[rms_rad]] * 3)

    def __call__(self, t) -> np.ndarray:
        """(N, 6): dx, dy, dz (m), droll, dpitch, dyaw (rad) at times t."""
        t = np.asarray(t, dtype=np.float64)
        arg = 2 * np.pi * self.f[None] * t[:, None, None] + self.ph[None]
        return (self.amp[None] * np.sin(arg)).sum(2)


@dataclass
class Drive:
    """A seeded drive: ``pose_at(t)`` (world_T_sensor), ``duration``, ``stops`` and ``imu()``."""

    config: DriveConfig
    seed: int
    s_grid: np.ndarray                        # (K,) arc length of the path grid
    xy_grid: np.ndarray                       # (K, 2) smoothed path
    yaw_grid: np.ndarray                      # (K,) unwrapped heading
    t_knots: np.ndarray                       # (J,) times of the velocity profile knots
    s_knots: np.ndarray                       # (J,) arc length at the knots
    v_knots: np.ndarray                       # (J,) speed at the knots
    a_knots: np.ndarray                       # (J,) constant acceleration until the next knot
    stops: list = field(default_factory=list)  # [(t0, t1)] stationary spans (after braking)
    ground: object = None                     # callable (x, y) -> z or None (flat z = 0)
    roughness: _Roughness | None = None
    scene_name: str = ""
    vibration: _Vibration | None = None

    def __post_init__(self):
        # C2 path: the heading and the centripetal acceleration are continuous
        self._spline = CubicSpline(self.s_grid, self.xy_grid, axis=0)

    @property
    def duration(self) -> float:
        return float(self.t_knots[-1])

    @property
    def length(self) -> float:
        return float(self.s_grid[-1])

    # ----------------------------------------------------------------- time -> arc length
    def s_at(self, t) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(s, v, a) at times t: exact for the piecewise-constant-acceleration profile."""
        t = np.clip(np.asarray(t, dtype=np.float64), 0.0, self.duration)
        j = np.clip(np.searchsorted(self.t_knots, t, side="right") - 1, 0, len(self.t_knots) - 2)
        tau = t - self.t_knots[j]
        a = self.a_knots[j]
        v0 = self.v_knots[j]
        s = self.s_knots[j] + v0 * tau + 0.5 * a * tau ** 2
        v = v0 + a * tau
        return np.minimum(s, self.length), np.maximum(v, 0.0), a

    def speed_at(self, t) -> np.ndarray:
        """Commanded speed along the path (m/s) at times t."""
        return self.s_at(t)[1]

    # ----------------------------------------------------------------- poses
    def base_pose_at(self, t) -> np.ndarray:
        """world_T_base (ground contact frame, x forward) at time(s) t: (4, 4) or (N, 4, 4)."""
        scalar = np.ndim(t) == 0
        s = self.s_at(np.atleast_1d(t))[0]
        xy, dxy = self._spline(s), self._spline(s, 1)
        x, y = xy[:, 0], xy[:, 1]
        yaw = np.arctan2(dxy[:, 1], dxy[:, 0])
        if self.roughness is not None:
            dz, pitch, roll = self.roughness(s)
        else:
            dz = pitch = roll = np.zeros_like(s)
        z = dz
        if self.ground is not None:
            z = z + np.asarray(self.ground(x, y), dtype=np.float64)
            e, c, sn = 0.25, np.cos(yaw), np.sin(yaw)   # the slope under the wheels
            h = lambda u, v: np.asarray(self.ground(x + u, y + v), dtype=np.float64)  # noqa: E731
            pitch = pitch - np.arctan((h(e * c, e * sn) - h(-e * c, -e * sn)) / (2 * e))
            roll = roll + np.arctan((h(-e * sn, e * c) - h(e * sn, -e * c)) / (2 * e))
        T = np.tile(np.eye(4), (len(s), 1, 1))
        T[:, :3, :3] = _rot_z(yaw) @ _rot_y(pitch) @ _rot_x(roll)
        T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = x, y, z
        return T[0] if scalar else T

    @property
    def base_T_sensor(self) -> np.ndarray:
        c = self.config
        T = np.eye(4)
        T[:3, :3] = _rot_y(np.deg2rad(c.mount_pitch_deg))
        T[:3, 3] = [c.mount_forward, 0.0, c.mount_height]
        return T

    def vibration_at(self, t) -> np.ndarray:
        """mount_T_sensor (N, 4, 4): the mount's jitter at times t (identity without vibration)."""
        t = np.atleast_1d(np.asarray(t, dtype=np.float64))
        V = np.tile(np.eye(4), (len(t), 1, 1))
        if self.vibration is None:
            return V
        scale = np.clip(self.s_at(t)[1] / self.config.speed, 0.0, 1.0)
        d = self.vibration(t) * scale[:, None]
        V[:, :3, :3] = _rot_z(d[:, 5]) @ _rot_y(d[:, 4]) @ _rot_x(d[:, 3])
        V[:, :3, 3] = d[:, :3]
        return V

    def pose_at(self, t) -> np.ndarray:
        """world_T_sensor (4x4 float64) at time t (seconds from the drive's start); vectorised."""
        if self.vibration is None:
            return self.base_pose_at(t) @ self.base_T_sensor
        T = self.base_pose_at(np.atleast_1d(t)) @ self.base_T_sensor @ self.vibration_at(t)
        return T[0] if np.ndim(t) == 0 else T

    def stop_poses(self) -> list[np.ndarray]:
        """The sensor pose at every stop."""
        return [self.pose_at(0.5 * (a + b)) for a, b in self.stops]

    # ----------------------------------------------------------------- IMU
    def imu_ideal(self, times: np.ndarray, h: float = 1e-3) -> tuple[np.ndarray, np.ndarray]:
        """Noise-free (angular velocity (N,3) rad/s, specific force (N,3) m/s^2), sensor frame.

        Angular velocity: ``vee(log(R(t-h)^T R(t+h))) / 2h``; specific force ``R(t)^T (a - g)``
        with ``a`` the second central difference of the sensor position.
        """
        times = np.asarray(times, dtype=np.float64)
        Tm, T0, Tp = self.pose_at(times - h), self.pose_at(times), self.pose_at(times + h)
        dR = np.einsum("nji,njk->nik", Tm[:, :3, :3], Tp[:, :3, :3])
        omega = Rotation.from_matrix(dR).as_rotvec() / (2 * h)
        acc = (Tp[:, :3, 3] - 2 * T0[:, :3, 3] + Tm[:, :3, 3]) / h ** 2
        # at the ends pose_at clamps time: the robot stands still there
        still = (times - h < 0) | (times + h > self.duration)
        acc[still] = 0.0
        omega[still] = 0.0
        f_world = acc + np.array([0.0, 0.0, GRAVITY])
        f_body = np.einsum("nji,nj->ni", T0[:, :3, :3], f_world)
        return omega, f_body

    def imu(self, rate: float = 200.0, seed: int = 0, noise: ImuNoise | None = ImuNoise(),
            t_offset: float = 0.0, t0: float = 0.0, t1: float | None = None) -> list:
        """Built-in IMU samples at ``rate`` Hz over [t0, t1) (default the whole drive).

        Returns :class:`superlidar.io.ImuSample` records (stamp = ``t_offset`` + drive time,
        angular velocity rad/s and specific force m/s^2 in the sensor frame, no orientation).
        ``noise=None`` gives the ideal IMU.
        """
        from superlidar.io import ImuSample

        t1 = self.duration if t1 is None else t1
        times = t0 + np.arange(int(np.floor((t1 - t0) * rate + 1e-9))) / rate
        omega, acc = self.imu_ideal(times)
        if noise is not None and len(times):
            rng = np.random.default_rng([int(seed), 0x1A1])
            dt = 1.0 / rate
            n = len(times)
            bg = rng.normal(0, noise.gyro_bias_sigma, 3) + np.cumsum(
                rng.normal(0, noise.gyro_random_walk * np.sqrt(dt), (n, 3)), 0)
            ba = rng.normal(0, noise.accel_bias_sigma, 3) + np.cumsum(
                rng.normal(0, noise.accel_random_walk * np.sqrt(dt), (n, 3)), 0)
            omega = omega + bg + rng.normal(0, noise.gyro_noise_density * np.sqrt(rate), (n, 3))
            acc = acc + ba + rng.normal(0, noise.accel_noise_density * np.sqrt(rate), (n, 3))
        return [ImuSample(float(t + t_offset), omega[i].copy(), acc[i].copy(), None)
                for i, t in enumerate(times)]


# ---------------------------------------------------------------------------- construction
ROBOT = DriveConfig()
CAR = DriveConfig(kind="car", speed=6.0, accel=1.5, lateral_accel=2.0, corner_sigma=3.0,
                  n_stops=1, stop_seconds=60.0, mount_height=1.7, mount_forward=1.2,
                  mount_pitch_deg=15.0, roughness=0.35)


def _smooth_path(waypoints: np.ndarray, sigma: float, lateral_offset: float, laps: int):
    wp = np.asarray(waypoints, dtype=np.float64).reshape(-1, 2)
    keep = np.r_[True, np.linalg.norm(np.diff(wp, axis=0), axis=1) > 1e-6]
    wp = wp[keep]
    if len(wp) < 2:
        raise InputError("a drive needs a drive_path with at least two distinct waypoints")
    closed = len(wp) > 2 and np.linalg.norm(wp[0] - wp[-1]) < 0.5
    if laps > 1:
        if not closed:
            raise InputError("several laps need a closed drive_path (last waypoint = first)")
        wp = np.concatenate([wp] + [wp[1:]] * (laps - 1))
    seg = np.linalg.norm(np.diff(wp, axis=0), axis=1)
    s_wp = np.r_[0.0, np.cumsum(seg)]
    n = max(int(np.ceil(s_wp[-1] / _DS)) + 1, 3)
    s = np.linspace(0.0, s_wp[-1], n)
    xy = np.stack([np.interp(s, s_wp, wp[:, 0]), np.interp(s, s_wp, wp[:, 1])], -1)
    if sigma > 0:
        sig = sigma / (s[1] - s[0])
        xy = gaussian_filter1d(xy, sig, axis=0, mode="wrap" if closed and laps == 1 else "nearest")
        if not closed:  # pin the ends to the first/last waypoints, blending the pull over ~3 sigma
            w = np.clip(np.minimum(s, s[-1] - s) / (3 * sigma), 0, 1)[:, None]
            lin = np.stack([np.interp(s, s_wp, wp[:, 0]), np.interp(s, s_wp, wp[:, 1])], -1)
            xy = w * xy + (1 - w) * lin
            xy = gaussian_filter1d(xy, max(sig / 3, 1.0), axis=0, mode="nearest")
    d = np.gradient(xy, axis=0)
    yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    if lateral_offset:
        normal = np.stack([-np.sin(yaw), np.cos(yaw)], -1)   # left of the heading
        xy = xy + lateral_offset * normal
    # re-measure arc length on the final curve and resample uniformly
    arc = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(xy, axis=0), axis=1))]
    m = max(int(np.ceil(arc[-1] / _DS)) + 1, 3)
    s_new = np.linspace(0.0, arc[-1], m)
    xy = np.stack([np.interp(s_new, arc, xy[:, 0]), np.interp(s_new, arc, xy[:, 1])], -1)
    d = np.gradient(xy, s_new, axis=0)
    yaw = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    yaw = gaussian_filter1d(yaw, 1.0, mode="nearest")
    return s_new, xy, yaw


def _velocity_profile(s: np.ndarray, yaw: np.ndarray, cfg: DriveConfig, stop_idx: list[int]):
    """Speed at every grid point: cruise, capped by curvature, accel/brake limited, 0 at stops."""
    kappa = np.abs(np.gradient(yaw, s))
    kappa = gaussian_filter1d(kappa, 3.0, mode="nearest")
    v_lim = np.minimum(cfg.speed, np.sqrt(cfg.lateral_accel / np.maximum(kappa, 1e-9)))
    v_lim[0] = v_lim[-1] = 0.0
    v_lim[stop_idx] = 0.0
    ds = np.diff(s)
    v = v_lim.copy()
    for i in range(1, len(v)):                 # forward pass: acceleration limit
        v[i] = min(v[i], np.sqrt(v[i - 1] ** 2 + 2 * cfg.accel * ds[i - 1]))
    for i in range(len(v) - 2, -1, -1):        # backward pass: braking limit
        v[i] = min(v[i], np.sqrt(v[i + 1] ** 2 + 2 * cfg.accel * ds[i]))
    return v


def build_drive(waypoints, cfg: DriveConfig, seed: int = 0, ground=None, scene_name: str = "",
                stop_fractions=None) -> Drive:
    """A :class:`Drive` along ``waypoints`` ((K, 2) x, y) with ``cfg``; see the module doc.

    Stops sit at arc-length fractions ``stop_fractions`` (default: ``cfg.n_stops`` evenly spaced,
    jittered by the seed) of the path.
    """
    if cfg.speed <= 0 or cfg.accel <= 0 or cfg.lateral_accel <= 0:
        raise InputError(f"speed and accelerations must be positive (speed {cfg.speed} m/s)")
    if cfg.stop_seconds < 0 or cfg.n_stops < 0:
        raise InputError("stop_seconds and n_stops must be >= 0")
    if cfg.vibration_m < 0 or cfg.vibration_deg < 0:
        raise InputError("vibration amplitudes must be >= 0")
    rng = np.random.default_rng([int(seed), 0xD21E])
    s, xy, yaw = _smooth_path(waypoints, cfg.corner_sigma, cfg.lateral_offset, cfg.laps)
    L = s[-1]
    if stop_fractions is None:
        n = cfg.n_stops
        stop_fractions = (np.arange(n) + 0.5) / max(n, 1) + rng.uniform(-0.15, 0.15, n) / max(n, 1)
    stop_fractions = np.clip(np.sort(np.asarray(stop_fractions, dtype=np.float64)), 0.02, 0.98)
    stop_idx = sorted({int(round(f * (len(s) - 1))) for f in stop_fractions})
    v = _velocity_profile(s, yaw, cfg, stop_idx)
    # knots: every grid point; constant acceleration between them (exact kinematics)
    ds = np.diff(s)
    vsum = v[:-1] + v[1:]
    dt = np.where(vsum > 0, 2 * ds / np.maximum(vsum, 1e-12), 0.0)
    if np.any((vsum <= 0) & (ds > 0)):
        # two zero-speed grid points in a row (a stop next to the end): creep through them
        dt = np.where((vsum <= 0) & (ds > 0), np.sqrt(2 * ds / cfg.accel) * 2, dt)
    acc = np.where(dt > 0, (v[1:] - v[:-1]) / np.maximum(dt, 1e-12), 0.0)
    t_list, s_list, v_list, a_list, stops = [0.0], [0.0], [0.0], [0.0], []
    t = cfg.start_still
    stop_set = set(stop_idx)
    for i in range(len(s) - 1):
        t_list.append(t)
        s_list.append(s[i])
        v_list.append(v[i])
        if i in stop_set and cfg.stop_seconds > 0:
            a_list.append(0.0)
            stops.append((t, t + cfg.stop_seconds))
            t += cfg.stop_seconds
            t_list.append(t)
            s_list.append(s[i])
            v_list.append(0.0)
        a_list.append(acc[i])
        t += dt[i]
    t_list.append(t)
    s_list.append(s[-1])
    v_list.append(0.0)
    a_list.append(0.0)
    t_knots = np.asarray(t_list)
    # the standing start
    a_arr = np.asarray(a_list)
    a_arr[0] = 0.0
    rough = _Roughness(rng, L, cfg.roughness) if cfg.roughness > 0 else None
    vib = None
    if cfg.vibration_m > 0 or cfg.vibration_deg > 0:      # its own stream: the rest stays as it was
        vib = _Vibration(np.random.default_rng([int(seed), 0x71B]), cfg.vibration_m,
                         np.deg2rad(cfg.vibration_deg), cfg.vibration_hz)
    return Drive(cfg, int(seed), s, xy, yaw, t_knots, np.asarray(s_list), np.asarray(v_list),
                 a_arr, stops, ground, rough, scene_name, vib)


def make_drive(scene, kind: str = "robot", speed: float | None = None, seed: int = 0,
               stop_seconds: float | None = None, n_stops: int | None = None,
               mount_height: float | None = None, mount_pitch_deg: float | None = None,
               lateral_offset: float | None = None, laps: int = 1, waypoints=None,
               **overrides) -> Drive:
    """A seeded drive through ``scene`` along its ``drive_path`` (or ``waypoints``).

    ``kind="robot"``: a wheeled ground robot (default 0.7 m/s, sensor 0.45 m up, level; uneven
    ground). ``kind="car"``: lane following on a street (default 6 m/s, sensor 1.7 m up and 1.2 m
    ahead of the base, pitched 15 deg forward so the road is seen from about 4 m on). Other
    :class:`DriveConfig` fields may be given as keyword arguments.
    """
    if kind not in ("robot", "car"):
        raise InputError(f"unknown drive kind '{kind}'; choose robot or car")
    base = ROBOT if kind == "robot" else CAR
    cfg = DriveConfig(**{**base.__dict__})
    for name, value in dict(speed=speed, stop_seconds=stop_seconds, n_stops=n_stops,
                            mount_height=mount_height, mount_pitch_deg=mount_pitch_deg,
                            lateral_offset=lateral_offset, laps=laps, **overrides).items():
        if value is not None:
            if not hasattr(cfg, name):
                raise TypeError(f"unknown drive option {name}")
            setattr(cfg, name, value)
    wp = scene.drive_path if waypoints is None else waypoints
    ground = getattr(scene, "ground_height", None)
    return build_drive(wp, cfg, seed=seed, ground=ground if callable(ground) else None,
                       scene_name=getattr(scene, "name", ""))
