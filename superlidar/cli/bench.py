"""`superlidar bench ...`: the paper's tables and the fresh-seed benchmarks.

``bench densify``, ``frames``, ``motion`` and ``real`` score the densifiers (``evaluation/``);
``bench loops`` and ``bench lanes`` run the two applications' experiments (``evaluation/loops.py``,
``evaluation/lanes.py``). Every one takes ``--seed S`` (fresh data from that seed) and ``--json FILE``.
``bench all`` runs them all on fresh seeds and judges the targets (``evaluation/scoreboard.py``).
"""

from __future__ import annotations

import argparse
import copy
import dataclasses
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

from superlidar.cli.options import (LANE_PRECISION_HELP, add_precision_argument, add_world_seed,
                                    seed_and_world)
from superlidar.cli.checks import add_inputs, add_output, nonneg_int, positive_int
from superlidar.config import record, to_dict
from superlidar.errors import InputError


def _configs():
    from evaluation.config import (BenchDensifyConfig, BenchFramesConfig, BenchLanesConfig, BenchLoopsConfig,
                                   BenchMotionConfig, BenchRealConfig)

    from evaluation.config import BenchAllConfig

    return {"densify": BenchDensifyConfig, "frames": BenchFramesConfig, "motion": BenchMotionConfig,
            "real": BenchRealConfig, "loops": BenchLoopsConfig, "lanes": BenchLanesConfig,
            "all": BenchAllConfig}


CONFIGS = _configs()


def add_common(p, data_required: bool = True) -> None:
    """Options every densifier bench command shares (its knobs: :mod:`evaluation.config`)."""
    from evaluation.runner import DEFAULT_WEIGHTS

    if data_required:
        p.add_argument("--data", type=Path, default=None, help="dataset folder (with manifest.json)")
        p.add_argument("--seed", type=nonneg_int, default=None,
                       help="build fresh test data from this seed instead of --data: new layouts "
                            "of the scenes (world S), stops and noise drawn from S")
        add_output(p, "--cache", kind="resume", type=Path, default=None,
                   help="where --seed builds its data (default ~/.cache/superlidar/bench/world_S_...)")
        add_inputs(p, "data")
    p.add_argument("--weights", type=Path, default=DEFAULT_WEIGHTS, help="folder of checkpoints")
    p.add_argument("--device", default="cpu", help="torch device for learned methods (cpu, cuda)")
    p.add_argument("--threads", type=positive_int, default=2, help="CPU threads (torch and OpenCV)")
    p.add_argument("--bf16", action="store_true",
                   help="run the learned methods under bfloat16 autocast (CPUs with AMX, GPUs)")
    p.add_argument("--int8", action="store_true",
                   help="run our rows' calibrated blocks in int8 (CPU), from the calibration beside "
                        "their weights (superlidar quantize densifier)")
    add_output(p, "--md", kind="file", type=Path, default=None, help="also write the markdown table here")
    add_output(p, "--json", kind="file", type=Path, default=None, help="write the results as JSON here")
    add_output(p, "--rrd", kind="native", type=Path, default=None,
               help="Rerun recording of every scored image: input, each method, ground truth")
    add_inputs(p, lambda a: sorted(Path(a.weights).glob("*.pt")))   # a folder of checkpoints


def _scored(args) -> argparse.Namespace:
    """The flags with the config's keys beside them, as :mod:`evaluation.runner` reads them
    (``methods`` as its comma list)."""
    import dataclasses

    ns = argparse.Namespace(**vars(args))
    for f in dataclasses.fields(args.config):
        setattr(ns, f.name, getattr(args.config, f.name))
    ns.methods = ",".join(args.config.methods)
    return ns


def add_densify_arguments(p) -> None:
    add_common(p)
    add_output(p, "--fig", kind="dir", type=Path, default=None,
                   help="also draw Fig. 8 / Fig. 7 style PNGs of the first sample into this folder")


def run_densify(args) -> int:
    """Table I: densification methods compared (IP-basic, pNCNN, Sparse-to-Dense, LiDAR-Net, the
    authors' released network, ours without AFM / without DCM / full) on the static test samples."""
    args, given = _scored(args), args
    from evaluation import runner as R
    from evaluation import tables as T

    data, samples, methods, notes = R.prepare_static(args)
    from superlidar.viz import recording

    with recording(args.rrd, "superlidar-bench-densify") as rec:
        res, first = R.run_methods(methods, samples, f"sparse_{args.frames}", keep_first=args.fig is not None,
                                   desc="Table I", rec=rec, prefix="densify")
    rows = []
    for m in methods:
        rows += R.rows_of(m, res[None][m.key], frames=args.frames)
    cols = list(T.BASE_COLUMNS) + ["target"]
    head = T.header(T.command_line("bench densify", given), data.manifest_path, samples=len(samples),
                    mode=args.mode, split=args.split, input=f"{args.frames} sweeps")
    notes.append("masked: pixels with a ground-truth return, fixed scale raw/255; paper: all pixels, GT "
                 "min-max normalised per image (the authors' code); time: median per image, batch 1")
    T.emit("Table I: densification", head, rows, cols, args.md, args.json, notes,
           config=to_dict(given.config))
    if args.fig is not None and first is not None:
        from evaluation.figures import figures_from_outputs

        for p in figures_from_outputs(first, methods, args.fig, args.mode):
            print(f"figure: {p}")
    return 0


