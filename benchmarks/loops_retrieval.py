"""How well the bag-of-words lookup alone finds revisits: the rank of the first true keyframe.

``python benchmarks/loops_retrieval.py CACHE [--envs atrium,garden,plaza] [--speeds 0.73]
[--vocabulary A.npz B.npz ...] [--ranking single|sequence|both]``

``CACHE``: the folder ``superlidar bench loops --cache`` keeps its bags, ground truth and keyframes
in (the newest keyframe pickle of each bag is read). For every query that has a revisit (an earlier
keyframe within ``--radius`` m of it in the ground truth, outside the 30 s exclusion window; for
day-night, a day keyframe for each night query), the database is queried online exactly as
``detect_ours`` does (keyframes inserted in time order) and the rank of the first true keyframe
among the candidates is recorded. Printed per vocabulary and run: queries with a revisit, and the
share whose true place is ranked 1st, in the first 3, 6 and 10 (recall@k), and the candidates a
query verifies when verification stops at the first true one (its rank, else ``--verify-k``).
No verification, no geometric check: this isolates the retrieval.
"""

from __future__ import annotations

import argparse
import pickle
import sys
from pathlib import Path

import numpy as np


def newest_keyframes(cache: Path, stem: str) -> Path:
    found = sorted(cache.glob(f"{stem}.keyframes-*.pkl"), key=lambda p: p.stat().st_mtime)
    if not found:
        raise SystemExit(f"no keyframes for {stem} in {cache} (run superlidar bench loops --cache {cache})")
    return found[-1]


def load_run(cache: Path, env: str, speed: float, cond: str, seed: int, duration: int):
    from superlidar.odometry import read_tum

    stem = f"{env}_s{seed}_{speed:.2f}_{cond}_{duration}_back"
    with open(newest_keyframes(cache, stem), "rb") as f:
        ks = pickle.load(f)
    return ks, read_tum(cache / f"{stem}.gt.tum")


def ranks(vocab, feats, stamps, sessions, pos, radius, exclusion_s, queries, cross_only, top,
          sequence=False):
    """Rank (1-based, 0 = not in the first ``top``) of the first true keyframe for each query with a
    revisit, in insertion order as ``detect_ours`` queries (``sequence``: ranked by
    ``BowDatabase.ranking_scores``, as ``DetectConfig.sequence`` does)."""
    from apps.loop_closure.database import BowDatabase

    db = BowDatabase(vocab.size)
    out = []
    for q in range(len(feats)):
        words, weights = vocab.bow(feats[q].desc)
        ranked = db.ranking_scores(words, weights, int(sessions[q]), sequence)
        if queries[q]:
            prev = np.arange(q)
            allowed = (sessions[prev] != sessions[q]) if cross_only else (
                (sessions[prev] != sessions[q]) | (np.abs(stamps[prev] - stamps[q]) >= exclusion_s))
            true = prev[allowed & (np.linalg.norm(pos[prev] - pos[q], axis=1) < radius)]
            if len(true):
                cands = db.query(words, weights, stamps[q], exclusion_s=exclusion_s, min_score=0.015,
                                 top_k=top, session=int(sessions[q]), other_sessions_only=cross_only,
                                 scores=ranked)
                hit = [i + 1 for i, c in enumerate(cands) if c.index in set(true.tolist())]
                out.append(hit[0] if hit else 0)
        db.add(words, weights, stamps[q], session=int(sessions[q]))
    return np.array(out, int)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("cache", type=Path)
    ap.add_argument("--envs", default="atrium,garden,plaza")
    ap.add_argument("--speeds", default="0.73")
    ap.add_argument("--conditions", default="day,night,day-night")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--duration", type=int, default=90)
    ap.add_argument("--radius", type=float, default=3.0)
    ap.add_argument("--exclusion", type=float, default=30.0)
    ap.add_argument("--verify-k", type=int, default=10)
    ap.add_argument("--vocabulary", nargs="+", default=[None], help="vocabulary files (default: the shipped one)")
    ap.add_argument("--ranking", choices=("single", "sequence", "both"), default="both",
                    help="rank by the query's scores alone, by database.sequence_scores (the detector's "
                         "default), or print both")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from apps.loop_closure.experiment import gt_at_keyframes
    from apps.loop_closure.vocabulary import Vocabulary

    rankings = ["single", "sequence"] if args.ranking == "both" else [args.ranking]
    vocabs = [(f"{Path(v or 'shipped').name} ({r})", Vocabulary.load(v), r == "sequence")
              for v in args.vocabulary for r in rankings]
    top = max(10, args.verify_k)
    totals = {name: [] for name, _, _ in vocabs}
    print("| vocabulary | run | revisits | @1 | @3 | @6 | @10 | candidates verified per revisit |")
    print("| --- | --- | --- | --- | --- | --- | --- | --- |")
    for env in args.envs.split(","):
        for speed in (float(s) for s in args.speeds.split(",")):
            runs = {c: load_run(args.cache, env, speed, c, args.seed, args.duration) for c in ("day", "night")}
            for cond in args.conditions.split(","):
                parts = [runs["day"], runs["night"]] if cond == "day-night" else [runs[cond]]
                kfs = [k for ks, _ in parts for k in ks.keyframes]
                sessions = np.concatenate([np.full(len(ks.keyframes), i) for i, (ks, _) in enumerate(parts)])
                stamps = np.array([k.stamp for k in kfs])
                pos = np.concatenate([gt_at_keyframes(ks, [g])[:, :3, 3] for ks, g in parts])
                queries = sessions == sessions.max()
                feats = [k.features for k in kfs]
                for name, voc, seq in vocabs:
                    r = ranks(voc, feats, stamps, sessions, pos, args.radius, args.exclusion, queries,
                              cond == "day-night", top, seq)
                    totals[name].append(r)
                    cost = np.where((r > 0) & (r <= args.verify_k), r, args.verify_k)
                    at = lambda k: 100.0 * np.mean((r > 0) & (r <= k)) if len(r) else float("nan")
                    print(f"| {name} | {env} {speed} {cond} | {len(r)} | {at(1):.0f} | {at(3):.0f} | "
                          f"{at(6):.0f} | {at(10):.0f} | {cost.mean():.2f} |", flush=True)
    for name, rs in totals.items():
        r = np.concatenate(rs)
        cost = np.where((r > 0) & (r <= args.verify_k), r, args.verify_k)
        at = lambda k: 100.0 * np.mean((r > 0) & (r <= k))
        print(f"| {name} | all | {len(r)} | {at(1):.1f} | {at(3):.1f} | {at(6):.1f} | {at(10):.1f} | "
              f"{cost.mean():.2f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
