"""`superlidar quantize lanes|densifier`: int8 calibrations saved beside the fp32 weights."""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

from densifier.int8 import ALL_BLOCKS, INT8_BLOCKS, calibrate_densifier, save_calibration, train_views
from superlidar.errors import InputError


def add_calibration_arguments(p: argparse.ArgumentParser, data_help: str, weights_help: str,
                              views: int) -> None:
    """The options of ``superlidar quantize lanes|densifier`` (``views``: the default count)."""
    p.add_argument("--data", required=True, help=data_help)
    p.add_argument("--weights", default=None, help=weights_help)
    p.add_argument("--out", default=None,
                   help="calibration file (default: <weights stem>.int8.pt beside the weights, "
                        "where --precision int8 and auto look for it)")
    p.add_argument("--views", type=int, default=views, help="train views the observers see")
    p.add_argument("--seed", type=int, default=0, help="which train views (a seeded sample)")
    p.add_argument("--threads", type=int, default=2)


def calibration_setup(args, default_weights: Path) -> Path:
    """Check the calibration options, set the threads; the weights' path."""
    import torch

    if args.views < 1:
        raise InputError(f"--views must be at least 1, got {args.views}")
    weights = Path(args.weights) if args.weights else default_weights
    if not weights.is_file():
        raise InputError(f"no weights at {weights}")
    torch.set_num_threads(max(1, args.threads))
    return weights


def add_densifier_arguments(p: argparse.ArgumentParser) -> None:
    add_calibration_arguments(p, "a dataset with sparse 5-sweep images in its train split "
                                 "(superlidar dataset lanes or dataset build for views, "
                                 "dataset build for the panorama)",
                              "densifier weights (default: the shipped one of --mode)", views=32)
    p.add_argument("--mode", choices=("views", "pano"), default="views",
                   help="which shipped densifier (and which train images) when --weights is not given")
    p.add_argument("--blocks", nargs="+", default=None, metavar="BLOCK",
                   help=f"blocks in int8 (default: {' '.join(INT8_BLOCKS)}, the U-Net levels below "
                        f"full resolution; any of {' '.join(ALL_BLOCKS)}, where dcm is the DCM's CNN)")


def run_densifier(args) -> int:
    """int8 inference on CPUs without native bfloat16: post-training static quantization, calibrated
    once and shipped beside the weights."""
    from densifier.infer import SHIPPED, Densifier

    weights = calibration_setup(args, SHIPPED[args.mode])
    densifier = Densifier.load(weights, precision="fp32")
    blocks = tuple(args.blocks or INT8_BLOCKS)
    views, ids = train_views(args.data, args.views, args.seed, densifier.mode)
    observers = calibrate_densifier(densifier.model, views, blocks)
    out = save_calibration(weights, observers, args.out, views=ids, seed=args.seed,
                           blocks=list(blocks))
    kind = "panoramas" if densifier.mode == "pano" else "views"
    print(f"int8 calibration of {weights.name} ({' '.join(blocks)}) on {len(views)} train {kind} -> {out}")
    return 0


def add_lanes_arguments(p: argparse.ArgumentParser) -> None:
    add_calibration_arguments(p, "lane dataset (superlidar dataset lanes)",
                              "lane weights (default: the shipped ones)", views=128)


def run_lanes(args) -> int:
    """An int8 backbone for the lane model on CPUs without native bfloat16 (``--precision int8``;
    the lane commands' ``auto`` there)."""
    from apps.lanes import data as D
    from apps.lanes.model import load_checkpoint
    from apps.lanes.quantize import calibrate
    from apps.lanes.replay import WEIGHTS

    weights = calibration_setup(args, WEIGHTS)
    model, ck = load_checkpoint(weights)
    model.fuse_for_inference()
    source = (ck.get("sources") or ["densified-l2"])[-1]
    inputs, _, recs = D.load_split(args.data, "train", source, D.load_densifier()
                                   if source.startswith("densified") else None)
    pick = np.sort(np.random.default_rng(args.seed).choice(len(inputs), min(args.views, len(inputs)),
                                                           replace=False))
    observers = calibrate(model, [inputs[i] for i in pick])
    out = save_calibration(weights, observers, args.out, kind="lanes-int8", source=source, seed=args.seed,
                           views=[recs[i]["raw_file"] for i in pick])
    print(f"int8 calibration of {weights.name} on {len(pick)} {source} train views -> {out}")
    return 0
