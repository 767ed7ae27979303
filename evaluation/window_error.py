"""How far the fused window's translation is off: KISS-ICP's own positions against refits of them.

    python -m evaluation.window_error --data DATA --split test [--history 8,12,15]

Each moving sequence of a simulator dataset (``superlidar dataset build``) is recorded again from
its bag (the builder's drive, bit for bit: ``superlidar.sim.dataset.MotionSeq.record``) and
registered with KISS-ICP; the error is that of the 5-sweep window's translation, oldest pose to
newest, in the newest pose's frame, against the drive's exact poses at the same instants
(``superlidar.odometry.pose_stamps``). Columns: KISS-ICP's positions; a straight line in the
world through the last N positions; one constant velocity in the sensor's frame turning as the
gyro says (``superlidar.odometry.steady_positions``, what ``--fuse imu`` uses, N =
``STEADY_HISTORY`` by default). Means and maxima over the split (EVALUATION.md, "Steady
translation").
"""

from __future__ import annotations

import argparse
import sys
import tempfile
from pathlib import Path

import numpy as np

from superlidar.errors import InputError

WINDOW = 5


def window_translation_error(poses: np.ndarray, truth: np.ndarray, k: int = WINDOW) -> float:
    """|oldest - newest| translation of a k-pose window against the truth's, each in its newest
    pose's frame (metres)."""
    def rel(P):
        return (P[-k, :3, 3] - P[-1, :3, 3]) @ P[-1, :3, :3]
    return float(np.linalg.norm(rel(poses) - rel(truth)))


def world_line(poses: np.ndarray, t: np.ndarray, n: int) -> np.ndarray:
    """The poses with the last ``n`` positions moved onto a least-squares line in time."""
    out = poses.copy()
    n = min(n, len(poses))
    A = np.stack([np.ones(n), t[-n:] - t[-1]], 1)
    out[-n:, :3, 3] = A @ np.linalg.lstsq(A, poses[-n:, :3, 3], rcond=None)[0]
    return out


def main(argv=None) -> int:
    from superlidar.odometry import STEADY_HISTORY

    p = argparse.ArgumentParser(prog="python -m evaluation.window_error",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="a simulator dataset with moving sequences")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--history", default=f"8,{STEADY_HISTORY},15", help="comma list of N")
    p.add_argument("--limit", type=int, default=None, help="first N moving sequences only")
    args = p.parse_args(argv)
    try:
        hist = [int(h) for h in args.history.split(",")]
        if min(hist) < 3:
            raise ValueError
    except ValueError:
        print(f"window_error: --history {args.history!r}: a comma list of integers >= 3", file=sys.stderr)
        return 2
    try:
        rows = run(Path(args.data), args.split, hist, args.limit)
    except InputError as exc:
        print(f"window_error: {exc}", file=sys.stderr)
        return 2
    cols = (["KISS-ICP"] + [f"line {n}" for n in hist] + [f"steady {n}" for n in hist]
            + [f"steady {n} + accel. vertical" for n in hist])
    print(f"python -m evaluation.window_error --data {args.data} --split {args.split} "
          f"--history {args.history}\n")
    print("| sequence | speed m/s | " + " | ".join(cols) + " |")
    print("|" + " --- |" * (len(cols) + 2))
    for name, speed, errs in rows:
        print(f"| {name} | {speed:g} | " + " | ".join(f"{100 * e:.1f}" for e in errs) + " |")
    a = np.array([r[2] for r in rows])
    print("| **mean (cm)** | | " + " | ".join(f"**{100 * e:.1f}**" for e in a.mean(0)) + " |")
    print("| max (cm) | | " + " | ".join(f"{100 * e:.1f}" for e in a.max(0)) + " |")
    return 0


def run(root: Path, split: str, hist: list[int], limit: int | None) -> list[tuple]:
    from tqdm import tqdm

    from evaluation.refuse import moving_sequences
    from superlidar.odometry import GyroAttitude, pose_stamps, run_odometry, steady_positions
    from superlidar.sim.dataset import SWEEP, motion_seq

    cfg, seqs = moving_sequences(root, split, limit)
    rows = []
    for s, task in tqdm(seqs, desc="window error", unit="seq"):
        ms = motion_seq(cfg, task)
        with tempfile.TemporaryDirectory(prefix="window_error_") as tmp:
            scans, imu = ms.record(cfg.motion_sweeps * SWEEP, Path(tmp) / "work")
        poses = np.array(run_odometry(scans))
        t = pose_stamps(scans)
        truth = ms.drive.pose_at(t - (scans[-1].stamp - ms.t_gt))   # bag time -> drive time
        gyro = GyroAttitude(imu)
        errs = [window_translation_error(poses, truth)]
        errs += [window_translation_error(world_line(poses, t, n), truth) for n in hist]
        errs += [window_translation_error(steady_positions(poses, t, gyro, n, vertical_history=0),
                                          truth) for n in hist]
        errs += [window_translation_error(steady_positions(poses, t, gyro, n), truth) for n in hist]
        rows.append((s.id.replace("-pano", ""), s.speed, errs))
    return rows


if __name__ == "__main__":
    sys.exit(main())