def add_frames_arguments(p) -> None:
    add_common(p)


def run_frames(args) -> int:
    """The 1/5/10-sweep table: the same methods fed 1, 5 and 10 accumulated sweeps, each scored
    against the dense ground truth in both protocols (masked and paper)."""
    args, given = _scored(args), args
    from evaluation import runner as R
    from evaluation import tables as T

    data, samples, methods, notes = R.prepare_static(args)
    from superlidar.viz import recording

    rows = []
    with recording(args.rrd, "superlidar-bench-frames") as rec:
        for n in args.frames:
            res, _ = R.run_methods(methods, samples, f"sparse_{n}", desc=f"{n} sweeps", rec=rec,
                                   prefix=f"frames/{n}_sweeps")
            for m in methods:
                rows += R.rows_of(m, res[None][m.key], frames=n)
    rows = [r for r in rows if r["target"] == "dense_intensity"]
    cols = ["frames"] + list(T.BASE_COLUMNS)
    head = T.header(T.command_line("bench frames", given), data.manifest_path, samples=len(samples),
                    mode=args.mode, split=args.split)
    T.emit("Sparse input of 1 / 5 / 10 sweeps", head, rows, cols, args.md, args.json, notes,
           config=to_dict(given.config))
    return 0


def add_motion_arguments(p) -> None:
    add_common(p)


def run_motion(args) -> int:
    """In motion: odometry-fused 5-sweep input of a moving sensor against the exact ground truth at
    the same pose (which the simulator can render and the paper could not measure), at each speed
    (0.7 and 1.5 m/s by default), for ours with and without motion augmentation in training."""
    args, given = _scored(args), args
    from evaluation import runner as R
    from evaluation import tables as T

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
                     "(--set fusion=imu, as superlidar densify fuses a bag with an IMU)")
    else:
        notes.append("input: the dataset's stored fused_5 (whole sweeps moved by their KISS-ICP "
                     "poses); --set fusion=imu fuses as superlidar densify does a bag with an IMU; "
                     "evaluation/motion_cost.py scores either against static twins")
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
    head = T.header(T.command_line("bench motion", given), data.manifest_path, samples=len(by_speed),
                    mode=args.mode, split=args.split,
                    input="odometry-fused 5 sweeps, moving" + (", IMU fusion" if args.fusion == "imu" else ""))
    T.emit("In motion: fused input vs exact moving ground truth", head, rows, cols, args.md, args.json, notes,
           config=to_dict(given.config))
    return 0


def _refused(args, data, samples: list) -> list:
    """The samples with their input fused again from their bags (``--set fusion=imu``)."""
    import tempfile

    from tqdm import tqdm

    from evaluation.refuse import RefusedSample, build_config

    if args.mode != "pano":
        raise InputError("fusion=imu scores panoramas (mode=pano)")
    cfg = build_config(data)
    with tempfile.TemporaryDirectory(prefix="bench_motion_") as tmp:
        return [RefusedSample(s, cfg, Path(tmp) / f"work{i}")
                for i, s in enumerate(tqdm(samples, desc="fusing again", unit="seq", leave=False))]


def add_real_arguments(p) -> None:
    from evaluation.runner import DEFAULT_REAL

    add_common(p, data_required=False)
    p.add_argument("--real", type=Path, default=DEFAULT_REAL, help="folder of the real sample data")
    p.add_argument("--seed", type=nonneg_int, default=0, help="seed of the hidden-pixel draw")


