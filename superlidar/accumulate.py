"""Putting several sweeps together (paper Sec. III-B, Eq. 3-4).

* :func:`accumulate_static` is Eq. 3: a sensor that stands still merges its sweeps as they are.
* :func:`fuse_with_poses` is Eq. 4: a moving sensor moves every sweep ``R_i`` by its odometry pose
  ``T_i`` into the frame of the newest sweep before merging.
* :func:`fuse_deskewed` is Eq. 4 point by point: each point moved by the pose at its own time, the
  rotation from the built-in IMU's gyro, the translation from the odometry.
* :func:`remove_dynamic_points` drops the ghosts that moving objects leave in the older sweeps.
"""

from __future__ import annotations

from typing import Sequence

import numpy as np

from superlidar.scan import Scan


def accumulate_static(scans: Sequence[Scan]) -> Scan:
    """Eq. 3: merge the sweeps of a static sensor (all already in one sensor frame)."""
    return Scan.concatenate(list(scans))


def relative_poses(world_T_sensor: Sequence[np.ndarray], reference: int = -1) -> list[np.ndarray]:
    """``ref_T_i = inv(world_T_ref) @ world_T_i`` for every pose."""
    ref_inv = np.linalg.inv(np.asarray(world_T_sensor[reference], dtype=np.float64))
    return [ref_inv @ np.asarray(T, dtype=np.float64) for T in world_T_sensor]


def fuse_with_poses(scans: Sequence[Scan], world_T_sensor: Sequence[np.ndarray],
                    remove_dynamic: bool = True) -> Scan:
    """Eq. 4: every sweep moved by its pose into the newest sweep's frame, then merged.

    ``world_T_sensor[i]`` is the pose of ``scans[i]`` (e.g. from :mod:`superlidar.odometry`). The
    result's stamp is the newest sweep's; ``extra["sweep"]`` tells which sweep each point came from.
    """
    if len(scans) != len(world_T_sensor):
        raise ValueError(f"{len(scans)} sweeps but {len(world_T_sensor)} poses")
    moved = [s.transformed(T) for s, T in zip(scans, relative_poses(world_T_sensor))]
    return _merge(moved, remove_dynamic)


def _merge(moved: Sequence[Scan], remove_dynamic: bool) -> Scan:
    """Sweeps already in one frame merged (the newest last), ghosts of moving things removed."""
    fused = Scan.concatenate(moved)
    fused.extra["sweep"] = np.concatenate([np.full(len(s), i, np.int32) for i, s in enumerate(moved)])
    if remove_dynamic and len(moved) > 1:
        keep = remove_dynamic_points(moved[:-1], moved[-1])
        keep = np.concatenate([keep, np.ones(len(moved[-1]), bool)])
        fused = Scan(fused.xyz[keep], fused.intensity[keep], fused.time[keep], fused.stamp,
                     fused.dropped, {"sweep": fused.extra["sweep"][keep],
                                     "dynamic_removed": int((~keep).sum())})
    return fused


def fuse_deskewed(scans: Sequence[Scan], world_T_sensor: Sequence[np.ndarray], gyro,
                  remove_dynamic: bool = True) -> Scan:
    """Eq. 4 with one pose per point: every point moved into the sensor frame at
    :func:`fused_stamp` of the newest sweep, by the rotation the gyro integrated between the
    point's time and that instant (``gyro``: :class:`superlidar.odometry.GyroAttitude`) and the
    odometry's translation at the point's time (linear between the sweeps' poses, which hold at
    their sweeps' ends: :func:`superlidar.odometry.pose_stamps`; extrapolated beyond them).

    :func:`fuse_with_poses` moves a whole sweep by one pose, so a sensor that pitches and rolls
    within the window (a robot on rough ground) blurs every sweep by what it turned in 0.1 s, and
    the odometry's rotation errs by tenths of a degree; the gyro sees both. Needs 2 or more sweeps
    with per-point times and IMU samples that cover them; InputError otherwise.
    """
    from scipy.spatial.transform import Rotation

    from superlidar.errors import InputError
    from superlidar.odometry import pose_stamps

    if len(scans) != len(world_T_sensor):
        raise ValueError(f"{len(scans)} sweeps but {len(world_T_sensor)} poses")
    if len(scans) < 2:
        raise InputError("IMU-deskewed fusion needs 2 or more sweeps (the translation is "
                         "interpolated between their poses)")
    t_pose = pose_stamps(scans)
    if not np.all(np.diff(t_pose) > 0):
        raise InputError("IMU-deskewed fusion needs sweeps with per-point times, in time order")
    t_ref = fused_stamp(scans[-1])
    t_first = min(float(s.time.min()) for s in scans if len(s))
    if not gyro.covers(t_first, max(t_ref, t_pose[-1])):
        raise InputError(f"the IMU samples ({gyro.t[0]:.3f}-{gyro.t[-1]:.3f} s) do not cover the "
                         f"sweeps ({t_first:.3f}-{t_pose[-1]:.3f} s)")
    P = np.array([np.asarray(T, dtype=np.float64)[:3, 3] for T in world_T_sensor])

    def position(t):
        k = np.clip(np.searchsorted(t_pose, t) - 1, 0, len(t_pose) - 2)
        a = ((t - t_pose[k]) / (t_pose[k + 1] - t_pose[k]))[:, None]
        return P[k] + a * (P[k + 1] - P[k])

    # the world attitude at t_ref: the newest pose's, carried by the gyro from its time to t_ref
    g_ref = gyro.at(t_ref)
    world_R_ref = Rotation.from_matrix(np.asarray(world_T_sensor[-1], dtype=np.float64)[:3, :3]) \
        * gyro.at(t_pose[-1]).inv() * g_ref
    p_ref = position(np.array([t_ref]))[0]
    moved = []
    for s in scans:
        xyz = gyro.rotate_to(s.xyz, s.time, t_ref) + world_R_ref.inv().apply(position(s.time) - p_ref)
        moved.append(Scan(xyz, s.intensity, s.time, s.stamp, s.dropped))
    return _merge(moved, remove_dynamic)


