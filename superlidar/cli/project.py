"""`superlidar project`: fuse N sweeps of a bag and project them to intensity and depth images.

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
from pathlib import Path

import numpy as np

from superlidar.config import record
from superlidar.errors import InputError
from superlidar.fusion import ProjectConfig, fused_frames, project_images, resolve_fusion

CONFIGS = {"project": ProjectConfig}


def add_project_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="ROS1 .bag, ROS2 bag folder (sqlite3 or MCAP) or .mcap file")
    p.add_argument("--topic", default=None, help="point-cloud topic (default: the only one)")
    p.add_argument("--imu-topic", default=None, help="IMU topic for the imu fusion (default: the only one)")
    p.add_argument("--mode", choices=["pano", "views"], default="pano")
    p.add_argument("--stride", type=int, default=1, help="write every k-th output frame")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many output frames")
    p.add_argument("--no-previews", action="store_true", help="skip the 16-bit PNG previews")
    p.add_argument("--out", required=True, help="output folder")


def write_previews(folder: Path, stem: str, images: dict[str, np.ndarray]) -> None:
    """16-bit PNGs: intensity scaled 0..1 -> 0..65535, depth in millimetres (encoded in memory,
    written through Python: any path the OS takes)."""
    from superlidar.io.atomic import png_bytes

    for key, img in images.items():
        scale = 65535.0 if key.endswith("intensity") else 1000.0
        png = np.clip(np.round(img * scale), 0, 65535).astype(np.uint16)
        (folder / f"{stem}_{key}.png").write_bytes(png_bytes(png))


def run_project(args) -> int:
    """Fuse N sweeps of a bag and project them to intensity and depth images."""
    from tqdm import tqdm

    from superlidar.io import read_scans
    from superlidar.io.atomic import atomic_path, save_npz

    cfg = args.config
    fusion = cfg.fusion.checked(("auto", "odometry", "imu", "static"))
    if cfg.frames < 1:
        raise InputError(f"frames must be at least 1, got {cfg.frames}")
    if args.stride < 1:
        raise InputError(f"--stride must be at least 1, got {args.stride}")
    steady, vertical = fusion.steady, fusion.vertical
    out = Path(args.out)
    written = 0
    with atomic_path(out, suffix="") as tmp:
        tmp.mkdir(parents=True)
        record(cfg, tmp)
        fuse, gyro = resolve_fusion(args.bag, fusion.fuse, cfg.frames, args.imu_topic)
        scans = tqdm(read_scans(args.bag, topic=args.topic), desc="sweeps", unit="sweep")
        for k, (i, scan, fused, _) in enumerate(fused_frames(scans, cfg.frames, fuse, gyro=gyro,
                                                              steady=steady, vertical=vertical)):
            if k % args.stride:
                continue
            images = project_images(fused, args.mode, cfg.pitch)
            stem = f"frame_{i:06d}"
            save_npz(tmp / f"{stem}.npz", stamp=np.float64(scan.stamp), **images)
            if not args.no_previews:
                write_previews(tmp, stem, images)
            written += 1
            if args.max_frames is not None and written >= args.max_frames:
                break
        if written == 0:
            raise InputError(f"{args.bag}: fewer than {cfg.frames} sweeps, no frame to write")
    print(f"wrote {written} frame(s) ({args.mode}, {cfg.frames} sweeps each, {fuse} fusion) to {out}")
    return 0
