"""KISS-ICP's drift on the long drives (:func:`superlidar.sim.loop_drive.simulate_long_drive`),
and the pose graph's odometry sigmas fit to it.

For each world seed and speed: the long drive is simulated (cached in ``--cache``), KISS-ICP runs
on it (its poses kept beside the bag as ``<bag>.kiss.tum``), and against the ground truth we
report evo's APE (Umeyama SE(3)-aligned translation RMSE), RPE per 10 m (translation m, rotation
deg), the final position error and the path length. ``--fit`` also fits the random walk the pose
graph assumes (:class:`apps.loop_closure.pose_graph.PoseGraphConfig` ``odom_sigmas``): keyframes
every 1 m / 20 deg as the loop keyframes are chosen, the relative error over n = 1..40 keyframe
steps (rotation vector and translation, in the older keyframe's frame), and per axis the sigma
whose ``n sigma^2`` fits the error's variance best (least squares through the origin). Fit only
on training seeds (1-3), never on the reporting seeds 91001-91003.

    python -m evaluation.drift --seeds 1 --speeds 1.52 --duration 120 --cache DIR --fit --json F
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

FIT_LAGS = 40          # keyframe steps over which the random walk is fit


def kiss_poses(bag: Path) -> tuple[np.ndarray, np.ndarray]:
    """(stamps, (N,4,4) poses) of KISS-ICP on ``bag``, run once and kept in ``<bag>.kiss.tum``."""
    from superlidar.io import read_scans
    from superlidar.odometry import pose_stamps, read_tum, run_odometry, write_tum

    path = Path(str(bag) + ".kiss.tum")
    if path.is_file():
        return read_tum(path)
    scans = list(read_scans(bag))
    poses = np.array(run_odometry(scans, progress=True))
    stamps = pose_stamps(scans)
    write_tum(path, stamps, poses)
    return stamps, poses


def fit_odometry_sigmas(est: np.ndarray, gt: np.ndarray, lags: int = FIT_LAGS) -> np.ndarray:
    """Six sigmas (rad x3, m x3 per keyframe step) of a random walk fit to the relative errors of
    keyframe poses ``est`` against ``gt`` over 1..``lags`` steps (module doc)."""
    from scipy.spatial.transform import Rotation

    ns, var = [], []
    for n in range(1, min(lags, len(est) - 1) + 1):
        E = np.linalg.inv(np.linalg.inv(gt[:-n]) @ gt[n:]) @ (np.linalg.inv(est[:-n]) @ est[n:])
        e = np.concatenate([Rotation.from_matrix(E[:, :3, :3]).as_rotvec(), E[:, :3, 3]], 1)
        ns.append(n)
        var.append(np.mean(e ** 2, 0))
    ns, var = np.asarray(ns, float), np.asarray(var)
    return np.sqrt((ns[:, None] * var).sum(0) / (ns ** 2).sum())


def measure(seed: int, speed: float, duration: float, cache: Path, condition: str = "night",
            fit: bool = False) -> dict:
    """One long drive's odometry figures (module doc)."""
    from apps.loop_closure.evaluate import ate_rmse, rpe
    from apps.loop_closure.keyframes import select_keyframes
    from superlidar.odometry import interpolate_poses, read_tum
    from superlidar.sim.loop_drive import simulate_long_drive

    bag, gt_path = simulate_long_drive(seed, speed, condition, duration, cache, world=seed)
    stamps, est = kiss_poses(bag)
    gs, gp = read_tum(gt_path)
    gt = interpolate_poses(gs, gp, stamps)
    end = np.linalg.inv(est[0]) @ est[-1]
    end_gt = np.linalg.inv(gt[0]) @ gt[-1]
    r = rpe(est, gt, 10.0)
    row = {"seed": seed, "world": seed, "speed": speed, "condition": condition,
           "duration_s": float(stamps[-1] - stamps[0]),
           "path_m": float(np.linalg.norm(np.diff(gt[:, :3, 3], axis=0), axis=1).sum()),
           "ape_m": ate_rmse(est, gt), "rpe_t_m": r["rpe_t"], "rpe_r_deg": r["rpe_r"],
           "end_error_m": float(np.linalg.norm(end[:3, 3] - end_gt[:3, 3])),
           "height_gain_m": float(np.ptp(gt[:, 2, 3]))}
    if fit:
        k = select_keyframes(list(est), 1.0, 20.0)
        row["odom_sigmas"] = fit_odometry_sigmas(est[k], gt[k]).tolist()
        row["keyframes"] = len(k)
    return row


def main(argv=None) -> int:
    from superlidar.io.atomic import write_json

    p = argparse.ArgumentParser(prog="python -m evaluation.drift", description=__doc__.split("\n\n")[0])
    p.add_argument("--seeds", default="1", help="world seeds, comma-separated (fit: 1-3 only)")
    p.add_argument("--speeds", default="0.73,1.52", help="m/s, comma-separated")
    p.add_argument("--duration", type=float, default=600.0, help="seconds of each drive")
    p.add_argument("--condition", default="night", choices=("day", "night"))
    p.add_argument("--cache", required=True, help="keep the bags and KISS-ICP poses here")
    p.add_argument("--fit", action="store_true", help="fit the pose graph's odometry sigmas")
    p.add_argument("--json", default=None, help="write the rows here")
    a = p.parse_args(argv)
    seeds = [int(s) for s in a.seeds.split(",")]
    if a.fit and any(s > 40 for s in seeds):
        p.error("--fit chooses a parameter: training seeds (1-40) only")
    cache = Path(a.cache)
    cache.mkdir(parents=True, exist_ok=True)
    rows = []
    for s in seeds:
        for v in (float(x) for x in a.speeds.split(",")):
            row = measure(s, v, a.duration, cache, a.condition, a.fit)
            print({k: (round(x, 4) if isinstance(x, float) else x) for k, x in row.items()}, flush=True)
            rows.append(row)
    if a.json:
        write_json(a.json, {"rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
