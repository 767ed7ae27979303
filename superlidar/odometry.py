"""LiDAR odometry with KISS-ICP, and TUM trajectory files.

:class:`Odometry` feeds sweeps one at a time to ``kiss_icp.KissICP`` and returns the sensor pose
``world_T_sensor`` (4x4 float64, REP-103 frames) of each sweep, with the first sweep's frame as
the world. Per-point times are handed to KISS-ICP normalised to [0, 1] over the sweep, so its
constant-velocity deskewing can undo the motion inside a sweep; sweeps without per-point time
(all points at one instant) are registered without deskewing.

**When a pose holds.** KISS-ICP deskews a sweep to its *last* point, so the pose it returns is the
sensor's at the end of the sweep, not at the sweep's stamp (its first point): :func:`pose_stamps`
gives each pose's time. Measured on the simulator's drives (ATE of the per-sweep odometry against
the ground truth read at ``stamp + dt``): least at ``dt = 0.1 s``, one sweep (0.032 against
0.077 m at ``dt = 0`` in the garden at 0.73 m/s, 0.035 against 0.147 m at 1.52 m/s);
``tests/test_accumulate_odometry.py`` checks it on a sweep cast along a known motion.

TUM files hold one pose per line: ``stamp tx ty tz qx qy qz qw`` (what ``evo`` reads).
"""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterable

import numpy as np
from scipy.spatial.transform import Rotation

from superlidar.errors import InputError
from superlidar.scan import Scan


class Odometry:
    """Incremental KISS-ICP odometry: ``register(scan)`` returns that sweep's world_T_sensor."""

    def __init__(self, voxel_size: float | None = None, max_range: float = 70.0,
                 min_range: float = 0.3, deskew: bool = True):
        from kiss_icp.config import KISSConfig
        from kiss_icp.config.config import DataConfig, MappingConfig
        from kiss_icp.kiss_icp import KissICP

        self.voxel_size = voxel_size if voxel_size is not None else max_range / 100.0
        self.deskew = deskew
        config = KISSConfig(data=DataConfig(max_range=max_range, min_range=min_range, deskew=deskew),
                            mapping=MappingConfig(voxel_size=self.voxel_size))
        self._icp = KissICP(config=config)

    @staticmethod
    def normalised_times(scan: Scan) -> np.ndarray:
        """Per-point time as a fraction of the sweep, in [0, 1]; empty when the sweep has no
        per-point time (KISS-ICP then skips deskewing: its own normalisation would divide by 0)."""
        t = scan.time
        if len(t) == 0 or np.ptp(t) <= 0:
            return np.zeros(0)
        return (t - t.min()) / np.ptp(t)

    def register(self, scan: Scan) -> np.ndarray:
        if len(scan) == 0:
            raise InputError(f"empty sweep at stamp {scan.stamp:.3f} s: nothing to register")
        times = self.normalised_times(scan)
        self._icp.register_frame(scan.xyz.astype(np.float64), times)
        return np.array(self._icp.last_pose, dtype=np.float64)


