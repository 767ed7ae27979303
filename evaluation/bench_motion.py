"""In motion: odometry-fused 5-sweep input of a moving sensor against the exact ground truth at
the same pose (which the simulator can render and the paper could not measure), at each speed
(0.7 and 1.5 m/s by default), for ours with and without motion augmentation in training.

PSNR min-max over the images is reported too (the paper gives only a range, 25.75-26.82).
"""

from __future__ import annotations

from pathlib import Path

NAME = "bench motion"


def add_arguments(p) -> None:
    from evaluation.runner import add_common

    add_common(p, "sparse,ip_fast,ours_noaug,ours")
    p.add_argument("--speeds", type=float, nargs="+", default=[0.7, 1.5], help="speeds (m/s) to report")
    p.add_argument("--fusion", choices=("stored", "imu"), default="stored",
                   help="the moving input: the dataset's (whole sweeps moved by KISS-ICP's poses), or "
                        "each sequence recorded again from its bag and fused as superlidar densify "
                        "fuses a bag with an IMU (point by point with the gyro, KISS-ICP's positions "
                        "refit, the height from the accelerometer; panoramas, about 6 s a sequence)")


def run(args) -> int:
    from evaluation import runner as R
    from evaluation import tables as T
    from superlidar.errors import InputError

    keys = R.parse_methods(args.methods)
    cpu = R.set_threads(args.threads)
    data = R.open_dataset(args, motion=True)
    samples = data.select(args.split, "motion", args.mode, None)

    def speed_of(s):
        for v in args.speeds:
            if s.speed is not None and abs(float(s.speed) - v) < 1e-6:
                return v
        return None

    by_speed = [s for s in samples if speed_of(s) is not None]
    if not by_speed:
        raise InputError(f"no motion samples at speeds {args.speeds} in split '{args.split}'")
    if args.limit:
        picked = []
        for v in args.speeds:
            picked += [s for s in by_speed if speed_of(s) == v][: args.limit]
        by_speed = picked
    if args.fusion == "imu":
        by_speed = _refused(args, data, by_speed)
    notes: list[str] = []
    methods = R.make_methods(keys, args.weights, args.mode, args.device, cpu, notes, args.bf16,
                             args.int8)
    from superlidar.viz import recording

    with recording(args.rrd, "superlidar-bench-motion") as rec:
        res, _ = R.run_methods(methods, by_speed, "fused_5", group=speed_of, desc="motion", rec=rec,
                               prefix="motion")
    if args.fusion == "imu":
        notes.append("input: each sequence recorded again from its bag and fused point by point with "
                     "the gyro, KISS-ICP's positions refit, the height from the accelerometer "
                     "(--fusion imu, as superlidar densify fuses a bag with an IMU)")
    else:
        notes.append("input: the dataset's stored fused_5 (whole sweeps moved by their KISS-ICP "
                     "poses); --fusion imu fuses as superlidar densify does a bag with an IMU; "
                     "benchmarks/motion_cost.py scores either against static twins")
    rows = []
    for v in args.speeds:
        if v not in res:
            notes.append(f"no samples at {v} m/s")
            continue
        for m in methods:
            aug = {"ours": True, "ours_noaug": False}.get(m.key)
            rows += [r for r in R.rows_of(m, res[v][m.key], speed=v, augment=aug)
                     if r["target"] == "dense_intensity"]
    cols = ["speed"] + list(T.BASE_COLUMNS[:2]) + ["psnr", "ssim", "psnr_min", "psnr_max", "rmse", "mae",
                                                   "ms", "device"]
    head = T.header(T.command_line(NAME, args), data.manifest_path, samples=len(by_speed),
                    mode=args.mode, split=args.split,
                    input="odometry-fused 5 sweeps, moving" + (", IMU fusion" if args.fusion == "imu" else ""))
    T.emit("In motion: fused input vs exact moving ground truth", head, rows, cols, args.md, args.json, notes)
    return 0


def _refused(args, data, samples: list) -> list:
    """The samples with their input fused again from their bags (``--fusion imu``)."""
    import tempfile

    from tqdm import tqdm

    from evaluation.refuse import RefusedSample, build_config
    from superlidar.errors import InputError

    if args.mode != "pano":
        raise InputError("--fusion imu scores panoramas (--mode pano)")
    cfg = build_config(data)
    with tempfile.TemporaryDirectory(prefix="bench_motion_") as tmp:
        return [RefusedSample(s, cfg, Path(tmp) / f"work{i}")
                for i, s in enumerate(tqdm(samples, desc="fusing again", unit="seq", leave=False))]
