"""How far the odometry (and the ground truth) tilts on a simulated loop drive: the evidence behind
``keyframes.level_deg`` (a keyframe is projected levelled only above it, so an upright sensor's
keyframes are not resampled by the odometry's roll and pitch noise).

``python -m evaluation.tilt [--kind garden] [--world 2] [--speed 0.73] [--duration 40] [--cache DIR]``

The drive is :func:`superlidar.sim.loop_drive.simulate_loop_drive` of a training world (seeds 1-40),
KISS-ICP runs over it, and the tilt of each pose (:func:`apps.loop_closure.keyframes.level_rotation`:
the angle of its z axis from the first sweep's) is summarised, beside the ground truth's.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.tilt", description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--kind", default="garden")
    ap.add_argument("--world", type=int, default=2, help="a training world (1-40)")
    ap.add_argument("--speed", type=float, default=0.73)
    ap.add_argument("--duration", type=float, default=40.0)
    ap.add_argument("--cache", default="tilt_cache", help="where the simulated bag is kept")
    args = ap.parse_args(argv)
    from scipy.spatial.transform import Rotation

    from apps.loop_closure.keyframes import level_rotation
    from superlidar.io import read_scans
    from superlidar.odometry import run_odometry
    from superlidar.sim.loop_drive import simulate_loop_drive

    cache = Path(args.cache)
    cache.mkdir(parents=True, exist_ok=True)
    bag, gt = simulate_loop_drive(args.kind, 0, args.speed, "day", args.duration, cache,
                                  whole_lap=False, world=args.world)
    scans = [s for s in (s.cleaned() for s in read_scans(bag)) if len(s)]
    tilt = np.array([level_rotation(p)[1] for p in run_odometry(scans, progress=False)])
    g = np.loadtxt(gt)
    R = Rotation.from_quat(g[:, 4:8]).as_matrix()
    R = np.einsum("ji,njk->nik", R[0], R)                       # relative to the first pose
    gt_tilt = np.degrees(np.arccos(np.clip(R[:, 2, 2], -1.0, 1.0)))
    out = {"kind": args.kind, "world": args.world, "speed": args.speed, "sweeps": len(tilt),
           "odometry_tilt_deg": {"median": round(float(np.median(tilt)), 2),
                                 "p99": round(float(np.percentile(tilt, 99)), 2),
                                 "max": round(float(tilt.max()), 2)},
           "ground_truth_tilt_deg": {"median": round(float(np.median(gt_tilt)), 2),
                                     "max": round(float(gt_tilt.max()), 2)}}
    print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
