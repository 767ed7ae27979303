"""`superlidar lanes`: lane detection on a drive bag (apps/lanes/replay.py does the work)."""

from __future__ import annotations

import argparse
from pathlib import Path

from apps.lanes.config import LanesConfig
from apps.lanes.replay import WEIGHTS, LanePipeline, replay_bag
from superlidar.cli.options import LANE_PRECISION_HELP, add_precision_argument
from superlidar.config import record

CONFIGS = {"lanes": LanesConfig}


def add_lanes_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="ROS1 .bag, ROS2 bag folder (sqlite3 or MCAP) or .mcap file")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--labels", default=None,
                   help="TuSimple json lines for the frames, or the simulator's <bag>.lanes.json")
    p.add_argument("--rrd", default=None, help="write a Rerun recording here")
    p.add_argument("--weights", default=None, help=f"lane model (default: {WEIGHTS.name} shipped)")
    p.add_argument("--densifier", default=None, help="views densifier weights (default: shipped)")
    p.add_argument("--topic", default=None, help="point-cloud topic (default: the only one)")
    p.add_argument("--imu-topic", default=None, help="IMU topic for the imu fusion (default: the only one)")
    p.add_argument("--previews", type=int, default=0,
                   help="write a PNG of every k-th frame (view, labels in white, detections in colour)")
    add_precision_argument(p, LANE_PRECISION_HELP)
    p.add_argument("--threads", type=int, default=2, help="torch threads")


def run_lanes(args) -> int:
    """Lane detection on a drive bag: odometry fusion -> front view -> densifier -> LaneATT."""
    import torch

    from apps.lanes import viz as lanes_viz
    from apps.lanes.tusimple import write_json_lines
    from superlidar import viz
    from superlidar.io.atomic import atomic_path, write_json

    torch.set_num_threads(max(1, args.threads))
    cfg = args.config
    fusion = cfg.fusion.checked()
    pipe = LanePipeline(args.weights, args.densifier, precision=args.precision,
                        **cfg.detect.pipeline_kwargs())
    out = Path(args.out)
    with viz.recording(args.rrd, "superlidar-lanes", lanes_viz.ROOT) as rec, \
            atomic_path(out, suffix="") as tmp:
        tmp.mkdir(parents=True)
        res = replay_bag(args.bag, pipe, args.labels, args.topic, cfg.frames, cfg.stride,
                         cfg.max_frames, rec, previews=args.previews, preview_dir=tmp,
                         prefetch=cfg.prefetch, fuse=fusion.fuse, imu_topic=args.imu_topic,
                         steady=fusion.steady, vertical=fusion.vertical)
        record(cfg, tmp)
        write_json_lines(tmp / "predictions.json", res.predictions)
        write_json_lines(tmp / "lanes_world.json", res.lanes_world)
        if res.labels:
            write_json_lines(tmp / "labels.json", res.labels)
        summary = {"bag": str(args.bag), "frames": res.frames, "seconds": round(res.seconds, 3),
                   "replay_hz": round(res.hz, 3), "steady_hz": round(res.steady_hz, 3),
                   "first_frame_s": round(res.first_frame_s, 3), "warm_up_s": round(res.warm_up_s, 3),
                   "lane_model_fps": round(res.lane_fps, 2),
                   "median_ms": {k: round(v, 2) for k, v in res.ms.items()},
                   "source": pipe.source, "precision": pipe.precision,
                   "densifier_precision": getattr(pipe.densifier, "precision", None)}
        write_json(tmp / "replay.json", summary)
        if res.scores is not None:
            write_json(tmp / "metrics.json", {**res.scores.as_dict(), "frames": res.frames,
                                              "replay_hz": round(res.hz, 3),
                                              "lane_model_fps": round(res.lane_fps, 2)})
    msg = (f"lanes: {res.frames} frames at {res.hz:.1f} Hz ({res.steady_hz:.1f} Hz after the first; "
           f"lane model {res.lane_fps:.0f} FPS in {pipe.precision}) -> {out}")
    if res.scores is not None:
        s = res.scores
        msg += f"; accuracy {s.accuracy:.4f} FDR {s.fdr:.4f} FNR {s.fnr:.4f}"
    if args.rrd:
        msg += f"; recording {args.rrd}"
    print(msg)
    return 0
