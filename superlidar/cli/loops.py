"""`superlidar loops`: loop closure on a bag, or on a day and a night bag of one place."""

from __future__ import annotations

import argparse
import copy
import dataclasses
from pathlib import Path

import numpy as np

from apps.loop_closure.config import LoopsConfig
from superlidar.cli.checks import add_inputs, add_output, positive_int
from superlidar.config import record

CONFIGS = {"loops": LoopsConfig}


def add_loops_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("bags", nargs="+", metavar="BAG", help="ROS1/ROS2 bag(s); several = sessions")
    parser.add_argument("--method", default="ours", help="ours, isc, iris, sc, a comma list, or all")
    parser.add_argument("--gt", nargs="*", default=None, metavar="GT.tum",
                        help="ground-truth TUM per bag (default: <bag>.gt.tum when it exists)")
    add_output(parser, "--out", kind="dir", required=True, metavar="DIR", help="output folder")
    add_output(parser, "--rrd", kind="native", default=None, metavar="FILE",
               help="write a Rerun recording")
    parser.add_argument("--topic", default=None, help="point-cloud topic (default: the only one)")
    parser.add_argument("--weights", default=None,
                        help="densifier checkpoint (default: keyframes.weights, null: shipped)")
    parser.add_argument("--vocabulary", default=None, help="ORB vocabulary npz (default: shipped)")
    parser.add_argument("--max-sweeps", type=positive_int, default=None, help="read at most N sweeps per bag")
    add_inputs(parser, "bags", "gt", "weights", "vocabulary")


def _methods(text: str) -> list[str]:
    from apps.loop_closure.experiment import METHODS
    from superlidar.errors import InputError

    names = list(METHODS) if text == "all" else [t.strip() for t in text.split(",") if t.strip()]
    bad = [n for n in names if n not in METHODS]
    if bad or not names:
        raise InputError(f"unknown method {', '.join(bad) or text!r}; choose from {', '.join(METHODS)} or all")
    return names


def _read(bag, topic, max_sweeps):
    from itertools import islice

    from superlidar.errors import InputError
    from superlidar.io import read_scans

    if not Path(bag).exists():
        raise InputError(f"bag not found: {bag}")
    scans = list(islice(read_scans(bag, topic), max_sweeps))
    if not scans:
        raise InputError(f"{bag}: no point-cloud messages")
    return scans


def run_loops(args) -> int:
    """Loop closure on dense intensity panoramas of one bag, or of several bags of one place (a day bag
    and a night bag): keyframes, detection (ours = ORB bag-of-words + PnP-RANSAC; or ISC, IRIS, Scan
    Context), metrics against ground truth, and the GTSAM pose graph.

    Writes to DIR: ``summary.json`` (one row per method: detected, TP, FP, precision, recall, max F1,
    ms per query, ATE of odometry and of the optimised graph), ``loops_<method>.csv``,
    ``pr_curve.png``, ``odometry.tum`` and ``optimized_<method>.tum`` (keyframe poses; several
    sessions one after the other), and with ``--rrd`` a Rerun recording (trajectories, keyframe
    panoramas, loop edges in 3D, ORB matches of each accepted loop).
    """
    from superlidar.errors import InputError

    cfg = args.config
    if not 0.0 <= cfg.verify.yaw_window <= np.pi:
        raise InputError(f"verify.yaw_window {cfg.verify.yaw_window}: expected 0 (off) to pi radians")
    from superlidar.odometry import read_tum

    from apps.loop_closure.experiment import make_baselines, run_method
    from apps.loop_closure.keyframes import build_keyframes

    methods = _methods(args.method)
    if args.gt is not None and len(args.gt) not in (0, len(args.bags)):
        raise InputError(f"{len(args.bags)} bag(s) but {len(args.gt)} ground-truth file(s)")
    gt_paths = args.gt or [str(b) + ".gt.tum" for b in args.bags]
    gts = None
    if all(Path(p).exists() for p in gt_paths):
        gts = [read_tum(p) for p in gt_paths]
    elif args.gt:
        missing = [p for p in gt_paths if not Path(p).exists()]
        raise InputError(f"ground truth not found: {missing[0]}")
    vocab = None
    if "ours" in methods:
        from apps.loop_closure.vocabulary import Vocabulary

        vocab = Vocabulary.load(args.vocabulary)
    sessions = [_read(b, args.topic, args.max_sweeps) for b in args.bags]
    baselines = make_baselines()
    kcfg = cfg.keyframes if args.weights is None else dataclasses.replace(cfg.keyframes, weights=args.weights)
    kfset = build_keyframes(sessions, kcfg, methods=tuple(methods), baselines=baselines, progress=True)
    print(f"{len(kfset.keyframes)} keyframes from {sum(len(s) for s in sessions)} sweeps; "
          f"densifier: {kfset.densifier}")
    dcfg = copy.deepcopy(cfg.detect)
    dcfg.verify_threads = max(1, dcfg.verify_threads)
    radius = dcfg.check.max_translation    # a revisit: loops estimated farther apart are rejected
    queries = (kfset.sessions() > 0) if (dcfg.cross_session_only and len(sessions) > 1) else None
    results = [run_method(kfset, m, gts, vocab, dcfg, radius, baselines, progress=True,
                          queries=queries, verify_config=cfg.verify) for m in methods]
    _write(args, kfset, results, gts, dataclasses.replace(cfg, keyframes=kcfg))
    return 0


