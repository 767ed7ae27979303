"""Throughput of the sensor core against the 100 ms sweep period (issue 2).

Measures, as medians over many sweeps of 20,000 points on this machine:
  * reading one sweep from a ROS2 MCAP bag (Livox CustomMsg) through ``read_scans``;
  * projecting one sweep to the 1380x240 panorama and to the four 240x480 virtual cameras;
  * fusing 5 sweeps with poses (Eq. 4, with dynamic-point removal) and projecting the result.

    python -m evaluation.speed.core [--sweeps 200] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from pathlib import Path

import numpy as np
from scipy.spatial.transform import Rotation


def synthetic_sweeps(n_sweeps: int, n_points: int = 20000, seed: int = 0):
    from superlidar.scan import Scan

    rng = np.random.default_rng(seed)
    out = []
    for i in range(n_sweeps):
        az = rng.uniform(-np.pi, np.pi, n_points)
        el = np.deg2rad(rng.uniform(-7, 52, n_points))
        r = rng.uniform(1, 40, n_points)
        xyz = r[:, None] * np.c_[np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)]
        t0 = 0.1 * i
        out.append(Scan(xyz, rng.uniform(0, 255, n_points), t0 + np.sort(rng.uniform(0, 0.1, n_points)), t0))
    return out


def median_ms(fn, items) -> float:
    times = []
    for it in items:
        t = time.perf_counter()
        fn(it)
        times.append((time.perf_counter() - t) * 1e3)
    return float(np.median(times))


def main() -> None:
    ap = argparse.ArgumentParser(prog="python -m evaluation.speed.core", description=__doc__.split("\n\n")[0])
    ap.add_argument("--sweeps", type=int, default=200)
    ap.add_argument("--json", default=None)
    args = ap.parse_args()

    from superlidar.accumulate import fuse_with_poses
    from superlidar.io import read_scans, write_scans
    from superlidar.projection import PanoramicProjection, VirtualCameraRig

    scans = synthetic_sweeps(args.sweeps)
    pano, rig = PanoramicProjection(), VirtualCameraRig()
    results = {}
    with tempfile.TemporaryDirectory() as tmp:
        bag = Path(tmp) / "bench_bag"
        write_scans(bag, scans, msg="custom", ros=2, storage="mcap")
        times, t = [], time.perf_counter()
        for _ in read_scans(bag):
            now = time.perf_counter()
            times.append((now - t) * 1e3)
            t = now
        results["read_sweep_ms"] = float(np.median(times))
    results["project_pano_ms"] = median_ms(lambda s: pano.project(s.xyz, s.intensity), scans)
    results["project_views_ms"] = median_ms(lambda s: rig.project(s.xyz, s.intensity), scans)
    poses = [np.eye(4) for _ in scans]
    for i, T in enumerate(poses):
        T[:3, :3] = Rotation.from_euler("z", 1.0 * i, degrees=True).as_matrix()
        T[:3, 3] = [0.1 * i, 0.0, 0.0]
    windows = [(scans[i - 5:i], poses[i - 5:i]) for i in range(5, len(scans))]
    results["fuse_5_ms"] = median_ms(lambda w: fuse_with_poses(*w), windows)
    results["fuse_5_and_project_pano_ms"] = median_ms(
        lambda w: pano.project(*(lambda f: (f.xyz, f.intensity))(fuse_with_poses(*w))), windows)
    results["machine"] = f"{platform.processor() or platform.machine()}, {__import__('os').cpu_count()} cores"
    results["sweeps"] = args.sweeps
    for k, v in results.items():
        print(f"{k:>28}: {v:.2f}" if isinstance(v, float) else f"{k:>28}: {v}")
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2) + "\n")


if __name__ == "__main__":
    main()
