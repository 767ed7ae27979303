"""Speed of the lane model on this CPU: ResNet-34 and ResNet-18 at 240x480, fp32, bf16 autocast and
the int8 backbone (``apps/lanes/quantize.py``; calibrated here on 8 synthetic lane images: the
observers' ranges set the scales, not the speed).

BatchNorm folded into the convolutions (as the replay runs it). Batch 1, like LaneATT's speed script (warm-up, then timed iterations), network + decoding + NMS
(with the confidence threshold at 0 so NMS sees every anchor: the worst case) and with the
default threshold on a synthetic lane image; the lateral refinement of four lanes drawn 4 px
beside the paint of that image (``refine_ms``). Optionally (``--bag``) the whole bag-to-lanes replay.

    python -m evaluation.speed.lanes [--threads 2] [--iters 30] [--json FILE] [--bag BAG --weights W]
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np


def time_model(backbone: str, precision: str, iters: int, warmup: int, x, conf) -> dict:
    import torch

    from apps.lanes.model import build_model, encode_input
    from apps.lanes.quantize import calibrate, quantize_model
    from apps.lanes.synthetic import draw_lane_image

    torch.manual_seed(0)
    m = build_model(backbone).fuse_for_inference().to(memory_format=torch.channels_last)
    if precision == "int8":
        rng = np.random.default_rng(1)
        views = [encode_input(*draw_lane_image(rng, 240, 480)[:2]) for _ in range(8)]
        quantize_model(m, calibrate(m, views))
    bf16 = precision == "bf16"
    xs = x.contiguous(memory_format=torch.channels_last)

    def once(decode=True):
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16):
            out = m(xs)
        if decode:
            m.decode(out, conf_threshold=conf)

    for _ in range(warmup):
        once()
    t = []
    c0 = time.process_time()
    for _ in range(iters):
        t0 = time.perf_counter()
        once()
        t.append(time.perf_counter() - t0)
    cpu = (time.process_time() - c0) / iters
    net = []
    for _ in range(max(3, iters // 3)):
        t0 = time.perf_counter()
        once(decode=False)
        net.append(time.perf_counter() - t0)
    med = float(np.median(t))
    return {"backbone": backbone, "precision": precision,
            "conf_threshold": conf, "median_ms": round(1000 * med, 2),
            "network_ms": round(1000 * float(np.median(net)), 2), "fps": round(1.0 / med, 2),
            "cpu_ms_per_frame": round(1000 * cpu, 2)}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.speed.lanes", description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--iters", type=int, default=30)
    p.add_argument("--warmup", type=int, default=5)
    p.add_argument("--json", default=None)
    p.add_argument("--bag", default=None, help="also time the replay of this bag")
    p.add_argument("--no-prefetch", action="store_true", help="replay without the prefetching thread")
    p.add_argument("--weights", default=None, help="lane weights for --bag (default: shipped)")
    p.add_argument("--max-frames", type=int, default=40)
    args = p.parse_args(argv)

    import torch

    from apps.lanes.model import encode_input
    from apps.lanes.synthetic import draw_lane_image

    torch.set_num_threads(args.threads)
    inten, depth, drawn = draw_lane_image(np.random.default_rng(0), 240, 480, n_lanes=4)
    x = torch.from_numpy(encode_input(inten, depth))[None]
    rows = []
    for backbone in ("resnet34", "resnet18"):
        for precision in ("fp32", "int8", "bf16"):
            r = time_model(backbone, precision, args.iters, args.warmup, x, conf=0.0)
            rows.append(r)
            print(f"{r['backbone']:<9} {r['precision']}: {r['median_ms']:7.1f} ms/frame "
                  f"(network {r['network_ms']:.1f} ms, CPU {r['cpu_ms_per_frame']:.0f} ms) = {r['fps']:.1f} FPS "
                  f"[{args.threads} threads, 240x480, NMS over all anchors]", flush=True)
    from apps.lanes.refine import refine_lanes

    lanes = [{"points": np.column_stack([l[:, 0] + 4.0, l[:, 1]])} for l in drawn]  # 4 px off
    t = []
    for _ in range(args.iters):
        t0 = time.perf_counter()
        refine_lanes(inten, lanes)
        t.append(time.perf_counter() - t0)
    refine_ms = round(1000 * float(np.median(t)), 2)
    print(f"lane refinement (apps/lanes/refine.py): {refine_ms:.2f} ms/frame for {len(lanes)} lanes", flush=True)
    result = {"threads": args.threads, "torch": torch.__version__, "runs": rows, "refine_ms": refine_ms,
              "loadavg_1min": float(open("/proc/loadavg").read().split()[0])}
    if args.bag:
        from apps.lanes.replay import LanePipeline, replay_bag

        pipe = LanePipeline(args.weights)
        res = replay_bag(args.bag, pipe, max_frames=args.max_frames, progress=False,
                         prefetch=not args.no_prefetch)
        result["replay"] = {"bag": args.bag, "frames": res.frames, "hz": round(res.hz, 2),
                            "prefetch": not args.no_prefetch,
                            "lane_model_fps": round(res.lane_fps, 2),
                            "median_ms": {k: round(v, 2) for k, v in res.ms.items()}}
        print(f"replay {args.bag}: {res.frames} frames at {res.hz:.2f} Hz; median ms {result['replay']['median_ms']}")
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
