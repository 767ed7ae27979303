"""When does a KISS-ICP pose hold? ATE of the per-sweep odometry against the truth read at ``stamp + dt``.

``python benchmarks/odometry_time_offset.py BAG [BAG ...]`` (simulated bags: the ground truth is
``BAG.gt.tum`` beside each, one pose per sweep stamp, the time of the sweep's first point).

KISS-ICP runs on the bag as in every command (:func:`superlidar.odometry.run_odometry`); the ATE
(one SE(3) alignment) of its poses is printed for each ``dt``. The smallest ATE marks the instant
the poses describe: one sweep period (0.1 s) after the stamp, the end of the sweep, because
KISS-ICP deskews each sweep to its last point (:func:`superlidar.odometry.pose_stamps`).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("bags", nargs="+", help="simulated bags with BAG.gt.tum beside them")
    ap.add_argument("--dt", default="0,0.025,0.05,0.075,0.09,0.1,0.11,0.125,0.15",
                    help="offsets (s) added to the sweep stamps before reading the truth")
    args = ap.parse_args(argv)
    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    import numpy as np

    from apps.loop_closure.evaluate import ate_rmse
    from superlidar.io import read_scans
    from superlidar.odometry import interpolate_poses, pose_stamps, read_tum, run_odometry

    dts = [float(x) for x in args.dt.split(",")]
    print("bag | " + " | ".join(f"dt {d:.3f} s" for d in dts) + " | pose_stamps - stamp (s)")
    for bag in args.bags:
        scans = [s for s in read_scans(bag) if len(s)]
        poses = np.array(run_odometry(scans, progress=False))
        stamps = np.array([s.stamp for s in scans])
        gt_t, gt_p = read_tum(str(bag) + ".gt.tum")
        ates = [ate_rmse(poses, interpolate_poses(gt_t, gt_p, stamps + d)) for d in dts]
        lag = float(np.median(pose_stamps(scans) - stamps))
        print(f"{Path(bag).name} | " + " | ".join(f"{a:.4f}" for a in ates) + f" | {lag:.4f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