def run_real(args) -> int:
    """Leave-points-out test on real Livox frames: project each frame, hide a seeded share of the
    pixels that hold a return, densify the rest, and score the methods on the hidden pixels only
    (their true intensity is known; no dense ground truth exists for these frames)."""
    args, given = _scored(args), args
    import numpy as np

    from evaluation import metrics as M
    from evaluation import runner as R
    from evaluation import tables as T
    from evaluation.bench_real import project_real

    if not 0.0 < args.hide < 1.0:
        raise InputError("--hide must be in (0, 1)")
    keys = R.parse_methods(args.methods)
    cpu = R.set_threads(args.threads)
    notes: list[str] = []
    methods = R.make_methods(keys, args.weights, args.mode, args.device, cpu, notes, args.bf16,
                             args.int8)
    files = [Path(args.real) / f for f in args.files][: args.limit or None]
    per: dict[str, dict[str, list]] = {m.key: {"psnr": [], "rmse": [], "mae": [], "drmse": [], "ms": []}
                                       for m in methods}
    rows, pitches = [], {}
    from superlidar.viz import recording

    with recording(args.rrd, "superlidar-bench-real") as rec:
        for k, path in enumerate(files):
            inten, depth, pitch, n = project_real(path, args.mode, args.max_range)
            pitches[str(path.relative_to(args.real) if path.is_relative_to(args.real) else path)] = round(pitch, 2)
            valid = depth > 0
            rng = np.random.default_rng(args.seed + k)
            hidden = valid & (rng.random(valid.shape) < args.hide)
            if hidden.sum() < 10:
                raise InputError(f"{path}: too few returned pixels to hide")
            si = np.where(hidden, 0.0, inten).astype(np.float32)
            sd = np.where(hidden, 0.0, depth).astype(np.float32)
            imgs = {"full": inten, "input": si}
            for m in methods:
                if k == 0:
                    m.run(si, sd)  # warm-up: first call allocates
                out, ms = R.timed(m, si, sd)
                imgs[m.key] = out["intensity"]
                pi = np.clip(out["intensity"], 0.0, 1.0)
                for key, val in (("psnr", M.psnr(pi, inten, hidden)), ("rmse", M.rmse(pi, inten, hidden)),
                                 ("mae", M.mae(pi, inten, hidden)), ("drmse", M.rmse(out["depth"], depth, hidden)),
                                 ("ms", ms)):
                    per[m.key][key].append(val)
                rows.append({"method": m.name, "protocol": "masked", "psnr": per[m.key]["psnr"][-1], "ssim": None,
                             "rmse": per[m.key]["rmse"][-1], "mae": per[m.key]["mae"][-1], "ms": ms,
                             "device": m.device, "file": path.name, "returns": n,
                             "hidden_pixels": int(hidden.sum()), "hide": args.hide,
                             "depth_rmse_m": per[m.key]["drmse"][-1]})
            R.log_images(rec, k, f"real/{path.stem}", imgs)
    for m in methods:
        d = per[m.key]
        rows.append({"method": m.name, "protocol": "masked", "psnr": float(np.mean(d["psnr"])), "ssim": None,
                     "rmse": float(np.mean(d["rmse"])), "mae": float(np.mean(d["mae"])),
                     "ms": float(np.median(d["ms"])), "device": m.device, "file": "mean",
                     "hide": args.hide, "depth_rmse_m": float(np.mean(d["drmse"]))})
    notes.append("scored on the hidden pixels only (masked protocol); the 'paper' protocol and SSIM need a "
                 "dense ground truth, which these frames do not have")
    notes.append(f"clouds pitched up by (deg): {pitches}")
    cols = ["file"] + list(T.BASE_COLUMNS)
    import hashlib

    head = T.header(T.command_line("bench real", given), None, mode=args.mode, hide=args.hide, seed=args.seed,
                    files=[str(f) for f in args.files])
    # no manifest here: the hash of the files' own hashes stands for it
    head["manifest_sha256"] = hashlib.sha256("\n".join(T.file_sha256(f) or "" for f in files).encode()).hexdigest()
    T.emit("Real Livox frames: leave-points-out", head, rows, cols, args.md, args.json, notes,
           pitch_deg=pitches, config=to_dict(given.config))
    return 0


def add_loops_arguments(parser: argparse.ArgumentParser) -> None:
    add_world_seed(parser, "the drives")
    add_output(parser, "--json", kind="file", default=None, metavar="FILE", help="results, machine-readable")
    add_output(parser, "--out", kind="resume", default="bench_loops", metavar="DIR",
               help="tables, PR curves and config.yaml (and the simulated bags without --cache)")
    add_output(parser, "--cache", kind="resume", default=None, metavar="DIR",
                        help="where simulated bags are kept and reused (default: OUT/bags)")
    parser.add_argument("--vocabulary", default=None, help="ORB vocabulary (default: shipped)")
    add_inputs(parser, "vocabulary")
    parser.add_argument("--reuse-keyframes", action="store_true",
                        help="keep each drive's keyframes (ORB features, descriptors, clouds) in --cache "
                        "and reuse them when the bag, the densifier weights and the keyframe and ORB "
                        "settings are the same: detection settings can then be compared without "
                        "densifying again; the ORB and descriptor times are those of the run that "
                        "made them")
    add_output(parser, "--rrd", kind="native", default=None, metavar="FILE",
                        help="Rerun recording of the first environment's night run")


def _loop_methods(text):
    from apps.loop_closure.experiment import METHODS

    names = list(METHODS) if text == "all" else [t.strip() for t in text.split(",") if t.strip()]
    if not names or any(n not in METHODS for n in names):
        raise InputError(f"unknown method in {text!r}; choose from {', '.join(METHODS)} or all")
    return names


