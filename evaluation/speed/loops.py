"""Per-query time of each loop-closure method's stages on fixed data (the paper's speed column).

``python -m evaluation.speed.loops [--threads 2] [--database 200] [--repeats 20] [--json FILE]``

Data: panoramas of textured synthetic rooms (``apps.loop_closure.synthetic``), 1380 x 240, the
same size as a MID-360 keyframe; a database of ``--database`` keyframes. Times (median ms):
ORB extraction, BoW (quantise + inverted-index query), verification of one true candidate
(matching + PnP-RANSAC + refinement), and ISC / IRIS / Scan Context description plus a
brute-force search over the database. A whole query as ``superlidar bench loops`` times it
(``query_ms``: ORB, the BoW lookup, and :func:`apps.loop_closure.detect.detect_ours`' verification of
the ``verify_k`` best candidates, two at a time, in score order until one passes) is timed twice:
``loop`` (the database holds the place) and ``no_loop`` (it holds only other rooms, so every
candidate is verified and rejected: most keyframes of a drive). The keyframe's densification (the
shipped panorama network on a sparse 5-sweep-like panorama, ``--densifier``) is timed apart
(``densify_ms``), as ISC's query (description + search) is the baseline of the same run. The matching's nearest neighbours alone (each query's
two nearest candidates, each candidate's nearest query) are also timed on 40 random shapes of
800-1000 descriptors (``match_ms``: the numpy Hamming matrix and its argmins, and the one-pass
Numba kernel the verification runs), a new pair each time. Threads of OpenCV / BLAS are limited to ``--threads``
(run it under ``taskset -c 0,1`` for a strict 2-core figure).
"""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path


def matching_shapes(rng, n: int = 40) -> dict:
    """Median ms of the matching's nearest neighbours over ``n`` random shapes (a new pair each
    time): the numpy distance matrix with its argmins (the earlier way) and the one-pass kernel."""
    import numpy as np
    from apps.loop_closure.hamming import hamming_matrix, nearest_two

    def numpy_way(a, b):
        D = hamming_matrix(a, b)
        rows = np.arange(len(a))
        best = D.argmin(1)
        E = D.copy()
        E[rows, best] = np.iinfo(D.dtype).max
        return best, D[rows, best], E.min(1), np.ascontiguousarray(D.T).argmin(1)

    ways = {"numpy_matrix": numpy_way, "one_pass": nearest_two}
    times = {k: [] for k in ways}
    nearest_two(*(rng.integers(0, 256, (4, 32), dtype=np.uint8) for _ in range(2)))   # compiled
    for i in range(n):
        a, b = (rng.integers(0, 256, (int(rng.integers(800, 1001)), 32), dtype=np.uint8) for _ in range(2))
        ref = None
        for k, fn in ways.items():
            t = time.perf_counter()
            got = fn(a, b)
            times[k].append(1e3 * (time.perf_counter() - t))
            assert ref is None or all(np.array_equal(x, y) for x, y in zip(got, ref)), k
            ref = got
    return {k: float(np.median(v[5:])) for k, v in times.items()}


def query_times(voc, ex, room, imgs, feats, args, med) -> dict:
    """Median ms of a whole query of ours (module docstring) with and without the place in the
    database, and how many candidates each verified."""
    import numpy as np

    from apps.loop_closure.database import BowDatabase
    from apps.loop_closure.detect import DetectConfig, _verified, _verifier_pool
    from apps.loop_closure.synthetic import BoxRoom, pose
    from apps.loop_closure.verify import VerifyConfig

    cfg, vcfg = DetectConfig(), VerifyConfig(guided=not args.no_guided)
    rng = np.random.default_rng(1)
    others = [ex.extract(*BoxRoom(seed=100 + k).render(pose(*rng.uniform(-2, 2, 2), 0, rng.uniform(-180, 180))))
              for k in range(cfg.verify_k)]
    out, seen = {}, {}
    with _verifier_pool(cfg.verify_threads) as pool:
        # the query is imgs[1]; the loop database holds the other views of its room, not itself
        for name, base in (("loop", feats[:1] + feats[2:]), ("no_loop", others)):
            db = BowDatabase(voc.size)
            for i in range(args.database):
                db.add(*voc.bow(base[i % len(base)].desc), stamp=float(i))

            def query():
                f = ex.extract(*imgs[1])
                words, weights = voc.bow(f.desc)
                ranked = db.ranking_scores(words, weights, 0, cfg.sequence)
                cands = db.query(words, weights, 1e9, exclusion_s=cfg.exclusion_s,
                                 min_score=cfg.min_bow_score, top_k=max(cfg.top_k, cfg.verify_k),
                                 scores=ranked)[: cfg.verify_k]
                n = 0
                for v in _verified(pool, cfg.verify_threads, f, [base[c.index % len(base)] for c in cands], vcfg):
                    n += 1
                    if v.ok:
                        break
                seen[name] = n

            out[f"query_ms_{name}"] = med(query, f"query_ms_{name}")
            if args.profile:                     # this thread's share: ORB, BoW, its verifications
                import cProfile
                import pstats

                prof = cProfile.Profile()
                prof.runcall(lambda: [query() for _ in range(args.repeats)])
                print(f"profile of {args.repeats} queries ({name}), this thread:")
                pstats.Stats(prof).sort_stats("tottime").print_stats(8)
            out[f"candidates_verified_{name}"] = seen[name]
    return out


