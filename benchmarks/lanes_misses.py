"""Where the lane pipeline misses lanes: each labelled lane it fails, by why, and along its length.

    python benchmarks/lanes_misses.py --data /work/data/lanes --split val [--weights W]

The whole pipeline runs as ``superlidar bench lanes --data`` runs it (network, NMS, the
refinement onto the paint, the visibility step; ``--precision`` as there), then every labelled
lane that fails TuSimple's rule (85 % of its points within 20 px / cos(angle) at 1280 px, 7.5 px
at 480) is put in one class by the detection nearest it (the smallest median |x offset| over
their common rows):

- ``absent``: no detection with 3 common rows within 3 tolerances (median): the model missed it;
- ``off the line``: a near detection whose failed rows are mostly drawn beside the lane;
- ``short``: a near detection whose failed rows are mostly rows it leaves out (it ends early or
  its points there were marked hidden).

For the near misses, the rows are then cut into fifths of each lane's labelled extent (the first
fifth is its far end, near the horizon) and the share of their drawn points beyond the tolerance
is given per fifth, and every labelled lane's miss rate by its angle from the vertical (TuSimple's
angle: of x fitted on y; the lanes beside the road's own enter the view low and nearly level).
Unmatched detections are split into those beside a labelled lane (a near
miss counts once as a missed and once as a false lane) and spurious ones (EVALUATION.md, Lanes).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def median_offset(pred: np.ndarray, gt: np.ndarray) -> float:
    """Median |x offset| over the rows both hold (inf with fewer than 3)."""
    common = (gt >= 0) & (pred >= 0)
    return float(np.median(np.abs(pred[common] - gt[common]))) if common.sum() >= 3 else np.inf


ANGLE_BINS = (0, 20, 40, 55, 70, 90)   # degrees from the vertical


def classify(preds: list[np.ndarray], gts: list[np.ndarray], h_samples: np.ndarray, width: int,
             counts: dict, fifths: np.ndarray, by_angle: np.ndarray | None = None) -> None:
    """Add one image's lanes to ``counts``, its near misses' rows to ``fifths`` ((5, 2): points
    drawn, points beyond the tolerance) and its lanes to ``by_angle`` ((len(ANGLE_BINS) - 1, 2):
    lanes, lanes missed)."""
    from apps.lanes.tusimple import PT_THRESH, get_angle, lane_threshold, line_accuracy, pixel_threshold

    used = set()
    for g in gts:
        tol = lane_threshold(g, h_samples, width)
        accs = [line_accuracy(p, g, tol) for p in preds]
        matched = bool(accs) and max(accs) >= PT_THRESH
        if by_angle is not None:
            a = np.degrees(abs(get_angle(g, h_samples)))
            k = min(int(np.searchsorted(ANGLE_BINS, a, side="right")) - 1, len(ANGLE_BINS) - 2)
            by_angle[k] += (1, not matched)
        if matched:
            counts["matched"] += 1
            used.add(int(np.argmax(accs)))
            continue
        offsets = [median_offset(p, g) for p in preds]
        if not offsets or min(offsets) >= 3 * tol:
            counts["absent"] += 1
            continue
        near = int(np.argmin(offsets))
        used.add(near)
        p, seen = preds[near], g >= 0
        drawn = seen & (p >= 0)
        off = drawn & (np.abs(p - g) >= tol)
        counts["short" if (seen & (p < 0)).sum() > off.sum() else "off the line"] += 1
        rows = np.flatnonzero(seen)
        part = np.minimum(((rows - rows[0]) / max(rows[-1] - rows[0], 1) * 5).astype(int), 4)
        np.add.at(fifths[:, 0], part, drawn[rows])
        np.add.at(fifths[:, 1], part, off[rows])
    for i, p in enumerate(preds):
        if i in used:
            continue
        beside = any(median_offset(p, g) < 3 * pixel_threshold(width) for g in gts)
        counts["false, beside a lane" if beside else "false, spurious"] += 1


def main(argv=None) -> int:
    from superlidar.precision import PRECISIONS_INT8

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="lane dataset (superlidar dataset lanes)")
    p.add_argument("--split", default="val", choices=("train", "val", "test"))
    p.add_argument("--weights", default=None, help="lane model (default: shipped)")
    p.add_argument("--precision", default="auto", choices=PRECISIONS_INT8)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)

    import torch

    from apps.lanes import data as D
    from apps.lanes.bench import split_views
    from apps.lanes.replay import LanePipeline
    from apps.lanes.tusimple import detection_to_tusimple, labelled_span

    torch.set_num_threads(max(1, args.threads))
    D.lane_records(args.data, args.split)          # a missing dataset or split said before the model loads
    pipe = LanePipeline(args.weights, None, None, precision=args.precision)
    inputs, recs, paints = split_views(pipe, args.data, args.split)
    width = pipe.model.cfg.img_w
    counts = dict.fromkeys(("matched", "absent", "off the line", "short", "false, beside a lane",
                            "false, spurious"), 0)
    fifths = np.zeros((5, 2))
    by_angle = np.zeros((len(ANGLE_BINS) - 1, 2))
    for x, paint, rec in zip(inputs, paints, recs):
        lanes, _ = pipe.detect_encoded(x, paint)
        span = labelled_span(rec)
        hs = np.asarray(rec["h_samples"], np.float64)[span]
        preds = [np.asarray(detection_to_tusimple(l, rec["h_samples"], width))[span] for l in lanes]
        classify([q for q in preds if (q >= 0).any()], [np.asarray(g, np.float64)[span] for g in rec["lanes"]],
                 hs, width, counts, fifths, by_angle)
    total = sum(v for k, v in counts.items() if not k.startswith("false"))
    print(f"{args.split} split, {len(recs)} views, {total} labelled lanes ({pipe.path.name}, {pipe.precision})")
    for k, v in counts.items():
        print(f"  {k:<22} {v:5d}" + ("" if k.startswith("false") else f"  {100 * v / max(total, 1):5.1f} %"))
    print("near misses, their drawn points beyond the tolerance by fifth of the lane (far end first):")
    for i, (n, bad) in enumerate(fifths):
        print(f"  fifth {i + 1}: {int(n):5d} points, {100 * bad / max(n, 1):5.1f} % beyond")
    print("labelled lanes by angle from the vertical:")
    for lo, hi, (n, missed) in zip(ANGLE_BINS[:-1], ANGLE_BINS[1:], by_angle):
        print(f"  {lo:2d}-{hi:2d} deg: {int(n):5d} lanes, {100 * missed / max(n, 1):5.1f} % missed")
    return 0


def cli(argv=None) -> int:
    """:func:`main`, bad input as one line on stderr and exit status 2 (as ``superlidar`` does)."""
    from superlidar.errors import InputError

    try:
        return main(argv)
    except InputError as exc:
        print(f"lanes_misses: error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(cli())
