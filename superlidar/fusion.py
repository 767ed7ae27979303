"""Fuse the last N sweeps of a stream in the newest sweep's frame and project them to images.

With KISS-ICP poses (``odometry``, paper Eq. 4), point by point with the built-in IMU's gyro for
the rotation and KISS-ICP for the translation (``imu``: a sensor that rocks or turns within a
sweep) or as they are (``static``, Eq. 3); projected to the panorama or the four virtual cameras.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
from typing import Literal

import numpy as np

from superlidar.config import knob
from superlidar.errors import InputError
from superlidar.odometry import STEADY_HISTORY, VERTICAL_HISTORY, pose_stamps, steady_positions


@dataclass
class FusionConfig:
    """How the sweeps of one frame are merged, and the imu fusion's refits."""

    fuse: Literal["auto", "odometry", "imu", "static"] = knob(
        "auto", "auto: imu where the bag has one IMU topic (or --imu-topic names it), else "
                "odometry; odometry: whole sweeps moved by their KISS-ICP poses (Eq. 4); imu: every "
                "point moved by the pose at its own time, the rotation from the IMU's gyro (its axes "
                "the LiDAR's, as on the MID-360) and the translation from KISS-ICP, refit (steady) "
                "with the height from the accelerometer where the IMU has one; static: merged as "
                "recorded (superlidar project only)")
    steady: int = knob(STEADY_HISTORY, "imu fusion: KISS-ICP's positions over the last N sweeps "
                                       "refit to one velocity in the sensor's frame (a vehicle "
                                       "driving on, turning as the gyro says); 0: KISS-ICP's own")
    vertical: int = knob(VERTICAL_HISTORY, "imu fusion with steady: the height from the IMU's "
                                           "accelerometer, fit to KISS-ICP's over the last N sweeps "
                                           "(0: the steady refit's own height)")

    def checked(self, choices=("auto", "odometry", "imu")) -> "FusionConfig":
        """These settings, or InputError: a fusion outside ``choices``, a bad refit history."""
        if self.fuse not in choices:
            raise InputError(f"fusion.fuse {self.fuse!r}: choose {', '.join(choices)}")
        check_steady(self.steady, "fusion.steady")
        check_steady(self.vertical, "fusion.vertical")
        return self


@dataclass
class ProjectConfig:
    """N sweeps fused into one frame and projected (``superlidar project``, ``superlidar densify``)."""

    frames: int = knob(5, "sweeps fused into one frame")
    fusion: FusionConfig = knob(factory=FusionConfig)
    pitch: float = knob(0.0, "virtual cameras' mount pitch (deg, down > 0)")


def check_steady(n: int, option: str = "--steady") -> int:
    """A refit's history (``--steady N``, ``--vertical N``) as given, or InputError: 0 (off) or
    3 sweeps or more."""
    if n < 0 or 0 < n < 3:
        raise InputError(f"{option} {n}: 0 (off) or 3 sweeps or more")
    return int(n)


def resolve_fusion(bag, fuse: str, frames: int, imu_topic: str | None = None):
    """``(fusion, gyro)`` for a bag: ``auto`` becomes ``imu`` (with the bag's
    :class:`~superlidar.odometry.GyroAttitude`) where the bag has one IMU topic or ``imu_topic``,
    else ``odometry`` (the commands name the fusion they used); ``imu`` without an IMU is an
    InputError."""
    if fuse not in ("auto", "imu"):
        return fuse, None
    from superlidar.io import imu_topics, read_imu
    from superlidar.odometry import GyroAttitude

    if frames < 2:
        if fuse == "imu":
            raise InputError("fusion.fuse imu needs frames 2 or more (the translation is "
                             "interpolated between the sweeps' poses)")
        return "odometry", None
    if fuse == "auto" and imu_topic is None and len(imu_topics(bag)) != 1:
        return "odometry", None
    return "imu", GyroAttitude(read_imu(bag, topic=imu_topic))