def densify_time(room, kind: str, med) -> tuple[float, str]:
    """Median ms of one keyframe's densification (``kind`` as ``keyframes.densifier``) on a
    sparse panorama of the room: 100,000 random rays in the MID-360's field of view."""
    from apps.loop_closure.keyframes import make_densify
    from apps.loop_closure.synthetic import pose
    from superlidar.projection import PanoramicProjection

    fn, what = make_densify(kind)
    s = room.sweep(pose(0, 0, 0), 0.0, 100_000, seed=1)
    p = PanoramicProjection().project(s.xyz, s.intensity)
    return med(lambda: fn(p.intensity, p.depth), "densify_ms"), what


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.speed.loops",
                                 description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--database", type=int, default=200)
    ap.add_argument("--repeats", type=int, default=20)
    ap.add_argument("--vocabulary", default=None, help="default: the shipped one")
    ap.add_argument("--no-guided", action="store_true",
                    help="verify without the guided matching (the earlier verification)")
    ap.add_argument("--densifier", default="auto", choices=("auto", "model", "ip_basic", "none"),
                    help="the keyframe densification timed apart (densify_ms)")
    ap.add_argument("--profile", action="store_true", help="cProfile the whole queries (printed)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[v] = str(args.threads)
    import cv2
    import numpy as np

    cv2.setNumThreads(args.threads)
    from apps.loop_closure.database import BowDatabase
    from apps.loop_closure.iris import Iris
    from apps.loop_closure.isc import ISC
    from apps.loop_closure.orb import OrbExtractor
    from apps.loop_closure.scan_context import ScanContext
    from apps.loop_closure.synthetic import BoxRoom, pose
    from apps.loop_closure.verify import VerifyConfig, verify
    from apps.loop_closure.vocabulary import Vocabulary

    voc = Vocabulary.load(args.vocabulary)
    room = BoxRoom(seed=3)
    ex = OrbExtractor()
    rng = np.random.default_rng(0)
    imgs = [room.render(pose(*rng.uniform(-2, 2, 2), 0, rng.uniform(-180, 180))) for _ in range(8)]
    feats = [ex.extract(*im) for im in imgs]
    db = BowDatabase(voc.size)
    for i in range(args.database):
        db.add(*voc.bow(feats[i % len(feats)].desc), stamp=float(i))

    cpu = {}

    def med(fn, key=None):
        """Median wall ms; the median process CPU ms goes to ``cpu[key]`` (on a loaded shared
        machine the CPU time is the better estimate of the unloaded wall time)."""
        fn()
        ts, cs = [], []
        for _ in range(args.repeats):
            t, c = time.perf_counter(), time.process_time()
            fn()
            ts.append(1e3 * (time.perf_counter() - t))
            cs.append(1e3 * (time.process_time() - c))
        if key:
            cpu[key] = float(np.median(cs))
        return float(np.median(ts))

    out = {"threads": args.threads, "database": args.database, "vocabulary_words": voc.size,
           "features": len(feats[0])}
    out["orb_ms"] = med(lambda: ex.extract(*imgs[0]), "orb_ms")
    out["bow_ms"] = med(lambda: db.query(*voc.bow(feats[1].desc), stamp=1e9), "bow_ms")
    vcfg = VerifyConfig(guided=not args.no_guided)
    out["verify_ms"] = med(lambda: verify(feats[1], feats[0], vcfg), "verify_ms")
    out["ours_ms_per_query"] = out["orb_ms"] + out["bow_ms"] + out["verify_ms"]
    out.update(query_times(voc, ex, room, imgs, feats, args, med))
    out["match_ms"] = matching_shapes(rng)
    xyz, inten = room.points(pose(0, 0, 0), stride=1)
    xyz, inten = xyz[::3], inten[::3]                     # ~110k points, a 5-sweep keyframe
    for m in (ISC(), Iris(), ScanContext()):
        d0 = m.describe(xyz, inten)
        t_desc = med(lambda: m.describe(xyz, inten), f"{m.name}_describe_ms")
        t_one = med(lambda: m.similarity(d0, d0), f"{m.name}_similarity_ms")
        out[f"{m.name}_describe_ms"] = t_desc
        out[f"{m.name}_search_ms"] = t_one * args.database
        out[f"{m.name}_ms_per_query"] = t_desc + t_one * args.database
    out["cpu_ms"] = cpu
    out["cpu_ms"]["ours_ms_per_query"] = cpu["orb_ms"] + cpu["bow_ms"] + cpu["verify_ms"]
    out["densify_ms"], out["densifier"] = densify_time(room, args.densifier, med)
    out["load_average_1min"] = os.getloadavg()[0]
    print(json.dumps(out, indent=1, default=lambda v: round(v, 2)))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=1) + "\n")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
