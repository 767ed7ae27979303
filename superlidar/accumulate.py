"""Putting several sweeps together (paper Sec. III-B, Eq. 3-4).

* :func:`accumulate_static` is Eq. 3: a sensor that stands still merges its sweeps as they are.
* :func:`fuse_with_poses` is Eq. 4: a moving sensor moves every sweep ``R_i`` by its odometry pose
  ``T_i`` into the frame of the newest sweep before merging.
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
    fused = Scan.concatenate(moved)
    fused.extra["sweep"] = np.concatenate([np.full(len(s), i, np.int32) for i, s in enumerate(moved)])
    if remove_dynamic and len(moved) > 1:
        keep = remove_dynamic_points(moved[:-1], moved[-1])
        keep = np.concatenate([keep, np.ones(len(moved[-1]), bool)])
        fused = Scan(fused.xyz[keep], fused.intensity[keep], fused.time[keep], fused.stamp,
                     fused.dropped, {"sweep": fused.extra["sweep"][keep],
                                     "dynamic_removed": int((~keep).sum())})
    return fused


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