def fused_frames(scans, frames: int, fuse: str, odometry_kwargs: dict | None = None, gyro=None,
                 steady: int = STEADY_HISTORY, vertical: int = VERTICAL_HISTORY):
    """Yield ``(index, newest_scan, fused_scan, world_T_sensor)`` over a sweep stream.

    ``fuse``: ``odometry`` (:func:`~superlidar.accumulate.fuse_with_poses`), ``imu``
    (:func:`~superlidar.accumulate.fuse_deskewed` with ``gyro``, a
    :class:`~superlidar.odometry.GyroAttitude`, and KISS-ICP's positions over the last ``steady``
    sweeps refit to one velocity in the sensor's frame, the height from the accelerometer over
    the last ``vertical``: :func:`~superlidar.odometry.steady_positions`; ``steady=0`` keeps
    KISS-ICP's own) or ``static``. ``world_T_sensor`` is
    the pose at the instant the fused cloud shows (:func:`superlidar.accumulate.fused_pose`: the
    middle of the newest sweep); identity with ``fuse="static"``."""
    from superlidar.accumulate import accumulate_static, fuse_deskewed, fuse_with_poses, fused_pose

    if fuse == "imu" and gyro is None:
        raise ValueError("fuse='imu' needs the gyro")
    odo = None
    if fuse in ("odometry", "imu"):
        from superlidar.odometry import Odometry

        odo = Odometry(**(odometry_kwargs or {}))
    # one more sweep than fused (its pose's time), and the steady fit's histories
    keep = max(frames, 2, max(steady, vertical) if fuse == "imu" and steady else 0)
    window: deque = deque(maxlen=keep)
    for i, scan in enumerate(scans):
        T = odo.register(scan) if odo is not None else np.eye(4)
        window.append((scan, T))
        if len(window) < frames:
            continue
        ss, ps = [w[0] for w in window], [w[1] for w in window]
        if odo is None:
            yield i, scan, accumulate_static(ss[-frames:]), T
        elif fuse == "imu":
            if steady >= 3:
                ps = list(steady_positions(ps, pose_stamps(ss), gyro, steady, vertical))
            yield i, scan, fuse_deskewed(ss[-frames:], ps[-frames:], gyro), fused_pose(ss, ps)
        else:
            yield i, scan, fuse_with_poses(ss[-frames:], ps[-frames:]), fused_pose(ss, ps)


def prefetched(items, depth: int = 2):
    """Iterate ``items`` while a background thread already makes the next ``depth`` of them
    (reading, odometry and fusion overlap with the network on the frame before). Exceptions
    reach the consumer; stopping early (``close``, ``break``) stops the thread."""
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=max(1, depth))
    stop = threading.Event()
    done = object()

    def produce():
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        q.put((item, None), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
        except BaseException as exc:  # handed to the consumer
            q.put((done, exc))
            return
        q.put((done, None))

    th = threading.Thread(target=produce, name="prefetch", daemon=True)
    th.start()
    try:
        while True:
            item, exc = q.get()
            if item is done:
                if exc is not None:
                    raise exc
                return
            yield item
    finally:
        stop.set()
        while th.is_alive():           # let a blocked put see the stop
            try:
                q.get_nowait()
            except queue.Empty:
                th.join(0.05)


def project_images(fused, mode: str, pitch_deg: float = 0.0) -> dict[str, np.ndarray]:
    """``{"intensity", "depth"}`` (pano) or ``{"front_intensity", ...}`` (views) float32 images."""
    from superlidar.projection import PanoramicProjection, VirtualCameraRig

    if mode == "pano":
        p = PanoramicProjection().project(fused.xyz, fused.intensity)
        return {"intensity": p.intensity, "depth": p.depth}
    out = {}
    for name, p in VirtualCameraRig(pitch_deg=pitch_deg).project(fused.xyz, fused.intensity).items():
        out[f"{name}_intensity"], out[f"{name}_depth"] = p.intensity, p.depth
    return out