def run_loops(args) -> int:
    """The paper's loop-closure experiment on the simulator: environments x day / night / day-night,
    at the two speeds of its speed table (0.73 and 1.52 m/s), ours vs ISC, IRIS and Scan Context.

    Each drive goes out along the scene's path and back 1 m beside it (or around it when the path is
    closed), so every place is revisited, in the opposite direction on the way back (a 360 deg
    panorama must still recognise it). ``day`` and ``night`` are separate single-session runs; ``day-night`` queries
    the night drive's keyframes against the day drive's (multi-session, the other session only).
    Scenes are built from their kind with seed ``1000 + S`` (never the dataset's training scenes),
    with ``--seed S`` as fresh layouts of world S (without it: the fixed plans and S = 0), and the
    drives with seed ``S``. ``route=long``: one long drive per speed and condition instead, laps
    both ways round the long world of world S (:mod:`superlidar.sim.long_world`) for
    ``duration`` s. Bags are cached in ``--cache`` and reused.

    Writes ``--json`` as ``{"runs": [{"env", "condition", "speed", "method", "detected", "tp", "fp",
    "precision", "recall", "max_f1", "ms_per_query", "ms_check_per_query", "ate_odometry",
    "ate_optimized", "rpe_t_odometry", "rpe_r_odometry", "rpe_t_optimized", "rpe_r_optimized",
    ...}]}`` (ATE: evo's APE, Umeyama-aligned; RPE: per 10 m, translation m and rotation deg;
    ``ms_per_query``: the method; ``ms_check_per_query``: the geometric check) plus,
    in ``--out``, a Markdown table ``loops.md`` and PR curves ``pr_<env>_<condition>_<speed>.png``."""
    from superlidar.io.atomic import write_json, write_text
    from superlidar.odometry import read_tum
    from superlidar.sim.loop_drive import simulate_long_drive, simulate_loop_drive
    from superlidar.sim.scenes import SCENE_KINDS

    from evaluation.loops import (cached_keyframes, condition_keyframes, loop_sources, source_name,
                                  table, threshold_keys)

    from apps.loop_closure.detect import threshold_key
    from apps.loop_closure.viz import plot_pr
    from apps.loop_closure.experiment import make_baselines, run_method
    from superlidar.sim.drives import ROBOT
    from apps.loop_closure.vocabulary import Vocabulary

    cfg = args.config
    seed, world = seed_and_world(args.seed)
    envs = ["long"] if cfg.route == "long" else cfg.envs
    bad = [e for e in envs if e not in SCENE_KINDS and cfg.route != "long"]
    if bad or not envs:
        raise InputError(f"unknown scene kind {bad[0] if bad else '(none)'}; choose from "
                         f"{', '.join(SCENE_KINDS)}")
    speeds, conditions = cfg.speeds, cfg.conditions
    methods = _loop_methods(",".join(cfg.methods))
    radius = cfg.detect.check.max_translation    # one definition of a revisit
    kcfg = cfg.keyframes
    sources = loop_sources(cfg) if "ours" in methods else [kcfg.densifier]
    missing = [k for k in threshold_keys(methods, sources) if k not in cfg.detect.thresholds]
    if missing:     # before any work: each method's threshold is chosen on val drives
        raise InputError(f"detect.thresholds has no {missing[0]!r}: choose it on val drives "
                         f"(python -m evaluation.loop_thresholds) or set it")
    vocab = Vocabulary.load(args.vocabulary) if "ours" in methods else None
    out = Path(args.out)
    cache = Path(args.cache) if args.cache else out / "bags"
    cache.mkdir(parents=True, exist_ok=True)
    record(cfg, out)
    baselines = make_baselines(mount_height=ROBOT.mount_height)   # simulate_loop_drive's robot
    rows, rrd_done = [], False
    t_start = time.time()
    for env in envs:
        for speed in speeds:
            need = {"day"} if conditions == ["day"] else set()
            for c in conditions:
                need |= {"day", "night"} if c == "day-night" else {c}
            kf, gts = {}, {}            # kf[source][condition]: the drive's keyframes
            for cond in sorted(need):
                if cfg.route == "long":
                    bag, gt = simulate_long_drive(seed, speed, cond, cfg.duration, cache, world,
                                                  cfg.long)
                else:
                    bag, gt = simulate_loop_drive(env, seed, speed, cond, cfg.duration, cache,
                                                  world=world)
                gts[cond] = read_tum(gt)
                first = None
                for src in sources:     # the first holds the descriptors; the rest its odometry
                    scfg = dataclasses.replace(kcfg, densifier=src)
                    ms = methods if first is None else ["ours"]
                    ks = cached_keyframes(bag, scfg, ms, baselines, args.reuse_keyframes,
                                          odometry=None if first is None else first.odometry[0])
                    kf.setdefault(src, {})[cond] = ks
                    first = first or ks
            curves = {}
            for cond in conditions:
                g = [gts["day"], gts["night"]] if cond == "day-night" else [gts[cond]]
                dcfg = copy.deepcopy(cfg.detect)
                dcfg.cross_session_only = cond == "day-night"
                results = []
                runs = [(m, sources[0]) for m in methods if m != "ours"]
                runs = [("ours", src) for src in sources if "ours" in methods] + runs
                for m, src in runs:
                    ks, queries = condition_keyframes(kf[src], cond)
                    res = run_method(ks, m, g, vocab, dcfg, radius, baselines, progress=True,
                                     queries=queries)
                    row = {"env": env, "condition": cond, "speed": speed, **res.row,
                           "source": source_name(ks.densifier) if m == "ours" else "fused cloud",
                           "threshold_key": threshold_key(m, ks.densifier),
                           "threshold": float(dcfg.thresholds[threshold_key(m, ks.densifier)])}
                    row["trajectory_length_m"] = float(sum(
                        np.linalg.norm(np.diff(gg[1][:, :3, 3], axis=0), axis=1).sum() for gg in g))
                    rows.append(row)
                    results.append(res)
                    label = m if m != "ours" or len(sources) == 1 else f"ours[{row['source']}]"
                    curves[f"{label} ({cond})"] = res.pr_curve
                    row["pr_curve"] = np.round(res.pr_curve, 4).tolist()   # [score, P, R] rows
                    row["candidates"] = res.extra.get("candidates", [])  # [score, true]: the sweep's
                    print(f"{env} {cond} {speed} m/s {label}: detected {row['detected']} "
                          f"({row['continued']} continued) TP {row['tp']} "
                          f"FP {row['fp']} P {row['precision']:.3f} R {row['recall']:.3f} "
                          f"maxF1 {row['max_f1']:.3f} {row['ms_per_query']:.1f} ms/query "
                          f"(+ check {row['ms_check_per_query']:.1f}) "
                          f"ATE {row['ate_odometry']:.3f} -> {row['ate_optimized']:.3f} m, "
                          f"RPE/10 m {row['rpe_t_odometry']:.3f} -> {row['rpe_t_optimized']:.3f} m")
                if args.rrd and not rrd_done and cond == "night":   # the first source's runs
                    from apps.loop_closure.viz import record as record_rrd

                    first = [r for (m, src), r in zip(runs, results) if src == sources[0]]
                    record_rrd(args.rrd, condition_keyframes(kf[sources[0]], cond)[0], first)
                    rrd_done = True
            plot_pr(curves, out / f"pr_{env}_{speed:.2f}.png", f"{env}, {speed} m/s")
    write_text(out / "loops.md", table(rows))
    result = {"runs": rows, "seed": seed, "world": world, "radius_m": radius,
              "exclusion_s": cfg.detect.exclusion_s, "keyframe_distance_m": kcfg.distance,
              "wall_s": time.time() - t_start, "config": to_dict(cfg)}
    if args.json:
        write_json(args.json, result)
    write_json(out / "bench_loops.json", result)
    print(table(rows))
    return 0


