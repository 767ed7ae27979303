"""`superlidar densify`: stream a bag through odometry fusion and the densifier.

For every sweep from the N-th on, the last N sweeps are fused in the newest sweep's frame with
KISS-ICP poses (paper Eq. 4), projected (panorama or the four virtual cameras) and densified. Each
output frame is ``frame_NNNNNN.npz`` with float32 images ``sparse_intensity``, ``sparse_depth``,
``intensity`` (L3, compensated), ``raw_intensity`` (L2) and ``depth`` (D2, metres) (views: each key
prefixed ``front_``, ``left_``, ...), plus 8-bit PNG previews. The folder appears only when complete.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

from superlidar.cli.options import add_precision_argument
from superlidar.config import record
from superlidar.errors import InputError
from superlidar.fusion import ProjectConfig

CONFIGS = {"densify": ProjectConfig}


def add_densify_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="ROS1 .bag, ROS2 bag folder (sqlite3 or MCAP) or .mcap file")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--mode", choices=("pano", "views"), default="pano")
    p.add_argument("--weights", default=None, help="checkpoint (default: weights/densifier_<mode>.pt)")
    p.add_argument("--topic", default=None, help="point-cloud topic (default: the only one)")
    p.add_argument("--stride", type=int, default=1, help="densify every k-th frame")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many output frames")
    p.add_argument("--imu-topic", default=None, help="IMU topic for the imu fusion (default: the only one)")
    add_precision_argument(p, "auto: bf16 autocast where the device multiplies bf16 "
                           "natively, else int8 where the weights have a calibration beside them, "
                           "else fp32; int8: the densifier's calibrated blocks in int8, "
                           "from the calibration beside the weights (superlidar quantize densifier)")
    p.add_argument("--no-previews", action="store_true", help="skip the PNG previews")
    p.add_argument("--rrd", default=None, help="write a Rerun recording here")


def _preview(path: Path, rows: list[np.ndarray]) -> None:
    from superlidar.io.atomic import write_png

    img = np.concatenate([np.clip(r, 0, 1) for r in rows], 0)
    write_png(path, (img * 255 + 0.5).astype(np.uint8))


def run_densify(args) -> int:
    """Stream a bag through odometry fusion and the densifier: dense L2, D2 and calibrated L3 images."""
    from tqdm import tqdm

    from superlidar import viz
    from superlidar.io import read_scans
    from superlidar.io.atomic import atomic_path, save_npz
    from superlidar.accumulate import fused_stamp
    from superlidar.fusion import fused_frames, project_images, resolve_fusion

    from densifier import viz as dviz
    from densifier.infer import VIEWS, Densifier

    cfg = args.config
    fusion = cfg.fusion.checked(("auto", "odometry", "imu"))
    if cfg.frames < 1:
        raise InputError(f"frames must be at least 1, got {cfg.frames}")
    if args.stride < 1:
        raise InputError(f"--stride must be at least 1, got {args.stride}")
    if not Path(args.bag).exists():
        raise InputError(f"{args.bag}: no such bag")
    dens = Densifier.load(args.weights, mode=args.mode, precision=args.precision)
    if dens.mode != args.mode:
        raise InputError(f"{dens.path}: weights were trained for mode {dens.mode!r}, not {args.mode!r}")
    names = ("",) if args.mode == "pano" else tuple(f"{v}_" for v in VIEWS)
    out = Path(args.out)
    steady, vertical = fusion.steady, fusion.vertical
    written, t_net, poses = 0, [], []
    with viz.recording(args.rrd, "superlidar-densify", dviz.ROOT) as rec, \
            atomic_path(out, suffix="") as tmp:
        tmp.mkdir(parents=True)
        record(cfg, tmp)
        fuse, gyro = resolve_fusion(args.bag, fusion.fuse, cfg.frames, args.imu_topic)
        scans = tqdm(read_scans(args.bag, topic=args.topic), desc="densify", unit="sweep")
        for k, (i, scan, fused, T) in enumerate(fused_frames(scans, cfg.frames, fuse, gyro=gyro,
                                                                 steady=steady, vertical=vertical)):
            poses.append(T)
            if k % args.stride:
                continue
            imgs = project_images(fused, args.mode, cfg.pitch)
            I = np.stack([imgs[f"{n}intensity"] for n in names])
            D = np.stack([imgs[f"{n}depth"] for n in names])
            t0 = time.perf_counter()
            r = dens.densify(I, D)
            t_net.append(time.perf_counter() - t0)
            # ``pose`` holds at ``pose_stamp``, the instant the fused images show (mid newest sweep)
            arrays = {"stamp": np.float64(scan.stamp), "pose_stamp": np.float64(fused_stamp(scan)),
                      "pose": np.asarray(T, np.float64)}
            for j, n in enumerate(names):
                arrays.update({f"{n}sparse_intensity": I[j], f"{n}sparse_depth": D[j],
                               f"{n}intensity": r.intensity[j], f"{n}raw_intensity": r.raw_intensity[j],
                               f"{n}depth": r.depth[j]})
            stem = f"frame_{i:06d}"
            save_npz(tmp / f"{stem}.npz", **arrays)
            # as shown (previews, recording): empty where the sweeps had no return near
            views = {n[:-1] or "pano": dviz.shown(I[j], D[j], r.raw_intensity[j], r.intensity[j], r.depth[j])
                     for j, n in enumerate(names)}
            if not args.no_previews:
                for n in names:
                    _preview(tmp / f"{stem}_{n or 'pano_'}preview.png",
                             dviz.preview_rows(views[n[:-1] or "pano"]))
            viz.set_frame(rec, i, scan.stamp)
            dviz.log_frame(rec, views, T, poses, fused)
            written += 1
            if args.max_frames is not None and written >= args.max_frames:
                break
        if written == 0:
            raise InputError(f"{args.bag}: fewer than {cfg.frames} sweeps, no frame to densify")
        viz.send_layout(rec, viz.blueprint(dviz.densify_layout(
            views=[n[:-1] or "pano" for n in names], eye=viz.eye_behind(np.array(poses)[:, :3, 3]))))
    ms = 1000 * float(np.median(t_net))
    print(f"densified {written} frame(s) ({args.mode}, {cfg.frames} sweeps each, {fuse} fusion; network median "
          f"{ms:.0f} ms/frame, {dens.precision}) to {out}"
          + (f"; recording {args.rrd}" if args.rrd else ""))
    return 0