class GyroAttitude:
    """The sensor's attitude from its gyro: ``at(t)`` is the rotation from the sensor frame at
    time ``t`` to the frame at the first IMU sample, the angular velocity integrated sample by
    sample (trapezoid on the rotation vector between samples, the last rate held beyond them).

    Over one fused window (0.4-0.5 s) this holds to the gyro's bias times the window: 0.05 deg
    for the simulator's 2e-3 rad/s bias, where KISS-ICP's relative rotation over the same window
    errs by 0.1-0.5 deg on the simulator's robot drives, which rock in roll and pitch
    (EVALUATION.md, "IMU-deskewed fusion"). The gyro's axes must be the LiDAR's (they are on the MID-360, whose
    IMU and LiDAR frames differ by a translation only, which a rotation rate does not see).

    ``f`` holds the accelerometer's specific force in m/s^2 (the sensor frame; what
    :func:`steady_positions` takes the vertical motion from), or None where the samples carry
    none. Units are told apart by the readings' median magnitude, gravity's: ``livox_ros_driver2``
    publishes g (median about 1), most drivers m/s^2 (about 9.8); anything else is treated as
    no accelerometer.
    """

    def __init__(self, imu: Iterable):
        samples = sorted(imu, key=lambda s: s.stamp)
        if len(samples) < 2:
            raise InputError(f"IMU-deskewed fusion needs IMU samples: found {len(samples)}")
        self.t = np.array([s.stamp for s in samples], dtype=np.float64)
        self.w = np.array([s.angular_velocity for s in samples], dtype=np.float64)
        if not np.all(np.diff(self.t) > 0):
            raise InputError("IMU samples with repeated stamps: cannot integrate the gyro")
        steps = Rotation.from_rotvec(0.5 * (self.w[1:] + self.w[:-1]) * np.diff(self.t)[:, None])
        rot = [Rotation.identity()]
        for r in steps:
            rot.append(rot[-1] * r)
        self._R = Rotation.concatenate(rot)
        self.f = _specific_force(np.array([s.linear_acceleration for s in samples], np.float64))

    def covers(self, t0: float, t1: float, slack: float = 0.02) -> bool:
        """Whether the samples span [t0, t1] (within ``slack`` s at either end)."""
        return self.t[0] - slack <= t0 and t1 <= self.t[-1] + slack

    def _index(self, times: np.ndarray) -> np.ndarray:
        return np.clip(np.searchsorted(self.t, times, side="right") - 1, 0, len(self.t) - 1)

    def at(self, times) -> Rotation:
        """Rotations (one per time) from the sensor frame at each time to the first sample's."""
        times = np.atleast_1d(np.asarray(times, dtype=np.float64))
        i = self._index(times)
        return self._R[i] * Rotation.from_rotvec(self.w[i] * (times - self.t[i])[:, None])

    def rotate_to(self, xyz: np.ndarray, times: np.ndarray, t_ref: float) -> np.ndarray:
        """Points seen in the sensor frame at their own ``times``, rotated into its frame at
        ``t_ref``: ``at(t_ref)^-1 at(t) p`` for every point, computed as one matrix per IMU
        interval and the rotation since that interval's sample to second order (Rodrigues'
        series; below 1e-7 rad for 5 ms at 1 rad/s): a 5-sweep window of 41,272 points fuses in
        5.5 ms this way against 32.8 ms with a rotation object per point (ad hoc, 2026-12-24)."""
        xyz = np.asarray(xyz, dtype=np.float64)
        times = np.asarray(times, dtype=np.float64)
        i = self._index(times)
        wdt = self.w[i] * (times - self.t[i])[:, None]
        c1 = np.cross(wdt, xyz)
        local = xyz + c1 + 0.5 * np.cross(wdt, c1)
        used, inv = np.unique(i, return_inverse=True)
        M = (self.at(t_ref).inv() * self._R[used]).as_matrix()      # one per interval
        return np.einsum("nij,nj->ni", M[inv], local)


def _specific_force(acc: np.ndarray) -> np.ndarray | None:
    """The accelerometer's readings in m/s^2, or None (see :class:`GyroAttitude`)."""
    g = float(np.median(np.linalg.norm(acc, axis=1))) if len(acc) else 0.0
    if 0.5 < g < 2.0:
        return acc * GRAVITY
    if 5.0 < g < 20.0:
        return acc
    return None


GRAVITY = 9.80665
"""Standard gravity (m/s^2): what an accelerometer at rest reads, and the unit of ``livox_ros_driver2``."""

STEADY_HISTORY = 12
"""Poses (1.1 s at 10 Hz) that :func:`steady_positions` fits one velocity to. On the densifier
set's moving drives the 5-sweep window's translation error falls from 6.2 / 2.9 / 3.0 cm
(KISS-ICP's own positions; test / val / train means) to 2.0 / 1.5 / 1.9 cm, the best of 8, 12
and 15 poses on every split (``evaluation/window_error.py``; EVALUATION.md, "Steady
translation")."""


VERTICAL_HISTORY = 15
"""Poses (1.4 s at 10 Hz) over which :func:`steady_positions` fits the accelerometer's vertical
motion to KISS-ICP's. With it the 5-sweep window's translation error falls from 2.0 / 1.5 / 1.9 cm
(the steady refit alone; test / val / train means) to 1.3 / 1.1 / 1.9 cm, its maximum from 5.5 /
2.8 / 6.1 to 3.7 / 2.7 / 3.9 (``evaluation/window_error.py``; EVALUATION.md, "The vertical from
the accelerometer")."""


