"""Ray-casting speed of the simulator: rays/s and the time of one 500-sweep stop.

    python -m evaluation.speed.raycast [--scenes street_2lane_straight plaza_a ...] [--sweeps 500]
                                       [--threads 2] [--json out.json]

For each scene: embree alone (first hits of the stop's rays, one call per sweep) and the whole
simulator (``LidarSimulator.accumulate``: pattern, casting, transmission, textures, Eq. 6-7
intensity, noise), wall-clock and process CPU time. Agents are included (they move per sweep).
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np


def main(argv=None):
    ap = argparse.ArgumentParser(prog="python -m evaluation.speed.raycast",
                                 description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--scenes", nargs="+", default=["street_2lane_straight", "plaza_a", "garden_a",
                                                     "library_a", "atrium_a"])
    ap.add_argument("--sweeps", type=int, default=500)
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--height", type=float, default=0.5, help="sensor height above the ground (m)")
    ap.add_argument("--json", default=None)
    args = ap.parse_args(argv)

    from superlidar.sim.lidar import LidarSimulator
    from superlidar.sim.scenes import make_scene

    rows = []
    print(f"{'scene':24s} {'faces':>6s} {'embree Mrays/s':>15s} {'sim Mrays/s':>12s} "
          f"{'stop (s)':>9s} {'cpu (s)':>8s} {'points':>9s}")
    for name in args.scenes:
        scene = make_scene(name)
        sim = LidarSimulator(scene, threads=args.threads, seed=0)
        T = np.eye(4)
        T[:2, 3] = scene.drive_path[len(scene.drive_path) // 2]
        T[2, 3] = args.height
        pat = sim.pattern
        # embree alone on the same rays (float32, one call per sweep, threads as the simulator)
        from concurrent.futures import ThreadPoolExecutor
        spans = [pat.index_range(k * 0.1, (k + 1) * 0.1) for k in range(args.sweeps)]
        dirs = [pat.unit_vectors(*pat.directions(np.arange(a, b))) @ T[:3, :3].T.astype(np.float32)
                for a, b in spans]
        orig = np.broadcast_to(T[:3, 3].astype(np.float32), dirs[0].shape)
        n_rays = sum(len(d) for d in dirs)
        t0 = time.perf_counter()
        with ThreadPoolExecutor(args.threads) as ex:
            list(ex.map(lambda d: sim._static.cast(orig[:len(d)], d), dirs))
        t_embree = time.perf_counter() - t0
        del dirs
        c0, t0 = time.process_time(), time.perf_counter()
        scan = sim.accumulate(T, args.sweeps)
        t_sim, c_sim = time.perf_counter() - t0, time.process_time() - c0
        row = dict(scene=name, faces=scene.n_faces, rays=n_rays, embree_rays_per_s=n_rays / t_embree,
                   sim_rays_per_s=n_rays / t_sim, stop_seconds=t_sim, cpu_seconds=c_sim, points=len(scan))
        rows.append(row)
        print(f"{name:24s} {row['faces']:6d} {row['embree_rays_per_s'] / 1e6:15.2f} "
              f"{row['sim_rays_per_s'] / 1e6:12.2f} {t_sim:9.2f} {c_sim:8.2f} {len(scan):9d}")
        del scan
    info = dict(machine=platform.processor() or platform.machine(), cpus=os.cpu_count(),
                affinity=len(os.sched_getaffinity(0)), threads=args.threads, sweeps=args.sweeps)
    print("machine:", info)
    if args.json:
        from superlidar.io.atomic import write_json
        write_json(args.json, {"info": info, "rows": rows})


if __name__ == "__main__":
    main()