def add_lanes_arguments(p: argparse.ArgumentParser) -> None:
    add_world_seed(p, "the drives")
    add_output(p, "--json", kind="file", default=None, help="write the results here")
    p.add_argument("--weights", default=None, help="lane model (default: shipped)")
    p.add_argument("--densifier", default=None, help="views densifier (default: shipped)")
    add_output(p, "--work", kind="resume", default=None,
               help="keep the simulated bags here (default: a temp dir)")
    add_output(p, "--rrd", kind="native", default=None,
               help="Rerun recording of the replays (of the first of sources)")
    add_output(p, "--figures", kind="dir", default=None,
                   help="write every 10th frame of each scenario (labels white, detections in colour) "
                        "here; with --data, a day and a night grid of the split")
    add_precision_argument(p, LANE_PRECISION_HELP)
    p.add_argument("--threads", type=positive_int, default=2)
    add_inputs(p, "weights", "densifier", "data")
    p.add_argument("--data", default=None,
                   help="score a split of a lane dataset (superlidar dataset lanes) instead of "
                        "simulating drives: rows per condition, road and lane count")
    p.add_argument("--split", default="test", choices=("train", "val", "test"),
                   help="the split scored with --data")


def _run_lanes_split(args) -> int:
    """TuSimple scores of the lane model on a dataset split, per condition / road / lane count;
    ``fps`` is the lane model's at batch 1 on these views."""
    import numpy as np
    import torch

    from apps.lanes import data as D
    from apps.lanes.replay import LanePipeline
    from evaluation.lanes import split_groups, split_views, write_split_figures
    from apps.lanes.train import score_lanes
    from superlidar.io.atomic import write_json

    torch.set_num_threads(max(1, args.threads))
    pipe = LanePipeline(args.weights, args.densifier, precision=args.precision,
                        **args.config.detect.pipeline_kwargs())
    model, source, path = pipe.model, pipe.source, pipe.path
    man = D.read_manifest(args.data)
    inputs, recs, paints = split_views(pipe, args.data, args.split)
    by_id = {s["id"]: s for s in man["samples"]}
    samples = [by_id[r["raw_file"]] for r in recs]
    dets, times = [], []
    for x, paint in zip(inputs, paints):
        lanes, ms = pipe.detect_encoded(x, paint)
        dets.append(lanes)
        times.append(ms / 1000.0)
    fps = 1.0 / float(np.mean(times))
    runs = []
    for name, idx in split_groups(samples).items():
        sc = score_lanes([dets[i] for i in idx], [recs[i] for i in idx], model.cfg.img_w)
        runs.append({"scenario": name, "accuracy": sc.accuracy, "fdr": sc.fdr, "fnr": sc.fnr,
                     "f1": sc.f1, "fps": fps, "frames": len(idx)})
    if args.figures:
        write_split_figures(Path(args.figures), args.split, inputs, dets, recs, samples)
    print(f"{args.split} split of {args.data} ({source}, {path.name})")
    print(f"{'rows':<13} {'accuracy':>9} {'FDR':>7} {'FNR':>7} {'FPS':>6} frames")
    for r in runs:
        print(f"{r['scenario']:<13} {100 * r['accuracy']:8.2f}% {100 * r['fdr']:6.2f}% "
              f"{100 * r['fnr']:6.2f}% {r['fps']:6.1f} {r['frames']:>6}")
    if args.json:
        write_json(args.json, {"data": str(args.data), "split": args.split, "source": source,
                               "weights": str(path), "runs": runs})
    return 0