def steady_positions(world_T_sensor, t_pose: np.ndarray, gyro, history: int = STEADY_HISTORY,
                     vertical_history: int = VERTICAL_HISTORY) -> np.ndarray:
    """The poses with the positions of the last ``history`` of them refit on one assumption:
    over those ~1 s the sensor moves at one constant velocity *in its own frame* (a vehicle or
    robot driving on, turning as the gyro says), so ``p(t) = p_ref + (int_{t_ref}^t R(s) ds) v``
    with ``R`` the gyro's attitude carried into the world frame by the newest pose's rotation;
    ``p_ref`` and ``v`` (6 unknowns) by least squares on KISS-ICP's positions at ``t_pose``
    (:func:`pose_stamps`). KISS-ICP registers each sweep alone, and its step from one sweep to
    the next errs by up to half the step (a 0.7 m voxel map, a few centimetres); the fit averages
    that over ``history`` steps. Rotations are kept (the gyro's in :func:`superlidar.accumulate
    .fuse_deskewed`).

    One velocity cannot follow a bump in the ground (3 cm up in 0.4 s), so where the gyro's samples
    carry the accelerometer (``gyro.f``) and ``vertical_history`` >= 3, the component along gravity
    is then replaced by :func:`_accelerometer_vertical`'s. Returns an (N, 4, 4) array; fewer than
    3 poses come back as they are."""
    kiss = np.array(world_T_sensor, dtype=np.float64).reshape(-1, 4, 4)
    poses = kiss.copy()
    t_pose = np.asarray(t_pose, dtype=np.float64)
    n = min(int(history), len(poses))
    if n < 3:
        return poses
    t = t_pose[-n:]
    # the attitude on a grid of at most 5 ms, its integral from t[-1] by the trapezoid rule
    grid = np.linspace(t[0], t[-1], int(np.ceil((t[-1] - t[0]) / 0.005)) + 1)
    world_R = Rotation.from_matrix(poses[-1, :3, :3]) * gyro.at(t[-1]).inv()
    R = (world_R * gyro.at(grid)).as_matrix().reshape(-1, 9)
    integral = np.concatenate([np.zeros((1, 9)),
                               np.cumsum(0.5 * (R[1:] + R[:-1]) * np.diff(grid)[:, None], 0)])
    integral -= integral[-1]
    A_int = np.stack([np.interp(t, grid, integral[:, j]) for j in range(9)], 1).reshape(n, 3, 3)
    A = np.concatenate([np.broadcast_to(np.eye(3), (n, 3, 3)), A_int], 2).reshape(3 * n, 6)
    x, *_ = np.linalg.lstsq(A, poses[-n:, :3, 3].reshape(-1), rcond=None)
    poses[-n:, :3, 3] = (A @ x).reshape(n, 3)
    m = min(int(vertical_history), len(poses))
    if gyro.f is not None and m >= 3:
        t = t_pose[-m:]
        ends = (world_R * gyro.at(t[[0, -1]])).apply(x[3:])      # the fit's velocity at both ends
        up, z = _accelerometer_vertical(kiss[-m:, :3, 3], t, world_R, gyro,
                                        (ends[1] - ends[0]) / (t[-1] - t[0]))
        p = poses[-m:, :3, 3]
        poses[-m:, :3, 3] = p + np.outer(z - p @ up, up)
    return poses


GRAVITY_WINDOW = 10.0
"""Seconds of IMU readings before the newest pose over which :func:`steady_positions` measures
how much the accelerometer reads for gravity. A MID-360's accelerometer is not calibrated (an
offset of tens of mg is within its chip's tolerance): taking the nominal 9.80665 m/s^2 instead,
0.1 m/s^2 of bias along gravity turns the window's error from 1.6 to 2.5 cm (test split, worse
than no accelerometer), 0.3 m/s^2 to 6.2 cm (EVALUATION.md, "The vertical from the
accelerometer")."""