def fused_stamp(newest: Scan) -> float:
    """The instant a fused cloud (and its panorama) shows: the middle of its newest sweep.

    :func:`fuse_with_poses` moves whole raw sweeps, whose points were measured along the sweep's
    0.1 s, by one pose each, so the cloud straddles the newest sweep's time span; its middle is
    the sensor pose closest to every point on average (the dataset builder's moving ground truth
    is rendered there too: ``superlidar.sim.dataset.GT_TIME_OFFSET``). A sweep without per-point
    times shows its stamp."""
    t = newest.time
    return float(0.5 * (t.min() + t.max())) if len(t) and np.ptp(t) > 0 else float(newest.stamp)


def fused_pose(scans: Sequence[Scan], world_T_sensor: Sequence[np.ndarray]) -> np.ndarray:
    """The odometry pose at :func:`fused_stamp` of ``scans[-1]``, interpolated between the poses
    of the last two sweeps, which hold at their sweeps' ends (:func:`superlidar.odometry.pose_stamps`);
    the newest pose itself when there is no earlier sweep (or no time between the two)."""
    from superlidar.odometry import interpolate_poses, pose_stamps

    T = np.asarray(world_T_sensor[-1], dtype=np.float64)
    if len(scans) < 2:
        return T
    t_ends = pose_stamps(scans[-2:])
    if not t_ends[1] > t_ends[0]:
        return T
    two = np.array([world_T_sensor[-2], world_T_sensor[-1]], dtype=np.float64)
    return interpolate_poses(t_ends, two, np.array([fused_stamp(scans[-1])]))[0]


def remove_dynamic_points(older: Sequence[Scan], newest: Scan, bin_deg: float = 1.0,
                          margin_m: float = 0.3, margin_rel: float = 0.05) -> np.ndarray:
    """Keep-mask over the points of ``older`` (concatenated): False for points in free space.

    A point of an older sweep is a ghost of a moving object when the newest sweep looks straight
    through where it was: every return of the newest sweep in the same direction bin
    (``bin_deg`` x ``bin_deg`` of azimuth and elevation) lies farther away than the point, by more
    than ``margin_m + margin_rel * range``. All sweeps must already be in the newest sweep's frame.

    Catches: cars and people that moved away, or across the view, during the fused window (their
    old positions are seen through in the newest sweep). Does not catch: objects moving along the
    line of sight (no free space opens behind them), ghosts in directions the newest sweep did not
    sample (with one sweep about 1 return per square degree, some bins are empty and keep
    everything), and the moving object's current position (the newest sweep is kept whole).
    """
    n_az, n_el = int(np.ceil(360.0 / bin_deg)), int(np.ceil(180.0 / bin_deg))

    def bins_and_range(xyz):
        xyz = np.asarray(xyz, dtype=np.float32)
        horiz = np.hypot(xyz[:, 0], xyz[:, 1])
        az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0])) + 180.0
        el = np.degrees(np.arctan2(xyz[:, 2], horiz)) + 90.0
        a = np.minimum((az / bin_deg).astype(np.int64), n_az - 1)
        e = np.minimum((el / bin_deg).astype(np.int64), n_el - 1)
        return e * n_az + a, np.hypot(horiz, xyz[:, 2])

    new_bins, new_range = bins_and_range(newest.xyz)
    nearest_new = np.full(n_az * n_el, np.inf, dtype=np.float32)
    np.minimum.at(nearest_new, new_bins, new_range)
    if not older:
        return np.ones(0, dtype=bool)
    old_bins, old_range = bins_and_range(np.concatenate([s.xyz for s in older]))
    behind = nearest_new[old_bins]           # inf where the newest sweep has no return
    seen_through = np.isfinite(behind) & (behind > old_range * (1.0 + margin_rel) + margin_m)
    return ~seen_through
