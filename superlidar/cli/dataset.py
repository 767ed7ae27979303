"""`superlidar dataset build` (the Super LiDAR Intensity dataset, ``superlidar/sim/dataset.py``) and
`superlidar dataset lanes` (the lane dataset, ``apps/lanes/build.py``)."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from superlidar.errors import InputError
from superlidar.sim.dataset import (DEFAULT_MOTION, DEFAULT_STOPS, SMALL, STILL_ROTATION_DEG, STILL_SECONDS,
                                    STILL_TRANSLATION, BuildConfig, build_dataset, build_from_bags,
                                    small_scenes)


def add_build_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="dataset folder (created; rerun to resume)")
    p.add_argument("--scenes", nargs="+", default=None,
                   help="default scene names (default: all 20 DEFAULT_SCENES)")
    p.add_argument("--seed", type=int, default=0, help="dataset seed (every stop seeded from "
                                                       "(seed, scene, stop))")
    p.add_argument("--stops-per-scene", type=int, default=DEFAULT_STOPS, help="static stops")
    p.add_argument("--sweeps-gt", type=int, default=500, help="sweeps of the dense ground truth")
    p.add_argument("--sweeps-raw", type=int, default=20,
                   help="consecutive raw sweeps kept per stop (>= 20)")
    p.add_argument("--motion-seqs", type=int, default=DEFAULT_MOTION,
                   help="moving sequences per scene (alternating 0.7 and 1.5 m/s)")
    p.add_argument("--motion-sweeps", type=int, default=15,
                   help="sweeps simulated per motion sequence (odometry warm-up + the 5 fused)")
    p.add_argument("--no-compress", action="store_true",
                   help="store the npz files uncompressed (faster, about 3x larger)")
    p.add_argument("--workers", type=int, default=1, help="processes")
    p.add_argument("--small", action="store_true",
                   help="a tiny dataset in seconds: 2 scenes (one street), 1 stop, 50-sweep GT, "
                        "1 motion sequence each (explicit flags still win)")
    p.add_argument("--from-bags", nargs="+", default=None, metavar="BAG",
                   help="build from your own bags (stationary spans >= 5 s) instead of the "
                        "simulator; no reflectance (zeros)")
    p.add_argument("--topic", default=None, help="point-cloud topic of --from-bags")
    p.add_argument("--still", nargs=3, type=float, default=None,
                   metavar=("METRES", "DEGREES", "SECONDS"),
                   help="--from-bags: a span is still when the (1 s median-filtered) odometry "
                        f"stays within METRES and DEGREES of its median for SECONDS (default "
                        f"{STILL_TRANSLATION} {STILL_ROTATION_DEG} {STILL_SECONDS})")
    p.add_argument("--split", choices=["train", "val", "test"], default=None,
                   help="--from-bags: put every bag in this split (default: split by bag)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def _given(args, name: str, default) -> bool:
    return getattr(args, name) != default


def config_from_args(args) -> BuildConfig:
    from superlidar.sim import scenes as sc

    scenes = args.scenes
    kw = dict(seed=args.seed, stops_per_scene=args.stops_per_scene, sweeps_gt=args.sweeps_gt,
              sweeps_raw=args.sweeps_raw, motion_seqs=args.motion_seqs,
              motion_sweeps=args.motion_sweeps, compress=not args.no_compress)
    if args.small:
        for k, v in SMALL.items():
            if not _given(args, k, {"stops_per_scene": DEFAULT_STOPS, "sweeps_gt": 500,
                                    "sweeps_raw": 20, "motion_seqs": DEFAULT_MOTION}[k]):
                kw[k] = v
        if scenes is None and args.from_bags is None:
            scenes = small_scenes()
    if scenes is None:
        scenes = list(sc.DEFAULT_SCENES) if args.from_bags is None else []
    return BuildConfig(scenes=list(scenes), **kw)


def run_build(args) -> int:
    """Build the Super LiDAR Intensity dataset: sparse inputs, dense ground truth, reflectance, lanes."""
    if args.workers < 1:
        raise InputError("--workers must be >= 1")
    cfg = config_from_args(args)
    t = time.perf_counter()
    if args.from_bags:
        man = build_from_bags(args.from_bags, args.out, cfg, topic=args.topic, split=args.split,
                              progress=not args.no_progress,
                              still=tuple(args.still) if args.still else
                              (STILL_TRANSLATION, STILL_ROTATION_DEG, STILL_SECONDS))
    else:
        man = build_dataset(args.out, cfg, workers=args.workers, progress=not args.no_progress)
    n = len(man["samples"])
    counts = {s: sum(1 for x in man["samples"] if x["split"] == s) for s in ("train", "val", "test")}
    print(f"dataset {args.out}: {n} samples (train {counts['train']}, val {counts['val']}, "
          f"test {counts['test']}) in {time.perf_counter() - t:.0f} s; manifest "
          f"{Path(args.out) / 'manifest.json'}")
    return 0


def add_lanes_arguments(p: argparse.ArgumentParser) -> None:
    from apps.lanes.build import LaneBuildConfig

    d = LaneBuildConfig()
    p.add_argument("--out", required=True, help="dataset folder (resumes a build there)")
    p.add_argument("--train", type=int, default=d.train, help="train views")
    p.add_argument("--val", type=int, default=d.val, help="val views")
    p.add_argument("--test", type=int, default=d.test, help="test views")
    p.add_argument("--seed", type=int, default=d.seed, help="seeds the drives (not the streets)")
    p.add_argument("--frames-per-street", type=int, default=d.frames_per_street,
                   help="fused frames kept per street drive")
    p.add_argument("--stride", type=int, default=d.stride, help="keep every k-th fused frame")
    p.add_argument("--speed", type=float, nargs=2, default=list(d.speed), metavar=("MIN", "MAX"),
                   help="drive speed range (m/s)")
    p.add_argument("--fuse", choices=("imu", "odometry"), default=d.fuse,
                   help="the 5-sweep views' fusion: point by point with the IMU's gyro, as "
                        "superlidar lanes fuses a bag with an IMU, or whole sweeps by KISS-ICP poses "
                        "(the sets built before 2026-12-24)")
    p.add_argument("--steady", type=int, default=d.steady, metavar="N",
                   help="--fuse imu: KISS-ICP's positions over the last N sweeps refit to one velocity "
                        "in the sensor's frame, as superlidar lanes fuses (0: KISS-ICP's own "
                        "positions, as the sets built before this option)")
    p.add_argument("--vertical", type=int, default=d.vertical, metavar="N",
                   help="--fuse imu with --steady: the height from the accelerometer over the last N "
                        "sweeps, as superlidar lanes fuses (0: the steady refit's, as the sets built "
                        "before 2026-12-24 17:00 UTC)")
    p.add_argument("--workers", type=int, default=1, help="worker processes")
    p.add_argument("--no-compress", action="store_true", help="plain npz (bigger, faster)")
    p.add_argument("--redensify", action="store_true",
                   help="refresh a built dataset in --out to the shipped views densifier: "
                        "densified views and labels remade from the stored 5-sweep views")


def run_lanes(args) -> int:
    """Build the lane dataset: front views of simulated street drives with TuSimple labels."""
    from apps.lanes.build import SPLITS, LaneBuildConfig, build_lane_dataset, redensify_lane_dataset

    cfg = LaneBuildConfig(train=args.train, val=args.val, test=args.test, seed=args.seed,
                          frames_per_street=args.frames_per_street, stride=args.stride,
                          speed=tuple(float(v) for v in args.speed), compress=not args.no_compress,
                          fuse=args.fuse, steady=args.steady, vertical=args.vertical)
    if args.workers < 1:
        raise InputError("--workers must be >= 1")
    t = time.perf_counter()
    build = redensify_lane_dataset if args.redensify else build_lane_dataset
    man = build(args.out, cfg, workers=args.workers)
    n = {s: sum(1 for x in man["samples"] if x["split"] == s) for s in SPLITS}
    print(f"lane dataset: {n['train']} train / {n['val']} val / {n['test']} test front views from "
          f"{sum(len(v) for v in man['splits'].values())} streets in {time.perf_counter() - t:.0f} s "
          f"-> {args.out}")
    return 0
