"""Where do our missed revisits go? Retrieval, PnP verification or the geometric check, per query.

For one simulated drive of ``superlidar bench loops`` (the same cached bag, keyframes, densifier
and vocabulary), every query keyframe that has a true revisit (an earlier keyframe within
``--radius`` m by the ground truth, outside the exclusion window) is followed through ours:

* retrieval: the bag-of-words rank of the best-ranked true place among the allowed keyframes
  (rank 1 = the top result; ours verifies the top ``top_k`` = 4, best first, until one passes);
* verification of that true place, whatever its rank (PnP-RANSAC on bearings: matches, inliers);
* the geometric check of it (ICP, PnP/ICP agreement, odometry consistency) when PnP passes;
* and what ours answered for the query (a true loop, a wrong one or none).

It prints a summary and writes the per-query rows as JSON (``--json``). Single-session only.

    python benchmarks/loops_recall.py --env garden --speed 0.73 --condition day --cache CACHE
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--env", default="garden")
    p.add_argument("--speed", type=float, default=0.73)
    p.add_argument("--condition", choices=("day", "night"), default="day")
    p.add_argument("--duration", type=float, default=90.0)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--cache", default="loop_bags", help="bag cache of `superlidar bench loops`")
    p.add_argument("--radius", type=float, default=3.0)
    p.add_argument("--exclusion", type=float, default=30.0)
    p.add_argument("--densifier", default="auto")
    p.add_argument("--vocabulary", default=None, help="default: weights/vocabulary_orb.npz")
    p.add_argument("--threads", type=int, default=1)
    p.add_argument("--reuse-keyframes", action="store_true",
                   help="the keyframes `superlidar bench loops --reuse-keyframes` (all methods) kept "
                   "in --cache, made there if missing")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)

    import cv2
    import torch

    from superlidar.sim.loop_drive import simulate_loop_drive as simulate
    from apps.loop_closure.check import check_candidate
    from apps.loop_closure.database import BowDatabase
    from apps.loop_closure.detect import DetectConfig, _allowed, _lengths, detect_ours
    from apps.loop_closure.evaluate import revisit_mask
    from apps.loop_closure.experiment import gt_at_keyframes
    from apps.loop_closure.keyframes import KeyframeConfig, build_keyframes
    from apps.loop_closure.verify import VerifyConfig, verify
    from apps.loop_closure.vocabulary import Vocabulary
    from superlidar.io import read_scans
    from superlidar.odometry import read_tum

    torch.set_num_threads(args.threads)
    cv2.setNumThreads(args.threads)
    t0 = time.time()
    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    bag, gt_path = simulate(args.env, args.seed, args.speed, args.condition, args.duration, cache)
    if args.reuse_keyframes:
        from apps.loop_closure.bench import METHODS, cached_keyframes
        from apps.loop_closure.experiment import make_baselines

        ks = cached_keyframes(bag, KeyframeConfig(densifier=args.densifier), list(METHODS),
                              make_baselines(), reuse=True)
    else:
        ks = build_keyframes([list(read_scans(bag))], KeyframeConfig(densifier=args.densifier),
                             methods=("ours",), progress=False)
    vocab = Vocabulary.load(args.vocabulary)
    gt = gt_at_keyframes(ks, [read_tum(gt_path)])[:, :3, 3]
    cfg = DetectConfig(exclusion_s=args.exclusion)
    cfg.check.max_translation = args.radius
    vcfg = VerifyConfig()
    run = detect_ours(ks, vocab, cfg, vcfg)
    answer = {d.query: d for d in run.detections if d.accepted}
    lengths = _lengths(ks)
    stamps, sessions = ks.stamps(), ks.sessions()
    has_revisit = revisit_mask(gt, stamps, sessions, args.radius, args.exclusion)  # as the metrics count
    kfs = ks.keyframes
    db = BowDatabase(vocab.size)
    rows = []
    for q, kf in enumerate(kfs):
        words, weights = vocab.bow(kf.features.desc)
        if has_revisit[q]:
            allowed = _allowed(stamps, sessions, q, args.exclusion)      # as ours queries
            true = allowed[np.linalg.norm(gt[allowed] - gt[q], axis=1) < args.radius]
            if len(true):
                s = db.scores(words, weights)
                order = allowed[np.argsort(-s[allowed], kind="stable")]
                rank = {int(j): r + 1 for r, j in enumerate(order)}
                best_true = min(true, key=lambda j: rank[int(j)])
                v = verify(kf.features, kfs[best_true].features, vcfg)
                checked, why = None, v.reason
                if v.ok:
                    T, why = check_candidate(ks, q, int(best_true), v.candidate_T_query, cfg.check,
                                             lengths, pnp=True)
                    checked = T is not None
                d = answer.get(q)
                got = "none" if d is None else ("true" if np.linalg.norm(gt[d.match] - gt[q]) < args.radius
                                               else "wrong")
                rows.append({"query": q, "allowed": int(len(allowed)), "true_places": int(len(true)),
                             "best_true": int(best_true), "rank": rank[int(best_true)],
                             "bow_score": float(s[best_true]), "bow_top": float(s[order[0]]),
                             "matches": len(v.matches),
                             "inliers": int(v.n_inliers), "pnp_ok": bool(v.ok), "checked": checked,
                             "reason": why, "ours": got,
                             "gt_distance": float(np.linalg.norm(gt[best_true] - gt[q]))})
        db.add(words, weights, kf.stamp)
    n = len(rows)
    ranks = np.array([r["rank"] for r in rows])
    pnp = np.array([r["pnp_ok"] for r in rows], bool)
    chk = np.array([bool(r["checked"]) for r in rows], bool)
    found = np.array([r["ours"] == "true" for r in rows], bool)
    print(f"{args.env} {args.condition} {args.speed} m/s: {len(kfs)} keyframes, {n} queries with a "
          f"true revisit ({time.time() - t0:.0f} s)")
    if n:
        print(f"  ours found a true loop for {found.sum()} ({100 * found.mean():.0f} %)")
        for k in (1, 2, 4, 10):
            print(f"  a true place in the bag-of-words top {k:>2}: {(ranks <= k).sum():>3} "
                  f"({100 * (ranks <= k).mean():.0f} %)")
        print(f"  the best-ranked true place, verified whatever its rank: PnP passes {pnp.sum()} "
              f"({100 * pnp.mean():.0f} %), and the geometric check {chk.sum()} ({100 * chk.mean():.0f} %)")
        inl = np.array([r["inliers"] for r in rows])
        mat = np.array([r["matches"] for r in rows])
        print(f"  its matches median {np.median(mat):.0f}, PnP inliers median {np.median(inl):.0f} "
              f"(needed {vcfg.min_inliers} and {100 * vcfg.min_inlier_ratio:.0f} % of the matches)")
    if args.json:
        Path(args.json).write_text(json.dumps({"args": vars(args), "rows": rows}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
