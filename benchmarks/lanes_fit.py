"""Why a lane model scores what it scores: fit, anchor coverage and batch-norm statistics.

    python benchmarks/lanes_fit.py --data /work/data/lanes [--weights W] [--views 200]

Three checks of the network alone (no refinement or visibility step; confidence 0.3, the TuSimple
metric at the model's width), each answering one question (EVALUATION.md, Lanes):

1. Over- or under-fitting? The same number of evenly spaced train and val views, scored alike.
   Train far above val: overfitting (more data or regularisation); both low: underfitting (more
   or better optimisation).
2. Can the kept anchors reach every labelled lane? The share of train / val / test lanes with at
   least one positive anchor under the training assignment (``match_anchors``): 1 minus it is
   the false-negative floor of the anchor set.
3. Are the stored batch-norm statistics the limit? The statistics re-estimated over
   ``--bn-views`` train views (a cumulative average, "precise BN"), without and with the
   training augmentation, then the val views scored again.
"""

from __future__ import annotations

import argparse
import copy
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def evenly(n: int, k: int) -> np.ndarray:
    return np.unique(np.linspace(0, n - 1, min(n, k)).round().astype(int))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="lane dataset (superlidar dataset lanes)")
    p.add_argument("--weights", default=None, help="lane model (default: weights/lanes_laneatt.pt)")
    p.add_argument("--source", default="densified-l2", help="the views the model was trained on")
    p.add_argument("--views", type=int, default=200, help="train and val views scored")
    p.add_argument("--bn-views", type=int, default=400, help="train views for the re-estimated statistics")
    p.add_argument("--conf", type=float, default=0.3)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)

    import torch

    from apps.lanes import data as D
    from apps.lanes.model import load_checkpoint, match_anchors
    from torch.optim.swa_utils import update_bn

    from apps.lanes.replay import WEIGHTS
    from apps.lanes.train import predict, score_lanes
    from superlidar.errors import InputError

    torch.set_num_threads(max(1, args.threads))
    weights = Path(args.weights) if args.weights else WEIGHTS
    model, _ = load_checkpoint(weights)
    model = model.float()
    cfg = model.cfg
    densifier = D.load_densifier(None) if args.source.startswith("densified") else None
    split_data = {s: D.load_split(args.data, s, args.source, densifier, progress=False)
                  for s in ("train", "val")}
    print(f"{weights} on {args.data} ({args.source}), confidence {args.conf}", flush=True)

    def score(m, split, idx):
        inputs, _, recs = split_data[split]
        s = score_lanes(predict(m, inputs[idx], conf_threshold=args.conf, bf16=False),
                        [recs[i] for i in idx], cfg.img_w)
        return (f"accuracy {100 * s.accuracy:.2f} %, FDR {100 * s.fdr:.2f} %, FNR {100 * s.fnr:.2f} %, "
                f"F1 {s.f1:.3f}")

    print("\n1. fit (the same number of evenly spaced views of each split)")
    idx = {split: evenly(len(split_data[split][0]), args.views) for split in split_data}
    stored = {split: score(model, split, idx[split]) for split in split_data}
    for split in split_data:
        print(f"   {split:5s} {len(idx[split])} views: {stored[split]}", flush=True)

    print("\n2. anchor coverage (lanes with at least one positive anchor)")
    t_pos, t_neg = cfg.t_pos * cfg.px_scale, cfg.t_neg * cfg.px_scale
    for split in ("train", "val", "test"):
        try:
            recs = D.lane_records(args.data, split)
        except InputError as e:                 # a dataset without this split
            print(f"   {split}: {e}")
            continue
        n_lanes, n_reached, per_lane = 0, 0, []
        for r in recs:
            lanes = [D.tusimple_to_points(l, r["h_samples"]) for l in r["lanes"]]
            t = torch.from_numpy(D.lanes_to_targets(lanes, cfg.img_h, cfg.img_w)).float()
            t = t[torch.isfinite(t[:, -2])]
            if not len(t):
                continue
            pos, _, nearest = match_anchors(model.anchor_xs.float(), t[:, :-2], t_pos, t_neg)
            counts = torch.bincount(nearest[pos], minlength=len(t))
            n_lanes += len(t)
            n_reached += int((counts > 0).sum())
            per_lane += counts.tolist()
        print(f"   {split:5s} {n_lanes} lanes: {100 * n_reached / max(n_lanes, 1):.2f} % reached, "
              f"median {np.median(per_lane):.0f} positive anchors a lane", flush=True)

    print(f"\n3. batch-norm statistics re-estimated over {args.bn_views} train views")
    print(f"   stored statistics, val: {stored['val']}")
    tin, tlanes, _ = split_data["train"]
    pick = np.random.default_rng(0).permutation(len(tin))[:args.bn_views].tolist()
    for augment in (False, True):
        m = copy.deepcopy(model)
        ds = D.LaneDataset(tin, tlanes, augment_data=augment, seed=7)
        loader = torch.utils.data.DataLoader(torch.utils.data.Subset(ds, pick), batch_size=8)
        t0 = time.perf_counter()
        with torch.no_grad():
            update_bn(loader, m)                # a cumulative average over all the batches
        how = "with" if augment else "without"
        print(f"   re-estimated {how} augmentation ({time.perf_counter() - t0:.0f} s), val: "
              f"{score(m, 'val', idx['val'])}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