def _accelerometer_vertical(positions: np.ndarray, t: np.ndarray, world_R: Rotation, gyro,
                            mean_accel: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``(up, z)``: the world's up axis and the height along it at times ``t``, from the
    accelerometer. The specific force ``f`` is carried into the world by the gyro's attitude
    (``world_R`` maps the gyro's frame to the world); its mean over the poses' window less
    their mean acceleration ``mean_accel`` (the steady fit's, which holds a turn's centripetal
    part) is gravity, whose direction is up. What the accelerometer reads for gravity, bias and
    scale error included, is the magnitude of its mean over the last :data:`GRAVITY_WINDOW`
    seconds (a ground vehicle's mean acceleration over 10 s changes it only at second order
    horizontally, and little vertically). Along up, ``f`` less that reading is the vertical
    acceleration (a bump's), integrated twice (trapezoid, sample by sample); the start height
    and vertical speed, which the accelerometer cannot give, are fit to ``positions``
    (KISS-ICP's) by least squares."""
    sel = (gyro.t >= t[0] - 0.01) & (gyro.t <= t[-1] + 0.01)
    if sel.sum() < 3:
        raise InputError(f"the IMU has {int(sel.sum())} samples over the poses' "
                         f"{t[-1] - t[0]:.2f} s: cannot integrate the accelerometer")
    ts = gyro.t[sel]
    f_world = (world_R * gyro.at(ts)).apply(gyro.f[sel])
    gravity = f_world.mean(0) - mean_accel
    up = gravity / np.linalg.norm(gravity)
    past = np.flatnonzero((gyro.t >= t[-1] - GRAVITY_WINDOW) & (gyro.t <= t[-1] + 0.01))
    past = past[::max(1, len(past) // 500)]                  # at most ~500 readings (10 s at 50 Hz)
    reading = np.linalg.norm((world_R * gyro.at(gyro.t[past])).apply(gyro.f[past]).mean(0))
    a = f_world @ up - reading
    v = np.concatenate([[0.0], np.cumsum(0.5 * (a[1:] + a[:-1]) * np.diff(ts))])
    h = np.concatenate([[0.0], np.cumsum(0.5 * (v[1:] + v[:-1]) * np.diff(ts))])
    # beyond the last sample (the newest pose is up to one IMU period later): at the last speed
    h_t = np.interp(t, ts, h) + np.clip(t - ts[-1], 0.0, None) * v[-1] \
        + np.clip(t - ts[0], None, 0.0) * v[0]
    A = np.stack([np.ones_like(t), t - t[-1]], 1)
    x, *_ = np.linalg.lstsq(A, positions @ up - h_t, rcond=None)
    return up, A @ x + h_t


def pose_stamps(scans: Iterable[Scan]) -> np.ndarray:
    """The time at which each pose of :class:`Odometry` holds: the sweep's last point (KISS-ICP
    deskews to it), or the stamp of a sweep without per-point times (registered as it is)."""
    return np.array([float(s.time.max()) if len(s) and np.ptp(s.time) > 0 else float(s.stamp)
                     for s in scans])


def run_odometry(scans: Iterable[Scan], progress: bool = False, **kwargs) -> list[np.ndarray]:
    """world_T_sensor of every sweep in ``scans`` (first sweep = world frame)."""
    odo = Odometry(**kwargs)
    scans = list(scans) if not isinstance(scans, list) else scans
    if progress:
        from tqdm import tqdm

        scans = tqdm(scans, desc="odometry", unit="sweep")
    return [odo.register(s) for s in scans]


def pose_to_tum(T: np.ndarray) -> np.ndarray:
    """(tx, ty, tz, qx, qy, qz, qw) of a 4x4 pose."""
    T = np.asarray(T, dtype=np.float64)
    return np.r_[T[:3, 3], Rotation.from_matrix(T[:3, :3]).as_quat()]


def tum_to_pose(row: np.ndarray) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3] = Rotation.from_quat(row[3:7]).as_matrix()
    T[:3, 3] = row[:3]
    return T


def write_tum(path: str | os.PathLike, stamps, poses) -> None:
    """Write a TUM trajectory (atomically)."""
    from superlidar.io.atomic import write_text

    lines = [f"{float(s):.9f} " + " ".join(f"{v:.9f}" for v in pose_to_tum(T))
             for s, T in zip(stamps, poses)]
    write_text(path, "\n".join(lines) + ("\n" if lines else ""))


def read_tum(path: str | os.PathLike) -> tuple[np.ndarray, np.ndarray]:
    """(stamps (N,), poses (N, 4, 4)) from a TUM file; bad files raise InputError."""
    path = Path(path)
    if not path.is_file():
        raise InputError(f"trajectory file not found: {path}")
    try:
        text = path.read_bytes().decode("utf-8")
    except UnicodeDecodeError:
        raise InputError(f"{path}: binary data, not a TUM trajectory text file "
                         "(stamp tx ty tz qx qy qz qw per line)") from None
    rows = []
    for n, line in enumerate(text.splitlines(), 1):
        line = line.strip()
        if not line or line.startswith("#"):
            continue
        parts = line.replace(",", " ").split()
        try:
            values = [float(p) for p in parts]
        except ValueError:
            raise InputError(f"{path}:{n}: not a TUM line (stamp tx ty tz qx qy qz qw)") from None
        if len(values) != 8 or not np.all(np.isfinite(values)):
            raise InputError(f"{path}:{n}: a TUM line has 8 finite numbers, found {len(values)}")
        rows.append(values)
    if not rows:
        raise InputError(f"{path}: no poses in trajectory file")
    data = np.asarray(rows)
    return data[:, 0], np.stack([tum_to_pose(r[1:]) for r in data])


def interpolate_poses(stamps: np.ndarray, poses: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Poses at times ``t`` by linear translation and spherical rotation interpolation."""
    from scipy.spatial.transform import Slerp

    t = np.clip(np.atleast_1d(np.asarray(t, dtype=np.float64)), stamps[0], stamps[-1])
    slerp = Slerp(stamps, Rotation.from_matrix(poses[:, :3, :3]))
    out = np.tile(np.eye(4), (len(t), 1, 1))
    out[:, :3, :3] = slerp(t).as_matrix()
    for k in range(3):
        out[:, k, 3] = np.interp(t, stamps, poses[:, k, 3])
    return out
