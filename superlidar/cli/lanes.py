"""`superlidar lanes`: lane detection on a drive bag (apps/lanes/replay.py does the work)."""

from __future__ import annotations

import argparse
from pathlib import Path

from apps.lanes.replay import WEIGHTS, LanePipeline, replay_bag
from superlidar.cli.options import (LANE_PRECISION_HELP, add_decoding_arguments, add_fuse_arguments,
                                    add_precision_argument)


def add_lanes_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="ROS1 .bag, ROS2 bag folder (sqlite3 or MCAP) or .mcap file")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--labels", default=None,
                   help="TuSimple json lines for the frames, or the simulator's <bag>.lanes.json")
    p.add_argument("--rrd", default=None, help="write a Rerun recording here")
    p.add_argument("--weights", default=None, help=f"lane model (default: {WEIGHTS.name} shipped)")
    p.add_argument("--densifier", default=None, help="views densifier weights (default: shipped)")
    p.add_argument("--source", choices=("densified", "densified-l2", "sparse"), default=None,
                   help="what the lane model sees: the densified view (L3 or L2) or the sparse "
                        "fused view (default: what the model was fine-tuned on)")
    p.add_argument("--topic", default=None, help="point-cloud topic (default: the only one)")
    p.add_argument("--frames", type=int, default=5, help="sweeps fused into one view")
    add_fuse_arguments(p)
    p.add_argument("--stride", type=int, default=1, help="detect lanes on every k-th frame")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many frames")
    p.add_argument("--conf", type=float, default=None, help="confidence threshold (default: the model's)")
    add_decoding_arguments(p)
    p.add_argument("--previews", type=int, default=0,
                   help="write a PNG of every k-th frame (view, labels in white, detections in colour)")
    p.add_argument("--no-refine", action="store_true",
                   help="keep the lanes as the model drew them (default: moved onto the paint "
                        "ridge of the view, apps/lanes/refine.py)")
    p.add_argument("--no-visibility", action="store_true",
                   help="keep every detected point in the TuSimple output (default: the points where "
                        "the view's depth shows something nearer than the road are left out, "
                        "apps/lanes/visible.py)")
    add_precision_argument(p, LANE_PRECISION_HELP)
    p.add_argument("--threads", type=int, default=2, help="torch threads")
    p.add_argument("--no-prefetch", action="store_true",
                   help="read, register and fuse the sweeps in the main thread, one frame at a time")


def run_lanes(args) -> int:
    """Lane detection on a drive bag: odometry fusion -> front view -> densifier -> LaneATT."""
    import torch

    from apps.lanes.tusimple import write_json_lines
    from superlidar import viz
    from superlidar.io.atomic import atomic_path, write_json

    torch.set_num_threads(max(1, args.threads))
    pipe = LanePipeline(args.weights, args.densifier, args.source, precision=args.precision,
                        conf=args.conf, refine=not args.no_refine, visibility=not args.no_visibility,
                        nms=args.nms, far_end=args.far_end)
    out = Path(args.out)
    with viz.recording(args.rrd, "superlidar-lanes") as rec, atomic_path(out, suffix="") as tmp:
        tmp.mkdir(parents=True)
        res = replay_bag(args.bag, pipe, args.labels, args.topic, args.frames, args.stride,
                         args.max_frames, rec, previews=args.previews, preview_dir=tmp,
                         prefetch=not args.no_prefetch, fuse=args.fuse, imu_topic=args.imu_topic,
                         steady=args.steady, vertical=args.vertical)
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
