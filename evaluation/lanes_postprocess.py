"""What the steps after the lane network buy on a split of the lane dataset.

    python -m evaluation.lanes_postprocess --data LANES --split val [--weights W]

The network runs once per view (fp32 unless ``--precision``); then every variant decodes its
outputs (confidence threshold, NMS), moves the lanes onto the paint (``apps/lanes/refine.py``)
and leaves out the points the sensor cannot see (``apps/lanes/visible.py``) exactly as
``superlidar bench lanes`` does, and is scored with the TuSimple metric. One row per variant:
the shipped settings first, then one knob changed at a time (EVALUATION.md, Lanes).
"""

from __future__ import annotations

import argparse
import time
from dataclasses import replace


def main(argv=None) -> int:
    from superlidar.precision import PRECISIONS_INT8

    p = argparse.ArgumentParser(prog="python -m evaluation.lanes_postprocess",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="lane dataset (superlidar dataset lanes)")
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--weights", default=None, help="lane model (default: shipped)")
    p.add_argument("--precision", default="fp32", choices=PRECISIONS_INT8)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)

    import torch

    from evaluation.lanes import split_views
    from apps.lanes.refine import RefineConfig
    from apps.lanes.replay import LanePipeline
    from apps.lanes.train import score_lanes

    torch.set_num_threads(max(1, args.threads))
    pipe = LanePipeline(args.weights, None, None, precision=args.precision)
    inputs, recs, paints = split_views(pipe, args.data, args.split)
    t = time.perf_counter()
    outs = [pipe.network(x) for x in inputs]
    print(f"{len(inputs)} views of the {args.split} split, network {time.perf_counter() - t:.0f} s "
          f"({pipe.path.name}, {pipe.source})", flush=True)

    cfg, base, shipped_conf = pipe.model.cfg, RefineConfig(), pipe.conf

    shipped_far_end = pipe.far_end

    def score(conf=shipped_conf, nms=None, refine_cfg=base, visibility=True, far_end=shipped_far_end):
        pipe.conf, pipe.refine, pipe.visibility = conf, refine_cfg is not None, visibility
        pipe.far_end = far_end
        dets = [pipe.after_network(o, x, paint, nms, refine_cfg)
                for o, x, paint in zip(outs, inputs, paints)]
        return score_lanes(dets, recs, cfg.img_w)

    rows = [(f"as shipped: confidence {cfg.conf_threshold}, NMS {pipe.nms:g} px at 640, "
             f"far end +{shipped_far_end:g} rows, "
             f"window {base.half} px, contrast {base.min_contrast:g}, {base.min_fraction:.0%} ridge rows, "
             f"offset degree {base.degree}", {})]
    rows += [(f"confidence {c}", dict(conf=c)) for c in (0.2, 0.25, 0.35, 0.4, 0.5)
             if abs(c - cfg.conf_threshold) > 1e-9]
    rows += [(f"NMS {n} px", dict(nms=n)) for n in (45, 50, 60, 70)]
    rows += [(f"far end +{r:g} rows", dict(far_end=r)) for r in (0, 1, 2, 3)
             if abs(r - shipped_far_end) > 1e-9]
    rows += [(f"refinement window {h} px", dict(refine_cfg=replace(base, half=h))) for h in (8, 10, 16, 24)]
    rows += [(f"ridge contrast {c:g}", dict(refine_cfg=replace(base, min_contrast=c))) for c in (0.02, 0.05)]
    rows += [(f"ridge rows needed {f:.0%}", dict(refine_cfg=replace(base, min_fraction=f))) for f in (0.3, 0.5)]
    rows += [(f"offset fit of degree {d}", dict(refine_cfg=replace(base, degree=d))) for d in (0, 2)
             if d != base.degree]
    rows += [("no refinement", dict(refine_cfg=None)), ("no visibility step", dict(visibility=False))]
    print(f"{'variant':<96} {'accuracy':>9} {'FDR':>7} {'FNR':>7} {'F1':>7}")
    for name, kw in rows:
        s = score(**kw)
        print(f"{name:<96} {100 * s.accuracy:8.2f}% {100 * s.fdr:6.2f}% {100 * s.fnr:6.2f}% "
              f"{s.f1:7.4f}", flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
