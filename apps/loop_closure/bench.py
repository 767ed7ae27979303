"""The paper's loop-closure experiment on the simulator: environments x day / night / day-night,
at the two speeds of its speed table (0.73 and 1.52 m/s), ours vs ISC, IRIS and Scan Context.

Each drive goes out along the scene's path and back 1 m beside it (or around it when the path is
closed), so every place is revisited, in the opposite direction on the way back (a 360 deg
panorama must still recognise it). ``day`` and ``night`` are separate single-session runs; ``day-night`` queries
the night drive's keyframes against the day drive's (multi-session, the other session only).
Scenes are built from their kind with seed ``1000 + S`` (never the dataset's training scenes) and
the drives with seed ``S``. Bags are cached in ``--cache`` and reused.

Writes ``--json`` as ``{"runs": [{"env", "condition", "speed", "method", "detected", "tp", "fp",
"precision", "recall", "max_f1", "ms_per_query", "ms_check_per_query", "ate_odometry",
"ate_optimized", ...}]}`` (``ms_per_query``: the method; ``ms_check_per_query``: the geometric check) plus,
in ``--out``, a Markdown table ``loops.md`` and PR curves ``pr_<env>_<condition>_<speed>.png``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

DEFAULT_ENVS = "atrium,garden,plaza"
METHODS = ("ours", "isc", "iris", "sc")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    from .detect import DetectConfig

    parser.add_argument("--seed", type=int, default=0, help="fresh scenes (kind seed 1000+S) and drives")
    parser.add_argument("--json", default=None, metavar="FILE", help="results, machine-readable")
    parser.add_argument("--out", default="bench_loops", metavar="DIR", help="tables and PR curves")
    parser.add_argument("--cache", default=None, metavar="DIR",
                        help="where simulated bags are kept and reused (default: OUT/bags)")
    parser.add_argument("--envs", default=DEFAULT_ENVS, help="scene kinds (comma list)")
    parser.add_argument("--speeds", default="0.73,1.52", help="robot speeds in m/s (comma list)")
    parser.add_argument("--conditions", default="day,night,day-night", help="comma list")
    parser.add_argument("--methods", default="all", help="ours, isc, iris, sc (comma list) or all")
    parser.add_argument("--duration", type=float, default=90.0, help="out-and-back drives last at most this long (s); "
                        "closed paths are driven one whole lap")
    parser.add_argument("--densifier", default="auto", choices=("auto", "model", "ip_basic", "none"))
    parser.add_argument("--vocabulary", default=None, help="ORB vocabulary (default: shipped)")
    parser.add_argument("--radius", type=float, default=3.0, help="revisit radius (m): loops estimated farther "
                        "apart are rejected; a detection is true within it of the ground truth")
    parser.add_argument("--exclusion", type=float, default=30.0, help="time-exclusion window (s)")
    parser.add_argument("--kf-distance", type=float, default=1.0, help="keyframe every d metres")
    parser.add_argument("--sequence", action=argparse.BooleanOptionalAction, default=DetectConfig().sequence,
                        help="ours: rank the bag-of-words candidates by the query's and its predecessor's "
                        "scores (apps.loop_closure.database.sequence_scores)")
    parser.add_argument("--continuation", action=argparse.BooleanOptionalAction,
                        default=DetectConfig().continuation,
                        help="ours: after a loop, first verify the place it predicts for the next keyframe "
                        "(apps.loop_closure.detect.continuation)")
    parser.add_argument("--reuse-keyframes", action="store_true",
                        help="keep each drive's keyframes (ORB features, descriptors, clouds) in --cache "
                        "and reuse them when the bag, the densifier weights and the keyframe and ORB "
                        "settings are the same: detection settings can then be compared without "
                        "densifying again; the ORB and descriptor times are those of the run that "
                        "made them")
    parser.add_argument("--rrd", default=None, metavar="FILE",
                        help="Rerun recording of the first environment's night run")


def is_closed(path) -> bool:
    """Whether a drive path ends where it starts (a lap) rather than at another place."""
    wp = np.asarray(path, dtype=float)
    return bool(np.allclose(wp[0], wp[-1]))


def closed_path(scene, offset: float = 1.0, max_length: float | None = None) -> np.ndarray:
    """The scene's drive path, closed: itself if it already is (one lap), else out and back
    ``offset`` m to the left of the way out (a thin racetrack), the way out cut to
    ``max_length / 2`` so that the drive comes back within its duration. Reversing on the very
    same line would make the drive turn 180 deg on the spot in one sweep (the smoothed path has a
    cusp there), which no robot does and no LiDAR odometry follows."""
    wp = np.asarray(scene.drive_path, dtype=float)
    if is_closed(wp):
        return wp
    if max_length is not None:
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))]
        half = 0.5 * max_length
        if s[-1] > half:
            k = int(np.searchsorted(s, half))
            end = wp[k - 1] + (wp[k] - wp[k - 1]) * (half - s[k - 1]) / max(s[k] - s[k - 1], 1e-9)
            wp = np.concatenate([wp[:k], end[None]])
    d = np.diff(wp, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    seg_n = np.stack([-d[:, 1], d[:, 0]], 1)                   # left normal of each segment
    n = np.concatenate([seg_n[:1], seg_n[:-1] + seg_n[1:], seg_n[-1:]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    back = (wp + offset * n)[::-1]
    return np.concatenate([wp, back, wp[:1]])


def simulate(kind: str, seed: int, speed: float, condition: str, duration: float, cache: Path,
             whole_lap: bool = True, world: int | None = None):
    """(bag path, gt path) of one drive, simulated unless already in ``cache``. An out-and-back
    drive fits in ``duration``; a closed path is driven for one whole lap, however long
    (``whole_lap=False``: for ``duration`` at most). The scene is the kind's seed ``1000 +
    seed``, its fixed plan or with ``world`` a fresh layout (:func:`make_world`)."""
    from superlidar.sim.cli import simulate_bag
    from superlidar.sim.drives import make_drive
    from superlidar.sim.scenes import make_world

    tag = f"s{seed}" if world is None else f"w{world}_s{seed}"
    name = f"{kind}_{tag}_{speed:.2f}_{condition}_{duration:.0f}_back{'' if whole_lap else '_cut'}"
    bag = cache / name
    gt = Path(str(bag) + ".gt.tum")
    if bag.exists() and gt.exists():
        return bag, gt
    scene = make_world(kind, world, seed=1000 + seed)
    drive_seed = seed if condition == "day" else seed + 1     # the two drives differ a little
    # 0.85: the turns and the start and stop are slower than the cruise speed
    path = closed_path(scene, max_length=0.85 * speed * duration)
    drive = make_drive(scene, "robot", speed=speed, seed=drive_seed, waypoints=path, n_stops=0)
    dur = float(drive.duration if is_closed(scene.drive_path) and whole_lap
                else min(duration, drive.duration))
    simulate_bag(scene, seed=drive_seed, duration=dur, out=bag, condition=condition, drive=drive,
                 progress=True)
    return bag, gt


KEYFRAME_CACHE_VERSION = 2   # 2: keyframe time and pose at the fused cloud's instant


def keyframe_cache_path(bag: Path, kcfg, methods) -> Path:
    """Where :func:`cached_keyframes` keeps a drive's keyframes: the bag's name plus a hash of
    everything they depend on (the bag's size and time, the keyframe and ORB settings, whether
    ours is among the methods, the densifier weights' and their int8 calibration's bytes, whether
    the CPU runs bf16 natively: what the densifier's ``auto`` precision picks). Which descriptors a cached set
    holds is stored in it (``KeyframeSet.methods``)."""
    import hashlib
    from dataclasses import asdict

    from .orb import OrbConfig

    h = hashlib.sha256()
    files = sorted(bag.iterdir()) if bag.is_dir() else [bag]
    sizes = [(f.name, f.stat().st_size, int(f.stat().st_mtime)) for f in files]
    h.update(repr((KEYFRAME_CACHE_VERSION, sizes, asdict(kcfg), asdict(OrbConfig()),
                   "ours" in methods)).encode())
    if "ours" in methods and kcfg.densifier in ("auto", "model"):
        from densifier.infer import SHIPPED

        from densifier.int8 import calibration_path
        from superlidar.precision import bf16_supported

        w = Path(kcfg.weights) if kcfg.weights else SHIPPED["pano"]
        for f in (w, calibration_path(w)):    # the int8 calibration `auto` may run with
            if f.is_file():
                h.update(f.read_bytes())
        h.update(repr(bf16_supported("cpu")).encode())
    return bag.parent / f"{bag.name}.keyframes-{h.hexdigest()[:12]}.pkl"


def cached_keyframes(bag: Path, kcfg, methods, baselines, reuse: bool):
    """The drive's :class:`KeyframeSet`, built from the bag, or with ``reuse`` loaded from (or
    saved to) :func:`keyframe_cache_path`."""
    import pickle

    from superlidar.io import read_scans

    from .keyframes import add_descriptors, build_keyframes

    path = keyframe_cache_path(bag, kcfg, methods) if reuse else None
    if path is not None and path.is_file():
        with open(path, "rb") as f:
            ks = pickle.load(f)
        have = set(getattr(ks, "methods", ()))
        if set(methods) <= have:
            print(f"keyframes reused from {path}")
            return ks
        missing = set(methods) - have
        if "ours" not in missing:                # only descriptors: from the kept odometry
            print(f"keyframes reused from {path}; adding {', '.join(sorted(missing))}")
            ks = add_descriptors(ks, [list(read_scans(bag))], {m: baselines[m] for m in missing}, kcfg)
            _save(ks, path)
            return ks
        methods = sorted(set(methods) | have)    # made again, for all
    ks = build_keyframes([list(read_scans(bag))], kcfg, methods=tuple(methods), baselines=baselines)
    if path is not None:
        _save(ks, path)
    return ks


def _save(ks, path: Path) -> None:
    import pickle

    from superlidar.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            pickle.dump(ks, f, protocol=pickle.HIGHEST_PROTOCOL)


def _methods(text):
    from superlidar.errors import InputError

    names = list(METHODS) if text == "all" else [t.strip() for t in text.split(",") if t.strip()]
    if not names or any(n not in METHODS for n in names):
        raise InputError(f"unknown method in {text!r}; choose from {', '.join(METHODS)} or all")
    return names


def run(args) -> int:
    from superlidar.errors import InputError
    from superlidar.io.atomic import write_json, write_text
    from superlidar.odometry import read_tum
    from superlidar.sim.scenes import SCENE_KINDS

    from .detect import DetectConfig
    from .evaluate import plot_pr
    from .experiment import make_baselines, run_method
    from .keyframes import KeyframeConfig
    from .vocabulary import Vocabulary

    envs = [e.strip() for e in args.envs.split(",") if e.strip()]
    bad = [e for e in envs if e not in SCENE_KINDS]
    if bad:
        raise InputError(f"unknown scene kind {bad[0]}; choose from {', '.join(SCENE_KINDS)}")
    try:
        speeds = [float(s) for s in args.speeds.split(",") if s.strip()]
    except ValueError:
        raise InputError(f"--speeds must be numbers, got {args.speeds!r}") from None
    conditions = [c.strip() for c in args.conditions.split(",") if c.strip()]
    if any(c not in ("day", "night", "day-night") for c in conditions):
        raise InputError("--conditions are day, night and/or day-night")
    methods = _methods(args.methods)
    vocab = Vocabulary.load(args.vocabulary) if "ours" in methods else None
    out = Path(args.out)
    cache = Path(args.cache) if args.cache else out / "bags"
    cache.mkdir(parents=True, exist_ok=True)
    baselines = make_baselines()
    kcfg = KeyframeConfig(distance=args.kf_distance, densifier=args.densifier)
    rows, rrd_done = [], False
    t_start = time.time()
    for env in envs:
        for speed in speeds:
            need = {"day"} if conditions == ["day"] else set()
            for c in conditions:
                need |= {"day", "night"} if c == "day-night" else {c}
            kf, gts = {}, {}
            for cond in sorted(need):
                bag, gt = simulate(env, args.seed, speed, cond, args.duration, cache)
                kf[cond] = cached_keyframes(bag, kcfg, methods, baselines, args.reuse_keyframes)
                gts[cond] = read_tum(gt)
            curves = {}
            for cond in conditions:
                if cond == "day-night":
                    from .keyframes import KeyframeSet

                    a, b = kf["day"], kf["night"]
                    for k in b.keyframes:
                        k.session = 1
                    ks = KeyframeSet(a.keyframes + b.keyframes, a.densifier, a.odometry + b.odometry,
                                     a.sweep_stamps + b.sweep_stamps)
                    for i, k in enumerate(ks.keyframes):
                        k.index = i
                    g = [gts["day"], gts["night"]]
                    dcfg = DetectConfig(exclusion_s=args.exclusion, cross_session_only=True,
                                        sequence=args.sequence, continuation=args.continuation)
                    queries = ks.sessions() == 1
                else:
                    ks, g = kf[cond], [gts[cond]]
                    for i, k in enumerate(ks.keyframes):
                        k.index, k.session = i, 0
                    dcfg = DetectConfig(exclusion_s=args.exclusion, sequence=args.sequence,
                                        continuation=args.continuation)
                    queries = None
                dcfg.check.max_translation = args.radius   # one definition of a revisit
                results = []
                for m in methods:
                    res = run_method(ks, m, g, vocab, dcfg, args.radius, baselines, progress=True,
                                     queries=queries)
                    row = {"env": env, "condition": cond, "speed": speed, **res.row}
                    row["trajectory_length_m"] = float(sum(
                        np.linalg.norm(np.diff(gg[1][:, :3, 3], axis=0), axis=1).sum() for gg in g))
                    rows.append(row)
                    results.append(res)
                    curves[f"{m} ({cond})"] = res.pr_curve
                    row["pr_curve"] = np.round(res.pr_curve, 4).tolist()   # [score, P, R] rows
                    print(f"{env} {cond} {speed} m/s {m}: detected {row['detected']} "
                          f"({row['continued']} continued) TP {row['tp']} "
                          f"FP {row['fp']} P {row['precision']:.3f} R {row['recall']:.3f} "
                          f"maxF1 {row['max_f1']:.3f} {row['ms_per_query']:.1f} ms/query "
                          f"(+ check {row['ms_check_per_query']:.1f}) "
                          f"ATE {row['ate_odometry']:.3f} -> {row['ate_optimized']:.3f} m")
                if args.rrd and not rrd_done and cond == "night":
                    from .cli import log_rerun

                    log_rerun(args.rrd, ks, results)
                    rrd_done = True
                for k in ks.keyframes:      # restore for the next condition
                    k.session = 0
                if cond == "day-night":
                    for c2 in ("day", "night"):
                        for i, k in enumerate(kf[c2].keyframes):
                            k.index = i
            plot_pr(curves, out / f"pr_{env}_{speed:.2f}.png", f"{env}, {speed} m/s")
    write_text(out / "loops.md", table(rows))
    result = {"runs": rows, "seed": args.seed, "radius_m": args.radius, "exclusion_s": args.exclusion,
              "keyframe_distance_m": args.kf_distance, "wall_s": time.time() - t_start}
    if args.json:
        write_json(args.json, result)
    write_json(out / "bench_loops.json", result)
    print(table(rows))
    return 0


def table(rows) -> str:
    """The Markdown loop table (precision '-' where nothing was detected)."""
    def f(v, nd=3):
        return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))

    lines = ["| env | condition | speed m/s | method | detected | TP | FP | precision | recall | max F1 | "
             "ms/query | check ms | ATE odom m | ATE opt m |", "|" + "---|" * 14]
    for r in rows:
        lines.append(f"| {r['env']} | {r['condition']} | {r['speed']:.2f} | {r['method']} | {r['detected']} | "
                     f"{f(r['tp'])} | {f(r['fp'])} | {f(r['precision'] if r['detected'] else None)} | {f(r['recall'])} | "
                     f"{f(r['max_f1'])} | {f(r['ms_per_query'], 1)} | {f(r.get('ms_check_per_query'), 1)} | "
                     f"{f(r['ate_odometry'])} | "
                     f"{f(r['ate_optimized'])} |")
    return "\n".join(lines) + "\n"