def run_lanes(args) -> int:
    """The paper's lane table (Sec. IV-B-2): accuracy, FDR, FNR and FPS per scenario and image
    source (``sources``: :mod:`apps.lanes.sources`), every source scored on the same drives.

    With ``--seed S`` fresh layouts of world S (the same lane count and shape); without it the
    fixed plans and S = 0. The scenarios, seeds and timings: :mod:`evaluation.lanes`."""
    import torch

    from evaluation.config import BenchLanesConfig

    cfg = args.config
    given = {item.split("=", 1)[0].strip().split(".")[0] for item in args.overrides or ()}
    default = BenchLanesConfig()
    if args.data is not None and ("fusion" in given or cfg.fusion != default.fusion
                                  or "sources" in given or cfg.sources != default.sources
                                  or args.seed is not None):
        raise InputError("--seed, fusion.* and sources apply to the fresh drives: the --data "
                         "split's views are built and fused already")
    if args.data is not None:
        return _run_lanes_split(args)
    fusion = cfg.fusion.checked(("imu", "odometry"))
    if not cfg.sources or len(set(cfg.sources)) != len(cfg.sources):
        raise InputError(f"sources must name each image source once, got {cfg.sources}")

    from evaluation.lanes import run_scenario
    from apps.lanes.sources import source_pipeline
    from superlidar import viz
    from superlidar.io.atomic import write_json

    seed, world = seed_and_world(args.seed)
    torch.set_num_threads(max(1, args.threads))
    pipes = {s: source_pipeline(s, args.weights, args.densifier, args.precision, cfg.detect)
             for s in cfg.sources}
    runs = []
    with tempfile.TemporaryDirectory(prefix="lanes_bench_") as tmpdir, \
            viz.recording(args.rrd, "superlidar-bench-lanes", "lanes") as rec:
        work = Path(args.work) if args.work else Path(tmpdir)
        work.mkdir(parents=True, exist_ok=True)
        from tqdm import tqdm

        for name in tqdm(cfg.scenarios, desc="bench lanes", unit="scenario"):
            runs += run_scenario(name, seed, work, pipes, cfg.duration, cfg.speed,
                                 cfg.mount_height, cfg.mount_pitch, rec, args.figures,
                                 fusion.fuse, fusion.steady, fusion.vertical, world=world)
    print(f"{'scenario':<11} {'source':<9} {'accuracy':>9} {'FDR':>7} {'FNR':>7} {'FPS':>6} "
          f"{'replay Hz':>9} {'after 1st':>9} frames")
    for r in runs:
        print(f"{r['scenario']:<11} {r['source']:<9} {100 * r['accuracy']:8.2f}% "
              f"{100 * r['fdr']:6.2f}% {100 * r['fnr']:6.2f}% {r['fps']:6.1f} "
              f"{r['replay_hz']:9.2f} {r['steady_hz']:9.2f} {r['frames']:>6}")
    if args.json:
        write_json(args.json, {"seed": seed, "world": world, "runs": runs, "config": to_dict(cfg)})
    return 0


def _quick_help() -> str:
    from evaluation.config import QUICK

    return ("a smaller run (about 10 minutes a seed on 2 cores against about an hour): sets " +
            ", ".join(QUICK) + " before --config / --set; the other tables keep their defaults")


