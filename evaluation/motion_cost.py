"""What motion costs the densifier, at the same place: moving input against a static twin.

    python -m evaluation.motion_cost --data DATA --split test [--methods ip_fast,ours]

``superlidar bench motion`` scores the odometry-fused 5-sweep input of each moving sequence
against its exact dense ground truth; set against the static table, that compares different
places (each scene's moving sequences end elsewhere than its stops, and a panorama's PSNR varies
by 10 dB from place to place). Here each moving sample gets a *static twin*: the simulator that
rendered its ground truth (checked against the stored file bit for bit) fires 5 sweeps from the
ground truth's own pose, standing still, which are the first 5 of that ground truth's 500 as in
a static stop. Both inputs are densified and scored against the same ground truth, so the
difference is what the motion costs (odometry error and the sweeps' own motion), place for
place.

``--fusion`` chooses the moving input: ``stored`` (the dataset's, whole sweeps moved by their
KISS-ICP poses, as ``superlidar densify`` fuses), or re-recorded from the sequence's own bag
(the builder's drive, bit for bit) and fused again, ``sweeps`` as stored or ``imu`` point by
point with the built-in IMU's gyro (``superlidar.accumulate.fuse_deskewed``);
``--odometry-voxel`` sets KISS-ICP's voxel size for the re-recorded fusions; ``--steady N``
(``imu``) refits KISS-ICP's positions over the last N sweeps to one velocity in the sensor's frame
as superlidar fuses (``superlidar.odometry.steady_positions``; 0: KISS-ICP's own positions), and
``--vertical N`` takes the height from the accelerometer over the last N sweeps, as superlidar
does (0: the steady refit's).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from superlidar.errors import InputError
from superlidar.odometry import STEADY_HISTORY, VERTICAL_HISTORY
from evaluation.refuse import INPUT_SWEEPS, moving_sequences, refused_input  # noqa: F401

FUSIONS = ("stored", "sweeps", "imu")


def static_twin(cfg, task) -> tuple[dict, dict]:
    """``(twin, gt)``: the static 5-sweep input at a motion task's ground-truth pose and that
    ground truth, each ``{"intensity", "depth"}`` panorama images."""
    from superlidar.scan import Scan
    from superlidar.sim.dataset import SWEEP, dense_ground_truth, motion_seq, project_all, projections

    sim, pose, t_sweep = motion_seq(cfg, task).ground_truth_sim()
    dense = dense_ground_truth(sim, pose, cfg.sweeps_gt, t_sweep, [sim.sweep(pose, t_sweep)])
    twin = Scan.concatenate([sim.sweep(pose, t_sweep + i * SWEEP, duration=SWEEP)
                             for i in range(INPUT_SWEEPS)])
    pano, rig = projections(cfg.views_pitch_deg)
    out = []
    for cloud in (twin, dense):
        i, d, _ = project_all(cloud.xyz, cloud.intensity, None, pano, rig, ("pano",))["pano"]
        out.append({"intensity": i, "depth": d})
    return out[0], out[1]


def motion_cost(root: Path, split: str, methods: list, limit: int | None = None,
                progress: bool = True, fusion: str = "stored", voxel: float | None = None,
                steady: int = 0, vertical: int = 0) -> list[dict]:
    """One row per moving panorama of ``split``: ``{"id", "speed", "odometry_error_m",
    "<key>_moving", "<key>_static"}`` masked PSNR per method, the moving input by ``fusion``
    (:data:`FUSIONS`). InputError if the dataset is not the simulator's or its ground truth is
    not what this simulator renders."""
    import tempfile

    from tqdm import tqdm

    from evaluation import metrics as M

    cfg, seqs = moving_sequences(root, split, limit)
    if cfg.fused_sweeps != INPUT_SWEEPS:
        raise InputError(f"{root}: moving inputs fuse {cfg.fused_sweeps} sweeps, this compares {INPUT_SWEEPS}")
    rows = []
    for s, task in tqdm(seqs, desc="static twins", unit="seq", disable=not progress):
        arr = s.load()
        twin, gt = static_twin(cfg, task)
        if not np.array_equal(gt["intensity"], arr["dense_intensity"]) or \
                not np.array_equal(gt["depth"], arr["dense_depth"]):
            raise InputError(f"{s.id}: the stored ground truth is not what this simulator renders "
                             f"(a dataset from another version?)")
        valid = arr["dense_depth"] > 0
        row = {"id": s.id, "speed": s.speed, "odometry_error_m": s.meta.get("odometry_error_m"),
               "odometry_error_deg": s.meta.get("odometry_error_deg")}
        if fusion == "stored":
            moving = (arr[f"fused_{INPUT_SWEEPS}_intensity"], arr[f"fused_{INPUT_SWEEPS}_depth"])
        else:
            with tempfile.TemporaryDirectory(prefix="motion_cost_") as tmp:
                img, (row["odometry_error_m"], row["odometry_error_deg"]) = refused_input(
                    cfg, task, fusion, voxel, Path(tmp) / "work", steady, vertical)
            moving = (img["intensity"], img["depth"])
        moving = tuple(a.astype(np.float32) for a in moving)
        for m in methods:
            for name, (i, d) in (("moving", moving), ("static", (twin["intensity"], twin["depth"]))):
                row[f"{m.key}_{name}"] = M.score(m.run(i, d)["intensity"], arr["dense_intensity"],
                                                 valid)["masked"]["psnr"]
        rows.append(row)
    return rows


def table(rows: list[dict], methods: list) -> str:
    head = ["sample", "speed m/s", "odometry error (m / deg)"]
    for m in methods:
        head += [f"{m.name}: static twin", f"{m.name}: moving", f"{m.name}: motion costs"]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]

    def cells(label, speed, odo, rs):
        c = [label, speed, odo]
        for m in methods:
            st = float(np.mean([r[f"{m.key}_static"] for r in rs]))
            mv = float(np.mean([r[f"{m.key}_moving"] for r in rs]))
            c += [f"{st:.3f}", f"{mv:.3f}", f"{st - mv:.2f}"]
        return "| " + " | ".join(c) + " |"

    for r in sorted(rows, key=lambda r: (r["speed"], r["id"])):
        lines.append(cells(r["id"].replace("-pano", ""), f"{r['speed']:g}",
                           f"{r['odometry_error_m']:.3f} / {r['odometry_error_deg']:.2f}", [r]))
    for sp in sorted({r["speed"] for r in rows}):
        lines.append(cells(f"**mean at {sp:g} m/s**", f"{sp:g}", "", [r for r in rows if r["speed"] == sp]))
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.motion_cost", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="a simulator dataset with moving sequences (superlidar dataset build)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--methods", default="ip_fast,ours", help="comma list of bench densify methods")
    p.add_argument("--weights", default=str(Path(__file__).resolve().parents[1] / "weights"),
                   help="folder of the learned methods' weights (as bench motion --weights)")
    p.add_argument("--int8", action="store_true", help="our rows' calibrated blocks in int8, as bench motion --int8")
    p.add_argument("--fusion", default="stored", choices=FUSIONS,
                   help="the moving input: the dataset's (stored), or recorded again from its bag "
                        "and fused by whole sweeps (sweeps) or point by point with the IMU's gyro (imu)")
    p.add_argument("--odometry-voxel", type=float, default=None,
                   help="KISS-ICP voxel size (m) of the re-recorded fusions (default: superlidar's, "
                        "max range / 100 = 0.7)")
    p.add_argument("--steady", type=int, default=STEADY_HISTORY,
                   help="--fusion imu: KISS-ICP's positions over this many sweeps refit to one velocity "
                        "in the sensor's frame, as superlidar fuses (0: KISS-ICP's own)")
    p.add_argument("--vertical", type=int, default=VERTICAL_HISTORY,
                   help="--fusion imu with --steady: the height from the accelerometer over this many "
                        "sweeps, as superlidar fuses (0: the steady refit's)")
    p.add_argument("--limit", type=int, default=None, help="first N moving panoramas only")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None, help="also write the rows here")
    args = p.parse_args(argv)
    try:
        from evaluation import runner as R
        from superlidar.fusion import check_steady

        cpu = R.set_threads(args.threads)
        if not Path(args.data, "manifest.json").is_file():
            raise InputError(f"{args.data}: no manifest.json (build one with superlidar dataset build)")
        notes: list[str] = []
        methods = R.make_methods(R.parse_methods(args.methods), Path(args.weights), "pano", "cpu", cpu,
                                 notes, False, args.int8)
        if not methods:
            raise InputError("no methods to score (--methods)")
        if args.odometry_voxel is not None and args.fusion == "stored":
            raise InputError("--odometry-voxel needs --fusion sweeps or imu (the stored input is fused already)")
        if args.odometry_voxel is not None and not args.odometry_voxel > 0:
            raise InputError(f"--odometry-voxel {args.odometry_voxel}: a voxel size is a positive length")
        if args.steady and args.fusion != "imu":
            args.steady = 0                       # the whole-sweep fusions keep KISS-ICP's poses
        check_steady(args.steady)
        if not args.steady:
            args.vertical = 0
        check_steady(args.vertical, "--vertical")
        rows = motion_cost(Path(args.data), args.split, methods, args.limit, fusion=args.fusion,
                           voxel=args.odometry_voxel, steady=args.steady, vertical=args.vertical)
    except InputError as exc:
        print(f"motion_cost: {exc}", file=sys.stderr)
        return 2
    print(f"python -m evaluation.motion_cost --data {args.data} --split {args.split} "
          f"--methods {args.methods}{' --int8' if args.int8 else ''} --fusion {args.fusion}"
          f"{'' if args.odometry_voxel is None else f' --odometry-voxel {args.odometry_voxel:g}'}"
          f"{f' --steady {args.steady} --vertical {args.vertical}' if args.fusion == 'imu' else ''}"
          f"  ({cpu})\n")
    print(table(rows, methods))
    for n in notes:
        print(f"- {n}")
    if args.json:
        from superlidar.io.atomic import write_json

        write_json(args.json, {"rows": rows}, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
