"""What the steps after the lane network buy on a split of the lane dataset.

    python benchmarks/lanes_postprocess.py --data /work/data/lanes --split val [--weights W]

The network runs once per view (fp32 unless ``--precision``); then every variant decodes its
outputs (confidence threshold, NMS), moves the lanes onto the paint (``apps/lanes/refine.py``)
and leaves out the points the sensor cannot see (``apps/lanes/visible.py``) exactly as
``superlidar bench lanes`` does, and is scored with the TuSimple metric. One row per variant:
the shipped settings first, then one knob changed at a time (EVALUATION.md, Lanes).
"""

from __future__ import annotations

import argparse
import sys
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="lane dataset (superlidar dataset lanes)")
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--weights", default=None, help="lane model (default: shipped)")
    p.add_argument("--precision", default="fp32", choices=("auto", "bf16", "fp32"))
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)

    import torch

    from apps.lanes import data as D
    from apps.lanes.model import DEPTH_SCALE
    from apps.lanes.refine import RefineConfig, refine_lanes
    from apps.lanes.replay import LanePipeline
    from apps.lanes.train import raw_outputs, score_lanes
    from apps.lanes.visible import mark_visible
    from superlidar.precision import use_bf16

    torch.set_num_threads(max(1, args.threads))
    pipe = LanePipeline(args.weights, None, None, bf16=use_bf16(args.precision))
    model = pipe.model
    inputs, _, recs = D.load_split(args.data, args.split, pipe.source, pipe.densifier)
    paints = [np.clip(np.nan_to_num(np.asarray(x[0], np.float32)), 0.0, 1.0) for x in
              D.load_split(args.data, args.split, "densified", pipe.densifier)[0]]
    t = time.perf_counter()
    outs = raw_outputs(model, inputs, batch=1, bf16=pipe.bf16)
    print(f"{len(inputs)} views of the {args.split} split, network {time.perf_counter() - t:.0f} s "
          f"({pipe.path.name}, {pipe.source})", flush=True)

    cfg, base = model.cfg, RefineConfig()

    def score(conf=None, nms=None, refine: RefineConfig | None = base, visibility=True):
        dets = []
        for o, x, paint in zip(outs, inputs, paints):
            lanes = model.decode(o, conf_threshold=conf, nms_thres=nms)[0]
            if refine is not None:
                lanes = refine_lanes(paint, lanes, refine)
            if visibility:
                lanes = mark_visible(lanes, np.asarray(x[1], np.float32) * DEPTH_SCALE, pipe.rig)
            dets.append(lanes)
        return score_lanes(dets, recs, cfg.img_w)

    rows = [(f"as shipped: confidence {cfg.conf_threshold}, NMS {cfg.nms_thres:g} px at 640, "
             f"window {base.half} px, {base.min_fraction:.0%} ridge rows", {})]
    rows += [(f"confidence {c}", dict(conf=c)) for c in (0.2, 0.25, 0.35, 0.4, 0.5)
             if abs(c - cfg.conf_threshold) > 1e-9]
    rows += [(f"NMS {n} px", dict(nms=n)) for n in (30, 60, 80)]
    rows += [(f"ridge rows needed {f:.0%}", dict(refine=replace(base, min_fraction=f))) for f in (0.2, 0.3, 0.5)]
    rows += [("ridge fit of degree 1", dict(refine=replace(base, degree=1))),
             ("no refinement", dict(refine=None)), ("no visibility step", dict(visibility=False))]
    print(f"{'variant':<72} {'accuracy':>9} {'FDR':>7} {'FNR':>7} {'F1':>7}")
    for name, kw in rows:
        s = score(**kw)
        print(f"{name:<72} {100 * s.accuracy:8.2f}% {100 * s.fdr:6.2f}% {100 * s.fnr:6.2f}% "
              f"{s.f1:7.4f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
