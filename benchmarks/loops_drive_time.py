"""Ours' per-query time over whole drives: BoW lookup + verification on kept keyframes.

``python benchmarks/loops_drive_time.py CACHE/atrium_s0_0.73_day_90_back.keyframes-*.pkl [...] [--threads 1]
[--against yaw_window=0 ...]``

The keyframes are those ``superlidar bench loops --cache CACHE`` keeps beside its bags. Every
query of the drive runs as in the benchmark (``detect_ours`` with the default settings: up to
``verify_k`` candidates verified until one passes); the time printed is per query without the
ORB extraction (stored with the keyframes, measured when they were made, often under load) and
without the geometric check (ICP), which is printed apart. ORB is timed again beside each drive,
in the same process (the median of 10 extractions from a 1380 x 240 synthetic room panorama, as
``benchmarks/bench_loops.py`` does), and added for a whole query's time on the host as it is
now (its speed changes by up to half within minutes on shared machines). Unlike ``bench_loops.py``, which verifies one true candidate again and again,
this sees the real mix: most queries verify several wrong candidates.

``--against KEY=VALUE ...`` (fields of ``VerifyConfig``) also runs every drive with those values,
alternating with the defaults drive by drive in the same process, so that the two rows share the
host's state (a baseline measured in the same run).
"""

from __future__ import annotations

import argparse
import ast
import dataclasses
import os
import pickle
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("keyframes", nargs="+", help="keyframe pickles kept by `superlidar bench loops --cache`")
    ap.add_argument("--threads", type=int, default=1)
    ap.add_argument("--against", nargs="+", default=[], metavar="KEY=VALUE",
                    help="VerifyConfig values of a second setting run beside the defaults")
    args = ap.parse_args(argv)
    for v in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
        os.environ[v] = str(args.threads)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import cv2
    import numpy as np
    import torch

    cv2.setNumThreads(args.threads)
    torch.set_num_threads(args.threads)
    from apps.loop_closure.detect import DetectConfig, detect_ours
    from apps.loop_closure.verify import VerifyConfig
    from apps.loop_closure.vocabulary import Vocabulary

    missing = [p for p in args.keyframes if not Path(p).is_file()]
    if missing:
        print(f"error: no keyframe file {missing[0]}", file=sys.stderr)
        return 2
    settings = {"defaults": VerifyConfig()}
    if args.against:
        fields = {f.name: f.type for f in dataclasses.fields(VerifyConfig)}
        values = {}
        for kv in args.against:
            key, _, value = kv.partition("=")
            if key not in fields or not value:
                print(f"error: --against {kv!r}: expected KEY=VALUE with KEY a VerifyConfig field "
                      f"({', '.join(fields)})", file=sys.stderr)
                return 2
            values[key] = ast.literal_eval(value)
        settings[" ".join(args.against)] = VerifyConfig(**values)
    from apps.loop_closure.orb import OrbExtractor
    from apps.loop_closure.synthetic import BoxRoom, pose

    voc = Vocabulary.load(None)
    orb, room_pano = OrbExtractor(), BoxRoom(seed=3).render(pose(0.3, 0.2, 0, 30))

    def orb_ms() -> float:
        import time

        orb.extract(*room_pano)
        ts = []
        for _ in range(10):
            t = time.perf_counter()
            orb.extract(*room_pano)
            ts.append(1e3 * (time.perf_counter() - t))
        return float(np.median(ts))

    every = {name: [] for name in settings}
    orb_every = []
    for path in args.keyframes:
        with open(path, "rb") as f:
            kfs = pickle.load(f)
        for i, k in enumerate(kfs.keyframes):
            k.index, k.session = i, 0
        for name, vcfg in settings.items():
            run = detect_ours(kfs, voc, DetectConfig(), vcfg)
            ms = np.array(run.ms_per_query) - np.array([k.timings.get("orb", 0.0) for k in kfs.keyframes])
            every[name] += ms.tolist()
            o = orb_ms()
            orb_every.append(o)
            print(f"{Path(path).name} [{name}]: {len(ms)} queries, {len(run.accepted())} loops, BoW + "
                  f"verification mean {ms.mean():.1f} median {np.median(ms):.1f} p90 "
                  f"{np.percentile(ms, 90):.1f} ms; check mean {np.mean(run.ms_check):.1f} ms; ORB now "
                  f"{o:.1f} ms, so a query {ms.mean() + o:.1f} ms on average", flush=True)
    o = float(np.median(orb_every))
    for name, ms in every.items():
        print(f"all {len(ms)} queries [{name}]: mean {np.mean(ms):.1f} median {np.median(ms):.1f} ms; "
              f"with ORB ({o:.1f} ms, median over the drives) {np.mean(ms) + o:.1f} ms "
              f"(load {os.getloadavg()[0]:.2f})")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
