"""`superlidar dataset build` (the Super LiDAR Intensity dataset, ``superlidar/sim/dataset.py``) and
`superlidar dataset lanes` (the lane dataset, ``apps/lanes/build.py``)."""

from __future__ import annotations

import argparse
import dataclasses
import time
from pathlib import Path

from apps.lanes.build import LaneBuildConfig
from superlidar.cli.options import add_world_seed, seed_and_world
from superlidar.config import record
from superlidar.errors import InputError
from superlidar.sim.config import DatasetConfig
from superlidar.sim.dataset import build_dataset, build_from_bags, small_scenes

CONFIGS = {"build": DatasetConfig, "lanes": LaneBuildConfig}


def add_build_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="dataset folder (created; rerun to resume)")
    add_world_seed(p, "every stop (seeded from (seed, scene, stop)); sets the config's seed and world")
    p.add_argument("--workers", type=int, default=1, help="processes")
    p.add_argument("--small", action="store_true",
                   help="start from a tiny dataset in seconds: 2 scenes (one street), 1 stop, 50-sweep "
                        "GT, 1 motion sequence each (--config and --set still win)")
    p.add_argument("--from-bags", nargs="+", default=None, metavar="BAG",
                   help="build from your own bags (stationary spans >= 5 s) instead of the "
                        "simulator; no reflectance (zeros)")
    p.add_argument("--topic", default=None, help="point-cloud topic of --from-bags")
    p.add_argument("--split", choices=["train", "val", "test"], default=None,
                   help="--from-bags: put every bag in this split (default: split by bag)")
    p.add_argument("--no-progress", action="store_true", help="no progress bar")


def config_from_args(args) -> DatasetConfig:
    """The build's settings: the defaults (or the ``--small`` preset), ``--config``, ``--set``,
    ``--seed``; no scenes named: all default scenes (``--small``: two of them)."""
    from superlidar.config import resolve
    from superlidar.sim import scenes as sc

    cfg = args.config
    if args.small:
        cfg = resolve(DatasetConfig, args.config_file, args.overrides, base=DatasetConfig.small())
    if args.seed is not None:
        seed, world = seed_and_world(args.seed)
        cfg = dataclasses.replace(cfg, seed=seed, world=None if args.from_bags else world)
    if not cfg.scenes and args.from_bags is None:
        cfg = dataclasses.replace(cfg, scenes=small_scenes() if args.small else list(sc.DEFAULT_SCENES))
    return cfg


def run_build(args) -> int:
    """Build the Super LiDAR Intensity dataset (simulated, or from your own bags)."""
    if args.workers < 1:
        raise InputError("--workers must be >= 1")
    cfg = config_from_args(args)
    t = time.perf_counter()
    if args.from_bags:
        man = build_from_bags(args.from_bags, args.out, cfg.build_config(), topic=args.topic,
                              split=args.split, progress=not args.no_progress, still=cfg.still)
    else:
        man = build_dataset(args.out, cfg.build_config(), workers=args.workers,
                            progress=not args.no_progress)
    record(cfg, args.out)
    n = len(man["samples"])
    counts = {s: sum(1 for x in man["samples"] if x["split"] == s) for s in ("train", "val", "test")}
    print(f"dataset {args.out}: {n} samples (train {counts['train']}, val {counts['val']}, "
          f"test {counts['test']}) in {time.perf_counter() - t:.0f} s; manifest "
          f"{Path(args.out) / 'manifest.json'}")
    return 0


def add_lanes_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", required=True, help="dataset folder (resumes a build there)")
    add_world_seed(p, "the drives (speed, start, sensor noise); sets the config's seed and world")
    p.add_argument("--workers", type=int, default=1, help="worker processes")
    p.add_argument("--redensify", action="store_true",
                   help="refresh a built dataset in --out to the shipped views densifier: densified "
                        "views and labels remade from the stored 5-sweep views")


def run_lanes(args) -> int:
    from apps.lanes.build import SPLITS, build_lane_dataset, redensify_lane_dataset

    cfg = args.config
    if args.seed is not None:
        seed, world = seed_and_world(args.seed)
        cfg = dataclasses.replace(cfg, seed=seed, world=world)
    if args.workers < 1:
        raise InputError("--workers must be >= 1")
    t = time.perf_counter()
    build = redensify_lane_dataset if args.redensify else build_lane_dataset
    man = build(args.out, cfg, workers=args.workers)
    record(cfg, args.out)
    n = {s: sum(1 for x in man["samples"] if x["split"] == s) for s in SPLITS}
    print(f"lane dataset: {n['train']} train / {n['val']} val / {n['test']} test front views from "
          f"{sum(len(v) for v in man['splits'].values())} streets in {time.perf_counter() - t:.0f} s "
          f"-> {args.out}")
    return 0