def add_all_arguments(p: argparse.ArgumentParser) -> None:
    from evaluation.runner import DEFAULT_REAL

    p.add_argument("--seed", type=nonneg_int, nargs="+", action="extend", required=True,
                   metavar="S", help="fresh seeds (one or more, or --seed repeated): every table "
                                     "runs on each; the page gives the mean and min-max over them")
    p.add_argument("--quick", action="store_true", help=_quick_help())
    add_output(p, "--json", kind="file", type=Path, default=None,
               help="the scoreboard, every table's rows per seed and over the seeds (strict JSON)")
    add_output(p, "--md", kind="file", type=Path, default=None,
               help="the page, then every table's rows over the seeds, as markdown")
    add_output(p, "--work", kind="resume", type=Path, default=None,
               help="each table's JSON and log per seed and the loop table's folders (default: a "
                    "temporary folder, removed at the end)")
    add_output(p, "--cache", kind="resume", type=Path, default=None,
               help="the simulated data of the fresh seeds, kept and reused by a later run "
                    "(default: inside --work)")
    p.add_argument("--weights", type=Path, default=None,
                   help="folder of checkpoints for every table (densifier_*.pt, lanes_laneatt.pt; "
                        "default: the shipped weights/): a missing one leaves its rows not run")
    p.add_argument("--real", type=Path, default=DEFAULT_REAL, help="folder of the real sample data")
    p.add_argument("--threads", type=positive_int, default=2, help="CPU threads (torch and OpenCV)")


def _table_argv(table: str, seed: int, cfg, args, work: Path, cache: Path) -> tuple[list, list]:
    """``(argv, outputs)`` of one table's bench command: its config as ``--set`` items (only what
    differs from that command's defaults), the seed and the weights; ``outputs``: the options that
    only say where results and data go (left out of the command shown)."""
    from superlidar.config import changes

    argv = ["bench", table, "--seed", str(seed)]
    for item in changes(getattr(cfg, table)):
        argv += ["--set", item]
    w = args.weights
    if table in ("densify", "frames", "motion", "real"):
        argv += ["--threads", str(args.threads)] + (["--weights", str(w)] if w else [])
    if table == "real":
        argv += ["--real", str(args.real)]
    if table == "lanes":
        argv += ["--threads", str(args.threads)]
        if w:
            argv += ["--weights", str(w / "lanes_laneatt.pt"), "--densifier", str(w / "densifier_views.pt")]
    if table == "loops" and w:
        argv += ["--set", f"keyframes.weights={w / 'densifier_pano.pt'}"]
    outputs = ["--json", str(work / f"{table}_{seed}.json")]
    scenes = getattr(getattr(cfg, table), "seed_scenes", None)
    if table in ("densify", "frames", "motion"):
        sub = getattr(cfg, table)
        kind = "motion" if table == "motion" else "static"
        tag = "-".join(scenes) if scenes else "test"
        outputs += ["--cache", str(cache / f"{kind}_{seed}_gt{sub.seed_sweeps_gt}_{tag}")]
    if table == "loops":
        outputs += ["--out", str(work / f"loops_{seed}"), "--cache", str(cache / "loops")]
    return argv, outputs


def _run_table(table: str, seed: int, cfg, args, work: Path, cache: Path):
    """One table on one seed, in this process, its printout to ``work/<table>_<seed>.log``: a
    :class:`~evaluation.scoreboard.TableRun` with its rows, or "not run" and why."""
    import contextlib
    import json
    import shlex
    import traceback

    from evaluation.scoreboard import TableRun, rows_of

    t0 = time.time()
    if table == "speed":
        from evaluation.speed.densifier import pano_rows

        from superlidar.config import changes

        sets = ["tables=[speed]"] + [f"speed.{item}" for item in changes(cfg.speed)]
        command = shlex.join(["superlidar", "bench", "all", "--seed", str(seed),
                              *[x for item in sets for x in ("--set", item)]])
        run = TableRun(table, seed, command)
        try:
            weights = args.weights / "densifier_pano.pt" if args.weights else None
            if weights is not None and not weights.is_file():
                raise InputError(f"no checkpoint {weights}")
            run.rows = pano_rows(weights, args.threads, cfg.speed.reps, cfg.speed.warmup)
        except InputError as exc:
            run.status, run.reason = "not run", str(exc)
        run.wall_s = time.time() - t0
        return run
    from superlidar.cli import parse_args
    from superlidar.cli.checks import check_args

    argv, outputs = _table_argv(table, seed, cfg, args, work, cache)
    run = TableRun(table, seed, shlex.join(["superlidar", *argv]))
    log = work / f"{table}_{seed}.log"
    try:
        with open(log, "w") as fh, contextlib.redirect_stdout(fh):
            sub, fn = parse_args(f"bench {table}", argv[2:] + outputs + ["--overwrite"])
            check_args(sub)
            fn(sub)
        result = json.loads(Path(outputs[1]).read_text())
        run.rows, run.notes = rows_of(result), list(result.get("notes") or [])
    except InputError as exc:
        run.status, run.reason = "not run", str(exc)
    except Exception as exc:      # a table that fails is a row "not run", never the whole board
        with open(log, "a") as fh:
            traceback.print_exc(file=fh)
        run.status, run.reason = "not run", f"failed: {type(exc).__name__}: {exc} (see {log.name})"
    run.wall_s = time.time() - t0
    return run


