"""The views densifier on the lane dataset's street drives: moving, KISS-ICP-fused 5-sweep front
views against the exact dense view ray cast at the true pose (issue 4, in motion, on streets no
densifier was trained on).

    python benchmarks/views_on_lane_drives.py --data /work/data/lanes [--split test]

Scores the densified L2 the lane dataset stores (made by the shipped views densifier when the set
was built or refreshed: ``superlidar dataset lanes [--redensify]``), IP-basic (fast) on the same
sparse input, and the sparse input itself, with the masked protocol of ``superlidar bench
densify`` (pixels with a ground-truth return, ``evaluation.metrics.score``); and the compensated
L3 against the true reflectance. Rows per condition (day, night).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="lane dataset (superlidar dataset lanes)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--json", default=None, help="also write the results here")
    args = p.parse_args(argv)

    import evaluation.metrics as M
    from apps.lanes.data import read_manifest
    from densifier.baselines import ip_basic
    from superlidar.errors import InputError

    root = Path(args.data)
    try:
        samples = [s for s in read_manifest(root).get("samples", []) if s.get("split") == args.split]
        if not samples:
            raise InputError(f"no samples in split {args.split!r}")
        scores: dict = {}
        for s in samples:
            try:
                z = np.load(root / s["path"])
                gt, valid = z["dense_intensity"], z["dense_depth"] > 0
                sparse, depth = z["fused_5_intensity"], z["fused_5_depth"]
                l2, l3, refl = z["densified_raw_intensity"], z["densified_intensity"], z["reflectance"]
            except (OSError, KeyError, ValueError) as exc:
                raise InputError(f"{s['path']}: {exc}") from None
            if not valid.any():
                continue
            filled = ip_basic(sparse, depth, wrap=False, mode="fast")[0]
            view = {"sparse": M.score(np.asarray(sparse, np.float32), gt, valid),
                    "ip_fast": M.score(np.asarray(filled, np.float32), gt, valid),
                    "ours": M.score(np.asarray(l2, np.float32), gt, valid)}
            if (refl > 0).any():
                view["ours_l3_refl"] = M.score(np.asarray(l3, np.float32), refl, refl > 0)
            for group in ("all", s.get("condition", "?")):   # each view scored once, in both rows
                for key, sc in view.items():
                    scores.setdefault(group, {}).setdefault(key, []).append(sc)
    except InputError as exc:
        print(f"views_on_lane_drives: error: {exc}", file=sys.stderr)
        return 2
    speeds = [float(s["speed"]) for s in samples if "speed" in s]
    print(f"{args.split} split of {root}: {len(samples)} front views, "
          f"{min(speeds):.2f}-{max(speeds):.2f} m/s" if speeds else "")
    print(f"{'rows':<6} {'method':<34} {'PSNR':>7} {'SSIM':>6} {'RMSE':>7} {'MAE':>7} views")
    names = {"sparse": "sparse input (no fill)", "ip_fast": "IP-basic (fast)",
             "ours": "ours, L2 vs dense intensity", "ours_l3_refl": "ours, L3 vs reflectance"}
    out = {"data": str(root), "split": args.split, "rows": []}
    for group, g in scores.items():
        for key, vals in g.items():
            m = M.mean_scores(vals)["masked"]
            print(f"{group:<6} {names[key]:<34} {m['psnr']:7.2f} {m['ssim']:6.3f} {m['rmse']:7.4f} "
                  f"{m['mae']:7.4f} {len(vals):5d}")
            out["rows"].append({"rows": group, "method": key, "n": len(vals), **m})
    if args.json:
        from superlidar.io.atomic import write_json

        write_json(args.json, out)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
