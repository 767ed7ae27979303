"""Fuse N sweeps of a bag and project them to intensity and depth images.

For every sweep from the N-th on, the last N sweeps are merged in the newest sweep's frame, with
KISS-ICP poses (``--fuse odometry``, paper Eq. 4), point by point with the built-in IMU's gyro
for the rotation and KISS-ICP for the translation (``--fuse imu``: a sensor that rocks or turns
within a sweep) or as they are (``--fuse static``, Eq. 3), and
projected to the panorama (``--mode pano``) or the four virtual cameras (``--mode views``). Each
output frame is ``frame_NNNNNN.npz`` holding float32 images (``intensity`` in [0, 1] and
``depth`` in metres; for views ``front_intensity``, ``front_depth``, ...) and 16-bit PNG
previews. The output folder appears only when complete.
"""

from __future__ import annotations

import argparse
from collections import deque
from pathlib import Path

import numpy as np

from superlidar.errors import InputError
from superlidar.odometry import STEADY_HISTORY, VERTICAL_HISTORY, pose_stamps, steady_positions


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="ROS1 .bag, ROS2 bag folder (sqlite3 or MCAP) or .mcap file")
    p.add_argument("--topic", default=None, help="point-cloud topic (default: the only one)")
    p.add_argument("--frames", type=int, default=5, help="sweeps fused into one image")
    add_fuse_arguments(p, static=True)
    p.add_argument("--mode", choices=["pano", "views"], default="pano")
    p.add_argument("--stride", type=int, default=1, help="write every k-th output frame")
    p.add_argument("--pitch", type=float, default=0.0, help="virtual cameras' mount pitch (deg, down > 0)")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many output frames")
    p.add_argument("--no-previews", action="store_true", help="skip the 16-bit PNG previews")
    p.add_argument("--out", required=True, help="output folder")


FUSE_HELP = ("auto (the default): imu where the bag has one IMU topic (or --imu-topic names it), "
             "else odometry; odometry: whole sweeps moved by their KISS-ICP poses (Eq. 4); imu: "
             "every point moved by the pose at its own time, the rotation from the IMU's gyro "
             "(its axes the LiDAR's, as on the MID-360) and the translation from KISS-ICP, "
             "refit (--steady) with the height from the accelerometer where the IMU has one")


def add_fuse_arguments(p: argparse.ArgumentParser, static: bool = False) -> None:
    """``--fuse`` (auto | odometry | imu [| static]), ``--imu-topic``, ``--steady`` and
    ``--vertical``."""
    choices = ["auto", "odometry", "imu"] + (["static"] if static else [])
    p.add_argument("--fuse", choices=choices, default="auto",
                   help=FUSE_HELP + ("; static: merge as recorded" if static else ""))
    p.add_argument("--imu-topic", default=None, help="IMU topic for the imu fusion (default: the only one)")
    p.add_argument("--steady", type=int, default=STEADY_HISTORY, metavar="N",
                   help="imu fusion: KISS-ICP's positions over the last N sweeps refit to one "
                        "velocity in the sensor's frame (a vehicle driving on, turning as the gyro "
                        "says), the height from the accelerometer; 0: KISS-ICP's own positions)")
    p.add_argument("--vertical", type=int, default=VERTICAL_HISTORY, metavar="N",
                   help="imu fusion with --steady: the height from the IMU's accelerometer, fit to "
                        "KISS-ICP's over the last N sweeps (0: the steady refit's own height)")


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
            raise InputError("--fuse imu needs --frames 2 or more (the translation is "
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


def write_previews(folder: Path, stem: str, images: dict[str, np.ndarray]) -> None:
    """16-bit PNGs: intensity scaled 0..1 -> 0..65535, depth in millimetres (encoded in memory,
    written through Python: any path the OS takes)."""
    from superlidar.io.atomic import png_bytes

    for key, img in images.items():
        scale = 65535.0 if key.endswith("intensity") else 1000.0
        png = np.clip(np.round(img * scale), 0, 65535).astype(np.uint16)
        (folder / f"{stem}_{key}.png").write_bytes(png_bytes(png))


def run(args) -> int:
    from tqdm import tqdm

    from superlidar.io import read_scans
    from superlidar.io.atomic import atomic_path, save_npz

    if args.frames < 1:
        raise InputError(f"--frames must be at least 1, got {args.frames}")
    if args.stride < 1:
        raise InputError(f"--stride must be at least 1, got {args.stride}")
    steady, vertical = check_steady(args.steady), check_steady(args.vertical, "--vertical")
    out = Path(args.out)
    written = 0
    with atomic_path(out, suffix="") as tmp:
        tmp.mkdir(parents=True)
        fuse, gyro = resolve_fusion(args.bag, args.fuse, args.frames, args.imu_topic)
        scans = tqdm(read_scans(args.bag, topic=args.topic), desc="sweeps", unit="sweep")
        for k, (i, scan, fused, _) in enumerate(fused_frames(scans, args.frames, fuse, gyro=gyro,
                                                              steady=steady, vertical=vertical)):
            if k % args.stride:
                continue
            images = project_images(fused, args.mode, args.pitch)
            stem = f"frame_{i:06d}"
            save_npz(tmp / f"{stem}.npz", stamp=np.float64(scan.stamp), **images)
            if not args.no_previews:
                write_previews(tmp, stem, images)
            written += 1
            if args.max_frames is not None and written >= args.max_frames:
                break
        if written == 0:
            raise InputError(f"{args.bag}: fewer than {args.frames} sweeps, no frame to write")
    print(f"wrote {written} frame(s) ({args.mode}, {args.frames} sweeps each, {fuse} fusion) to {out}")
    return 0