def _write(args, kfset, results, gts, cfg):
    """The results folder (whole, or not at all; with the config it ran), then the recording."""
    from superlidar.io.atomic import atomic_path, dumps_json

    from apps.loop_closure.viz import record as record_rrd

    out = Path(args.out)
    with atomic_path(out, suffix="", overwrite=args.overwrite) as tmp:
        tmp.mkdir()
        record(cfg, tmp)
        rows = _write_folder(tmp, args, kfset, results, gts)
    for row in rows:
        print(dumps_json({k: (round(v, 4) if isinstance(v, float) else v) for k, v in row.items()}))
    print(f"results in {out}/summary.json")
    if args.rrd:
        record_rrd(args.rrd, kfset, results, out / "pr_curve.png" if gts is not None else None)
        print(f"recording: {args.rrd} (open with: rerun {args.rrd})")


def _write_folder(out: Path, args, kfset, results, gts) -> list[dict]:
    """Every result file into ``out`` (the temporary folder); the summary rows."""
    from superlidar.io.atomic import write_json, write_text
    from superlidar.odometry import write_tum

    from apps.loop_closure.viz import plot_pr

    st = kfset.stamps()
    write_tum(out / "odometry.tum", st, kfset.poses())
    rows = []
    for r in results:
        rows.append(r.row)
        write_tum(out / f"optimized_{r.method}.tum", st, r.optimized)
        lines = ["query,match,query_stamp,match_stamp,score,accepted,gt_distance_m,continued"]
        for d in r.run.detections:
            dist = (float(np.linalg.norm(r.gt[d.query, :3, 3] - r.gt[d.match, :3, 3]))
                    if r.gt is not None else float("nan"))
            lines.append(f"{d.query},{d.match},{st[d.query]:.6f},{st[d.match]:.6f},{d.score:.4f},"
                         f"{int(d.accepted)},{dist:.3f},{int(d.seed is not None)}")
        write_text(out / f"loops_{r.method}.csv", "\n".join(lines) + "\n")
    if gts is not None:
        write_tum(out / "ground_truth.tum", st, results[0].gt)
        plot_pr({r.method: r.pr_curve for r in results}, out / "pr_curve.png",
                f"radius {args.config.detect.check.max_translation} m, "
                f"exclusion {args.config.detect.exclusion_s} s")
    summary = {"bags": [str(b) for b in args.bags], "densifier": kfset.densifier,
               "keyframes": len(kfset.keyframes), "runs": rows}
    write_json(out / "summary.json", summary)
    return rows
