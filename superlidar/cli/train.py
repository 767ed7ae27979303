"""`superlidar train densifier|lanes`: the two trainers' options (``densifier/train.py``,
``apps/lanes/train.py`` do the training).

Multi-process: ``torchrun --nproc_per_node N -m superlidar.cli train densifier|lanes ...``
(DistributedDataParallel; gloo on the CPU, nccl on GPUs).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from apps.lanes.config import LaneTrainConfig
from apps.loop_closure.config import VocabularyConfig
from densifier.config import TrainConfig
from superlidar.cli.checks import add_inputs, add_output, nonneg_int, positive_int
from superlidar.cli.options import add_precision_argument

CONFIGS = {"densifier": TrainConfig, "lanes": LaneTrainConfig, "vocabulary": VocabularyConfig}


def add_densifier_arguments(p: argparse.ArgumentParser) -> None:
    src = p.add_mutually_exclusive_group()
    src.add_argument("--data", nargs="+", default=None, metavar="DIR",
                     help="dataset folder(s) (manifest.json); one or many worlds (default: the "
                          "config's data). Without --val-data each manifest's train/val split is used")
    src.add_argument("--from-bags", nargs="+", metavar="BAG",
                     help="fine-tune self-supervised on your own bags instead (no ground truth: "
                          "hidden returns predicted from the rest, L3 consistent across frames; "
                          "the selfsup.* keys); --init names the weights (default: the shipped "
                          "panorama model)")
    p.add_argument("--val-data", nargs="+", default=None, metavar="DIR",
                   help="validation worlds: every sample of these folders validates and every "
                        "sample of --data trains (default: the config's val_data)")
    p.add_argument("--topic", default=None, help="--from-bags: the point-cloud topic (default: the only one)")
    add_output(p, "--out", kind=_run_kind, required=True,
               help="run folder (checkpoints, curve, config.yaml)")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--resume", action="store_true",
                   help="continue from RUN/last.pt with that run's seed, batch, learning rate, "
                        "augmentation and losses (steps may change the schedule's length)")
    p.add_argument("--init", default=None, metavar="WEIGHTS",
                   help="start from these densifier weights (same arch and width; a fresh optimiser "
                        "and schedule). Tensors that prefill or passthrough widen keep the old "
                        "values in their leading slice: the new input channels start at zero")
    add_precision_argument(p)
    p.add_argument("--device", default="auto", help="auto | cpu | cuda")
    p.add_argument("--threads", type=positive_int, default=None, help="torch threads per process")
    p.add_argument("--no-progress", action="store_true")
    add_inputs(p, "data", "val_data", "init", "from_bags")


def _run_kind(args) -> str:
    """A run folder: resumed with --resume, else written as a new one."""
    return "resume" if args.resume else "dir"


def _train_into(args, train) -> int:
    """``train(args)``; with ``--overwrite`` of an existing run, the new run trains in a
    temporary folder beside it, which replaces the old one only when training ends."""
    import os

    from superlidar.errors import InputError
    from superlidar.io.atomic import atomic_path

    out = Path(args.out)
    if args.resume or not (args.overwrite and out.is_dir() and any(out.iterdir())):
        return train(args)
    if int(os.environ.get("WORLD_SIZE", "1")) > 1:
        raise InputError(f"--overwrite of the run {out} with several processes: give a new --out")
    with atomic_path(out, suffix="", overwrite=True) as tmp:
        code = train(argparse.Namespace(**{**vars(args), "out": str(tmp)}))
    return code


def run_densifier(args) -> int:
    """Train a densifier (ours or a learned baseline) on a superlidar dataset, or fine-tune one
    self-supervised on your own bags (--from-bags)."""
    if args.from_bags:
        from densifier.selfsup import train_from_bags

        return _train_into(args, train_from_bags)
    from densifier.train import train

    return _train_into(args, train)


def add_lanes_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="dataset folder (manifest.json, lanes/<split>.json)")
    add_output(p, "--out", kind=_run_kind, required=True,
               help="run folder for checkpoints, logs and config.yaml")
    p.add_argument("--densifier", default=None,
                   help="views densifier weights for the densified source (default: shipped)")
    add_precision_argument(p)
    p.add_argument("--threads", type=positive_int, default=2, help="torch threads per process")
    p.add_argument("--seed", type=nonneg_int, default=0)
    p.add_argument("--resume", action="store_true", help="continue RUN/last.pt")
    p.add_argument("--init", default=None, metavar="WEIGHTS",
                   help="start from these lane weights (e.g. weights/lanes_laneatt.pt: their backbone, "
                        "anchors and image size) with a fresh optimiser and schedule, to fine-tune")
    p.add_argument("--no-progress", action="store_true")
    add_inputs(p, "data", "init", "densifier")


def run_lanes(args) -> int:
    """Train the LaneATT-style lane detector: pretrain on raw views, fine-tune on densified views."""
    from apps.lanes.train import train

    return _train_into(args, train)


def add_vocabulary_arguments(ap: argparse.ArgumentParser) -> None:
    from apps.loop_closure.vocabulary import SHIPPED

    add_output(ap, "--out", kind="file", default=str(SHIPPED),
               help="the vocabulary (.npz); the shipped one is replaced only with --overwrite")
    ap.add_argument("--descriptors", default=None,
                    help="an .npz of the training descriptors: read if it exists, else made and written")
    ap.add_argument("--seed", type=nonneg_int, default=0)


def run_vocabulary(args) -> int:
    """Train the shipped ORB vocabulary (``weights/vocabulary_orb.npz``) on simulated training drives."""
    import time
    from pathlib import Path

    import numpy as np

    from superlidar.errors import InputError
    from superlidar.io.atomic import save_npz

    from apps.loop_closure.train_vocab import collect_descriptors, training_scenes
    from apps.loop_closure.vocabulary import train_vocabulary

    cfg = args.config
    conditions = tuple(cfg.conditions)
    if not conditions:
        raise InputError("conditions: day and/or night, got none")
    t0 = time.time()
    scenes = training_scenes(cfg.scene_seeds)
    recipe = {"scenes": [s if isinstance(s, str) else f"{s[0]}:{s[1]}" for s in scenes],
              "images_per_scene": cfg.per_scene, "conditions": list(conditions)}
    dpath = Path(args.descriptors) if args.descriptors else None
    if dpath is not None and dpath.exists():
        z = np.load(dpath, allow_pickle=False)
        desc, counts = z["descriptors"], z["counts"]
        sets = np.split(desc, np.cumsum(counts)[:-1])
        what = str(z["densifier"])
        print(f"read {len(sets)} images' descriptors from {dpath}")
    else:
        sets, what = collect_descriptors(scenes, cfg.per_scene, cfg.densifier, args.seed,
                                         conditions=conditions)
        if dpath is not None:
            save_npz(dpath, descriptors=np.concatenate(sets), counts=np.array([len(s) for s in sets]),
                     densifier=np.array(what))
    cmd = "superlidar train vocabulary " + " ".join(
        [f"--set {k}={v}" for k, v in (("k", cfg.k), ("depth", cfg.depth), ("per_scene", cfg.per_scene),
                                       ("scene_seeds", cfg.scene_seeds),
                                       ("conditions", ",".join(conditions)),
                                       ("max_descriptors", cfg.max_descriptors),
                                       ("densifier", cfg.densifier))] + [f"--seed {args.seed}"])
    voc = train_vocabulary(sets, k=cfg.k, depth=cfg.depth, seed=args.seed,
                           max_descriptors=cfg.max_descriptors, info={
        **recipe, "densifier": what,
        "image": "5-sweep static accumulation, robot mount, 1380x240 panorama",
        "orb": "apps.loop_closure.orb.OrbConfig defaults", "command": cmd})
    voc.save(args.out)
    print(f"vocabulary of {voc.size} words from {len(sets)} images "
          f"({sum(len(s) for s in sets)} descriptors, densifier {what}) -> {args.out} "
          f"in {time.time() - t0:.0f} s")
    return 0
