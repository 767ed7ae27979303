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

    Several bags are sessions of one place, in one pose graph (:mod:`apps.loop_closure.sessions`):
    for the first method, also ``session<S>_odometry.tum`` (its own frame),
    ``session<S>_optimized.tum`` (the first session's frame, when joined),
    ``session<S>_ground_truth.tum`` (moved into that frame by the first session's alignment),
    ``map.ply`` (every keyframe's cloud at its optimised pose, voxel-filtered, a session column
    and colour), ``loops_sessions.csv`` and a ``sessions`` block in ``summary.json`` (which
    sessions joined, the per-session ATE with the first session's alignment); the recording
    opens on the two sessions before and after and one loop's panoramas and inliers.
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
    if cfg.sessions.show_loop < -1:
        raise InputError(f"sessions.show_loop {cfg.sessions.show_loop}: a loop number (0, 1, ...) "
                         "or -1 (the best-scored loop between sessions)")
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
                          queries=queries, verify_config=cfg.verify, sessions_config=cfg.sessions)
               for m in methods]
    n_loops = len(results[0].extra["loops"])
    if len(sessions) > 1 and cfg.sessions.show_loop >= n_loops:
        raise InputError(f"sessions.show_loop {cfg.sessions.show_loop}: the run found {n_loops} "
                         f"loop(s) (numbered from 0)")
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
    if len(args.bags) > 1:
        _print_sessions(args, results[0])
    print(f"results in {out}/summary.json")
    if args.rrd:
        record_rrd(args.rrd, kfset, results, out / "pr_curve.png" if gts is not None else None,
                   show_loop=cfg.sessions.show_loop)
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
    if len(args.bags) > 1:
        summary["sessions"] = _write_sessions(out, args, kfset, results[0])
    write_json(out / "summary.json", summary)
    return rows


def _write_sessions(out: Path, args, kfset, r) -> dict:
    """The multi-session files of result ``r`` (see :func:`run_loops`); the summary's block."""
    from superlidar.io.atomic import write_bytes, write_text
    from superlidar.odometry import pose_to_tum, write_tum

    from apps.loop_closure.evaluate import ate_rmse, umeyama_se3
    from apps.loop_closure.sessions import map_ate, merged_map, ply_bytes

    cfg = args.config.sessions
    graph = r.extra["graph"]
    ses, st = kfset.sessions(), kfset.stamps()
    first = {int(s): int(np.flatnonzero(ses == s)[0]) for s in np.unique(ses)}
    R0 = t0 = None
    if r.gt is not None:
        R0, t0 = umeyama_se3(r.optimized[ses == 0, :3, 3], r.gt[ses == 0, :3, 3])
    for s in first:
        m = ses == s
        write_tum(out / f"session{s}_odometry.tum", st[m], r.odometry[m])
        write_tum(out / f"session{s}_optimized.tum", st[m], r.optimized[m])
        if r.gt is not None:       # the truth in the map's frame: map = R0^T (world - t0)
            G = r.gt[m].copy()
            G[:, :3, :3] = R0.T @ G[:, :3, :3]
            G[:, :3, 3] = (G[:, :3, 3] - t0) @ R0
            write_tum(out / f"session{s}_ground_truth.tum", st[m], G)
    lines = ["loop,query_session,query_keyframe,match_session,match_keyframe,query_index,match_index,"
             "query_stamp,match_stamp,between_sessions,tx,ty,tz,qx,qy,qz,qw,inliers,score,in_graph,"
             "chi2,gt_distance_m"]
    for li, d in enumerate(r.extra["loops"]):
        q, c = d.query, d.match
        pose = ",".join(f"{v:.6f}" for v in pose_to_tum(d.cand_T_query))
        inl = len(d.matches[0]) if d.matches is not None else ""
        dist = (f"{np.linalg.norm(r.gt[q, :3, 3] - r.gt[c, :3, 3]):.3f}" if r.gt is not None else "")
        lines.append(f"{li},{ses[q]},{q - first[int(ses[q])]},{ses[c]},{c - first[int(ses[c])]},{q},{c},"
                     f"{st[q]:.6f},{st[c]:.6f},{int(ses[q] != ses[c])},{pose},{inl},{d.score:.4f},"
                     f"{int(li not in graph.dropped)},{graph.chi2[li]:.3f},{dist}")
    write_text(out / "loops_sessions.csv", "\n".join(lines) + "\n")
    xyz, sid = merged_map(kfset, r.optimized, cfg.map_voxel)
    write_bytes(out / "map.ply", ply_bytes(xyz, sid))
    between = [li for li, d in enumerate(r.extra["loops"]) if ses[d.query] != ses[d.match]]
    block = {"method": r.method, "sessions": len(first),
             "joined": [bool(graph.joined[s]) for s in first],
             "placed_by_loop": {str(s): li for s, li in graph.placed_by.items()},
             "map_T_session": {str(s): pose_to_tum(A).tolist() for s, A in graph.map_T_session.items()},
             "loops_between_sessions": len(between),
             "loops_dropped": list(graph.dropped),
             "map": {"file": "map.ply", "points": int(len(xyz)), "voxel_m": cfg.map_voxel,
                     "per_session": {str(s): int((sid == s).sum()) for s in first}},
             "frame": "session 0's odometry frame (its first keyframe's prior)",
             "note": ("every session joined, one frame" if all(graph.joined.values()) else
                      "sessions " + ", ".join(str(s) for s, ok in sorted(graph.joined.items()) if not ok)
                      + ": no loop joins them to session 0; written in their own frames")}
    if r.gt is not None:
        opt = map_ate(r.optimized, r.gt, ses, {int(s): bool(v) for s, v in graph.joined.items()})
        block["ate"] = {str(s): {"odometry_own_alignment": ate_rmse(r.odometry[ses == s], r.gt[ses == s]),
                                 "optimized": opt[s][0], "alignment": opt[s][1],
                                 "optimized_own_alignment": ate_rmse(r.optimized[ses == s], r.gt[ses == s])}
                        for s in first}
    return block


def _print_sessions(args, r) -> None:
    """A plain line per session: joined or not, and where the ground truth is known its ATE in
    the first session's frame."""
    from apps.loop_closure.sessions import map_ate

    graph = r.extra["graph"]
    ses = np.array([int(s) for s in graph.sessions])
    ate = map_ate(r.optimized, r.gt, ses, graph.joined) if r.gt is not None else {}
    for s, ok in sorted(graph.joined.items()):
        if s == 0:
            continue
        bag = args.bags[s]
        if ok:
            print(f"session {s} ({bag}) joined to session 0 by its loops; placed by loop "
                  f"{graph.placed_by[s]} (loops_sessions.csv)"
                  + (f"; ATE in session 0's frame {ate[s][0]:.3f} m" if s in ate else ""))
        else:
            print(f"session {s} ({bag}): NO loop joins it to session 0 ({args.bags[0]}); its "
                  "trajectory is written in its own frame, not the first session's")