def _resumed(work: Path, table: str, seed: int, command: str):
    """The run of ``table`` on ``seed`` that ``work`` kept from an earlier ``bench all`` with the
    same command (a table that ran; one not run is tried again), else None."""
    import json

    from evaluation.scoreboard import run_from_record

    p = work / f"{table}_{seed}.run.json"
    try:
        data = json.loads(p.read_text())
    except (OSError, ValueError):
        return None
    if data.get("command") != command or data.get("status") != "ok":
        return None
    run = run_from_record(data)
    run.notes = [*run.notes, f"reused from {p.name} (an earlier bench all in --work)"]
    return run


def run_all(args) -> int:
    """One scoreboard: every table with its defaults (or ``--quick``'s cuts) on fresh worlds of
    each ``--seed``, run in this process, and one page: each target of the issues, its value
    (mean and min-max over the seeds), pass, fail or not run (with the reason), and the command
    that reproduces its table.

    The page (``--md``) and ``--json`` are written again after every table, marked partial until
    the last, so an interrupted run keeps what it measured; with ``--work`` a rerun of the same
    command reuses each table that ran."""
    import datetime
    import shlex
    import shutil

    from evaluation import scoreboard as SB
    from evaluation import tables as T
    from evaluation.config import QUICK, BenchAllConfig
    from superlidar.config import resolve
    from superlidar.io.atomic import write_json, write_text
    from superlidar.precision import bf16_supported

    seeds = list(args.seed)
    if len(set(seeds)) != len(seeds):
        raise InputError(f"--seed lists a seed twice: {' '.join(map(str, seeds))}")
    if args.weights is not None and not Path(args.weights).is_dir():
        raise InputError(f"--weights {args.weights}: not a folder")
    cfg = resolve(BenchAllConfig, args.config_file, list(QUICK if args.quick else ()) +
                  list(args.overrides or ()))
    given = ["superlidar", "bench", "all", "--seed", *map(str, seeds)] + (["--quick"] if args.quick else [])
    if args.threads != 2:
        given += ["--threads", str(args.threads)]
    for flag, value in (("--weights", args.weights), ("--config", args.config_file)):
        if value is not None:
            given += [flag, str(value)]
    given += [x for item in args.overrides or () for x in ("--set", item)]
    m = T.machine()
    head = {"command": shlex.join(given), "seeds": seeds, "quick": bool(args.quick),
            "date": datetime.datetime.now(datetime.timezone.utc).strftime("%Y-%m-%d %H:%M UTC"),
            "machine": f"{m['cpu']} ({m['cores']} cores, {args.threads} threads, "
                       f"{'native' if bf16_supported('cpu') else 'no native'} bf16), {m['os']}",
            "machine_info": m, "wall_s": 0.0, "config": to_dict(cfg)}
    todo = [(seed, t) for seed in seeds for t in SB.TABLES if t in cfg.tables]
    t_start = time.time()
    tmp = Path(tempfile.mkdtemp(prefix="bench_all_")) if args.work is None else None
    work = Path(args.work) if args.work else tmp
    work.mkdir(parents=True, exist_ok=True)
    cache = Path(args.cache) if args.cache else work / "cache"
    runs: list = []

    def publish(final: bool) -> str:
        head["wall_s"] = time.time() - t_start
        head["partial"] = None if final else f"{len(runs)} of {len(todo)} table runs done"
        verdicts = SB.judge_all(runs, pending={t for _, t in todo[len(runs):]})
        text = SB.page(verdicts, runs, head)
        rep = SB.report(verdicts, runs, head)
        if args.md:
            write_text(args.md, text + "\n" + SB.tables_markdown(rep["aggregate"]))
        if args.json:
            write_json(args.json, rep)
        return text

    try:
        for seed, table in todo:
            print(f"bench all: seed {seed}, {table} ...", file=sys.stderr, flush=True)
            argv = None if table == "speed" else _table_argv(table, seed, cfg, args, work, cache)[0]
            run = _resumed(work, table, seed, shlex.join(["superlidar", *argv])) if argv and args.work \
                else None
            if run is None:
                run = _run_table(table, seed, cfg, args, work, cache)
                if args.work:
                    write_json(work / f"{table}_{seed}.run.json", SB.run_record(run))
            print(f"bench all: seed {seed}, {table}: {run.status}"
                  f"{' (' + run.reason + ')' if run.reason else ''}, {run.wall_s:.0f} s",
                  file=sys.stderr, flush=True)
            runs.append(run)
            if len(runs) < len(todo):
                publish(final=False)
    finally:
        if tmp is not None:
            shutil.rmtree(tmp, ignore_errors=True)
    text = publish(final=True)
    sys.stdout.write(text)
    sys.stdout.flush()
    return 0
