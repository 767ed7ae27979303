"""How visible is the lane paint in each image a lane model could be given?

``python benchmarks/lanes_visibility.py --data LANES [--split test] [--figure PNG] [--json FILE]``

For every labelled lane point of a lane dataset split (TuSimple x at each h_sample row), in each
stored view of the sample (``fused_5``: the 5-sweep input, returns only; ``densified``: the
densifier's compensated L3, what the shipped lane model sees; ``densified-l2``: its L2; ``dense``: the 500-sweep ground truth; ``reflectance``: the true surface
reflectance), compare the intensity on the line (the brightest pixel within +-1 px of the label)
with the asphalt beside it (the median of the pixels 8-12 px left and right on the same row):

- ``coverage``: share of label points with an image value there (for ``fused_5``, a return
  within +-1 px; the other views are dense);
- ``visible``: share of the covered points where line - asphalt > ``--min-contrast`` (default 0.05
  of the [0, 1] intensity scale);
- ``contrast``: the median of line - asphalt over the covered points, and ``ratio`` the median of
  line / asphalt (where the asphalt is > 0.01).

A lane model can only place a lane within TuSimple's 7.5 px where the paint shows (or where the
road's layout implies it). An ``ip-basic`` row scores IP-basic (fast) run on the same 5-sweep
input, for comparison, and with ``--densifier W`` rows ``other`` / ``other-l2`` the L3 / L2 of
the views-densifier weights ``W`` run on it (to check new weights before rebuilding the lane
dataset). The figure stacks the views of one sample, each as it is and with its labels in red.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

VIEWS = (("fused_5", "fused_5_intensity"), ("densified", "densified_intensity"),
         ("densified-l2", "densified_raw_intensity"), ("dense", "dense_intensity"),
         ("reflectance", "reflectance"))


def line_vs_asphalt(img: np.ndarray, x: float, y: int, valid: np.ndarray | None):
    """(line, asphalt) intensities at label point (x, y), or None where not measurable."""
    H, W = img.shape
    c = int(round(x))
    if not (12 <= c < W - 12 and 0 <= y < H):
        return None
    on = slice(c - 1, c + 2)
    if valid is not None and not valid[y, on].any():
        return None
    line = float(np.max(np.where(valid[y, on], img[y, on], -np.inf)) if valid is not None
                 else np.max(img[y, on]))
    side = np.r_[np.arange(c - 12, c - 7), np.arange(c + 8, c + 13)]
    if valid is not None:
        side = side[valid[y, side]]
        if len(side) < 2:
            return line, None
    return line, float(np.median(img[y, side]))


def split_records(data: Path, split: str) -> tuple[list[dict], dict[str, Path]]:
    """The split's label records and each labelled sample's npz path."""
    from apps.lanes import data as D

    samples = D.read_manifest(data)["samples"]
    return D.lane_records(data, split), {s["id"]: data / s["path"] for s in samples}


def measure(data: Path, split: str, min_contrast: float, densifier_path: str | None = None) -> dict:
    from apps.lanes import data as D
    from densifier.baselines.ip_basic import ip_basic

    recs, path_of = split_records(data, split)
    other = D.load_densifier(densifier_path) if densifier_path else None
    extra = ["ip-basic"] + (["other", "other-l2"] if other is not None else [])
    acc = {name: {"points": 0, "covered": 0, "visible": 0, "diffs": [], "ratios": []}
           for name in [v[0] for v in VIEWS] + extra}
    for r in recs:
        with np.load(path_of[r["raw_file"]]) as z:
            imgs = {name: np.nan_to_num(z[key].astype(np.float32)) for name, key in VIEWS if key in z.files}
            ret = z["fused_5_depth"] > 0 if "fused_5_depth" in z.files else None
            if ret is not None:   # the classical fill of the same input, for comparison
                imgs["ip-basic"] = ip_basic(imgs["fused_5"], z["fused_5_depth"])[0]
            if other is not None:  # other views-densifier weights, run on the same input
                d = other.densify(imgs["fused_5"], z["fused_5_depth"])
                imgs["other"], imgs["other-l2"] = d.intensity, d.raw_intensity
        for lane in r["lanes"]:
            for x, y in zip(lane, r["h_samples"]):
                if x < 0:
                    continue
                for name, img in imgs.items():
                    a = acc[name]
                    a["points"] += 1
                    got = line_vs_asphalt(img, x, int(y), ret if name == "fused_5" else None)
                    if got is None or got[1] is None:
                        continue
                    a["covered"] += 1
                    d = got[0] - got[1]
                    a["diffs"].append(d)
                    if got[1] > 0.01:
                        a["ratios"].append(got[0] / got[1])
                    a["visible"] += int(d > min_contrast)
    rows = []
    for name, a in acc.items():
        if not a["points"]:
            continue
        rows.append({"view": name, "points": a["points"], "coverage": a["covered"] / a["points"],
                     "visible": a["visible"] / max(1, a["covered"]),
                     "contrast": float(np.median(a["diffs"])) if a["diffs"] else float("nan"),
                     "ratio": float(np.median(a["ratios"])) if a["ratios"] else float("nan")})
    return {"data": str(data), "split": split, "images": len(recs), "min_contrast": min_contrast,
            "rows": rows}


def figure(data: Path, split: str, out: Path, sample: str | None) -> str:
    import cv2

    from superlidar.io.atomic import atomic_path

    recs, path_of = split_records(data, split)
    r = next((x for x in recs if x["raw_file"] == sample), None) if sample else recs[0]
    if r is None:
        raise SystemExit(f"lanes_visibility: no sample {sample!r} in the {split} split")
    tiles = []
    with np.load(path_of[r["raw_file"]]) as z:
        for name, key in VIEWS:
            if key not in z.files:
                continue
            im = np.clip(np.nan_to_num(z[key].astype(np.float32)), 0, 1)
            im = (255 * im / max(1e-6, float(np.percentile(im, 99.5)))).clip(0, 255).astype(np.uint8)
            im = cv2.cvtColor(im, cv2.COLOR_GRAY2BGR)
            marked = im.copy()
            for lane in r["lanes"]:
                for x, y in zip(lane, r["h_samples"]):
                    if x >= 0:
                        cv2.circle(marked, (int(round(x)), int(y)), 1, (0, 0, 255), -1)
            cv2.putText(im, f"{r['raw_file']}: {name}", (5, 15), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                        (0, 255, 255), 1)
            tiles.append(np.hstack([im, marked]))
    with atomic_path(out, suffix=".png") as tmp:
        cv2.imwrite(str(tmp), np.vstack(tiles))
    return r["raw_file"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--data", type=Path, required=True, help="lane dataset (superlidar dataset lanes)")
    ap.add_argument("--split", default="test")
    ap.add_argument("--min-contrast", type=float, default=0.05)
    ap.add_argument("--figure", type=Path, default=None, help="write the views of one sample here")
    ap.add_argument("--sample", default=None, help="sample id for --figure (default: the first)")
    ap.add_argument("--densifier", default=None,
                    help="also score these views-densifier weights, run on the 5-sweep input")
    ap.add_argument("--json", type=Path, default=None)
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    if not (args.data / "manifest.json").exists():
        print(f"lanes_visibility: no lane dataset at {args.data} (no manifest.json)", file=sys.stderr)
        return 2
    res = measure(args.data, args.split, args.min_contrast, args.densifier)
    print(f"{res['split']} split of {res['data']}: {res['images']} images; line vs asphalt 8-12 px beside it")
    print("| view | label points | coverage | visible (> %.2f) | median line - asphalt | median line / asphalt |"
          % args.min_contrast)
    print("| --- | --- | --- | --- | --- | --- |")
    for r in res["rows"]:
        print(f"| {r['view']} | {r['points']} | {100 * r['coverage']:.1f} % | {100 * r['visible']:.1f} % "
              f"| {r['contrast']:+.3f} | {r['ratio']:.2f} |")
    if args.figure:
        print(f"figure: {args.figure} ({figure(args.data, args.split, args.figure, args.sample)})")
    if args.json:
        from superlidar.io.atomic import write_json

        write_json(args.json, res)
    return 0


if __name__ == "__main__":
    sys.exit(main())
