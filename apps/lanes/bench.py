"""The paper's lane table (Sec. IV-B-2): accuracy, FDR, FNR and FPS per scenario.

Four scenarios, each a fresh simulated street drive built from ``--seed`` (street seeds
``1000 + 16 seed + offset``, never used by the dataset, whose street scenes use seeds 0..7):
``day`` (2 lanes, straight, sunlight), ``night`` (2 lanes, straight, no sunlight), ``curved``
(2 lanes, curved, night) and ``multi-lane`` (4 lanes, straight, night). Each drive is written to a
real bag and replayed exactly as ``superlidar lanes`` does (KISS-ICP fusion of 5 sweeps, front
view, views densifier, lane model); labels are the scene's 3D lanes projected at the true poses.
The TuSimple metric at 480 px width; ``fps`` is the lane model's (network + decoding + NMS, batch
1, with the refinement and the visibility step after it), ``replay_hz`` the whole bag-to-lanes
loop (the first N sweeps read before the first frame included; the networks loaded and warmed up
before it, ``LanePipeline.warm_up``), ``steady_hz`` the same after the
first frame, the rate of a long drive. With ``--data DIR`` the model is scored on a split
of a lane dataset instead (``--split test``), with rows per condition, road shape and lane count.
"""

from __future__ import annotations

import argparse
import tempfile
from pathlib import Path

from apps.lanes.replay import LANE_PRECISION_HELP, add_decoding_arguments
from superlidar.errors import InputError
from superlidar.odometry import STEADY_HISTORY, VERTICAL_HISTORY
from superlidar.precision import add_precision_argument

SCENARIOS = {  # name -> (seed offset, condition); street lanes = 1 + seed % 4, curved if (seed // 4) % 2
    "day": (1, "day"),
    "night": (9, "night"),
    "curved": (5, "night"),
    "multi-lane": (3, "night"),
}


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seed", type=int, default=0, help="builds fresh drives from this seed")
    p.add_argument("--json", default=None, help="write the results here")
    p.add_argument("--scenarios", nargs="+", choices=list(SCENARIOS), default=list(SCENARIOS))
    p.add_argument("--duration", type=float, default=6.0, help="seconds of driving per scenario")
    p.add_argument("--fuse", choices=("imu", "odometry"), default=None,
                   help="fresh drives' fusion: point by point with the IMU's gyro (the default, as "
                        "superlidar lanes runs on a bag with an IMU), or whole sweeps by KISS-ICP poses")
    p.add_argument("--steady", type=int, default=None, metavar="N",
                   help="fresh drives, imu fusion: KISS-ICP's positions over the last N sweeps refit "
                        "to one velocity, the height from the accelerometer (default: 12, as superlidar "
                        "lanes; 0: KISS-ICP's own)")
    p.add_argument("--vertical", type=int, default=None, metavar="N",
                   help="fresh drives, imu fusion: the height from the accelerometer over the last N "
                        "sweeps (default: 15, as superlidar lanes; 0: the steady refit's)")
    p.add_argument("--speed", type=float, default=1.5, help="m/s")
    p.add_argument("--mount-height", type=float, default=1.7, help="sensor height (m)")
    p.add_argument("--mount-pitch", type=float, default=15.0, help="sensor pitch (deg, forward-down)")
    p.add_argument("--weights", default=None, help="lane model (default: shipped)")
    p.add_argument("--densifier", default=None, help="views densifier (default: shipped)")
    p.add_argument("--conf", type=float, default=None,
                   help="the lane model's confidence threshold (default: the one stored with its weights)")
    add_decoding_arguments(p)
    p.add_argument("--source", choices=("densified", "densified-l2", "sparse"), default=None,
                   help="the lane model's input (default: what it was fine-tuned on)")
    p.add_argument("--work", default=None, help="keep the simulated bags here (default: a temp dir)")
    p.add_argument("--rrd", default=None, help="Rerun recording of the replays")
    p.add_argument("--figures", default=None,
                   help="write every 10th frame of each scenario (labels white, detections in colour) "
                        "here; with --data, a day and a night grid of the split")
    add_precision_argument(p, LANE_PRECISION_HELP)
    p.add_argument("--no-refine", action="store_true",
                   help="score the lanes as the model drew them, without apps/lanes/refine.py")
    p.add_argument("--no-visibility", action="store_true",
                   help="score every detected point, without apps/lanes/visible.py (default: points "
                        "hidden from the sensor left out, as the labels leave them)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--data", default=None,
                   help="score a split of a lane dataset (superlidar dataset lanes) instead of "
                        "simulating drives: rows per condition, road and lane count")
    p.add_argument("--split", default="test", choices=("train", "val", "test"),
                   help="the split scored with --data")


def scenario_seed(seed: int, name: str) -> int:
    return 1000 + 16 * int(seed) + SCENARIOS[name][0]


def run_scenario(name: str, seed: int, work: Path, pipeline, duration: float, speed: float,
                 mount_height: float, mount_pitch: float, rec=None, figures: Path | None = None,
                 fuse: str = "odometry", steady: int = STEADY_HISTORY,
                 vertical: int = VERTICAL_HISTORY, world: int | None = None) -> dict:
    """One scenario's drive simulated, replayed and scored: street ``scenario_seed(seed, name)``,
    its fixed layout or with ``world`` a fresh one (the same lane count and shape)."""
    from apps.lanes.replay import replay_bag
    from superlidar.sim.cli import simulate_bag
    from superlidar.sim.scenes import make_world

    s = scenario_seed(seed, name)
    bag = work / (f"{name}_{s}" if world is None else f"{name}_w{world}_{s}")
    scene = "street" if world is None else make_world("street", world, seed=s)
    res = simulate_bag(scene, seed=s, duration=duration, out=bag,
                       condition=SCENARIOS[name][1],
                       kind="car", speed=speed, n_stops=0, mount_height=mount_height,
                       mount_pitch_deg=mount_pitch, progress=False)
    if res.lanes_json is None:
        raise InputError(f"scenario {name}: the street scene has no lanes")
    fig_dir = None
    if figures is not None:
        fig_dir = Path(figures) / name
        fig_dir.mkdir(parents=True, exist_ok=True)
    r = replay_bag(res.bag, pipeline, labels=str(res.lanes_json), progress=False, rec=rec,
                   previews=10 if fig_dir else 0, preview_dir=fig_dir, fuse=fuse,
                   steady=steady, vertical=vertical)
    sc = r.scores
    return {"scenario": name, "accuracy": sc.accuracy, "fdr": sc.fdr, "fnr": sc.fnr,
            "fps": r.lane_fps, "f1": sc.f1, "replay_hz": r.hz, "steady_hz": r.steady_hz, "frames": r.frames,
            "street_seed": s, "world": world, "condition": SCENARIOS[name][1],
            "median_ms": {k: round(v, 2) for k, v in r.ms.items()}}


def split_groups(samples: list[dict]) -> dict[str, list[int]]:
    """Sample indices per table row: all, day, night, straight, curved, 1..4-lane roads."""
    rows = {"all": list(range(len(samples)))}
    for name, test in (("day", lambda s: s.get("condition") == "day"),
                       ("night", lambda s: s.get("condition") == "night"),
                       ("straight", lambda s: s.get("curved") is False),
                       ("curved", lambda s: s.get("curved") is True)):
        rows[name] = [i for i, s in enumerate(samples) if test(s)]
    for n in (1, 2, 3, 4):
        rows[f"{n}-lane road"] = [i for i, s in enumerate(samples) if s.get("lanes_on_road") == n]
    return {k: v for k, v in rows.items() if v}


def write_split_figures(out: Path, split: str, inputs, dets, recs, samples, n: int = 6) -> list[Path]:
    """``out/<split>_<day|night>.png``: ``n`` views of that condition spread over the split, the
    network's input intensity (contrast-stretched) with the labels in white and the detections
    in colour, stacked in two columns."""
    import cv2
    import numpy as np

    from apps.lanes.replay import draw_lanes
    from apps.lanes.tusimple import tusimple_to_points
    from superlidar.io.atomic import write_png

    out.mkdir(parents=True, exist_ok=True)
    written = []
    for cond in ("day", "night"):
        idx = [i for i, s in enumerate(samples) if s.get("condition") == cond]
        if not idx:
            continue
        pick = [idx[int(k)] for k in np.linspace(0, len(idx) - 1, min(n, len(idx)))]
        tiles = []
        for i in pick:
            inten = np.asarray(inputs[i][0], np.float32)
            gain = 1.0 / max(float(np.percentile(inten[inten > 0], 99)) if (inten > 0).any() else 1.0, 1e-3)
            labels = [{"points": tusimple_to_points(l, recs[i]["h_samples"])} for l in recs[i]["lanes"]]
            tile = draw_lanes(inten, dets[i], labels=labels, gain=gain)
            cv2.putText(tile, recs[i]["raw_file"], (4, 14), cv2.FONT_HERSHEY_SIMPLEX, 0.4,
                        (255, 255, 0), 1, cv2.LINE_AA)
            tiles.append(tile)
        while len(tiles) % 2:
            tiles.append(np.zeros_like(tiles[0]))
        grid = np.concatenate([np.concatenate(tiles[k:k + 2], 1) for k in range(0, len(tiles), 2)], 0)
        path = out / f"{split}_{cond}.png"
        write_png(path, cv2.cvtColor(grid, cv2.COLOR_RGB2BGR))
        written.append(path)
    return written


def split_views(pipe, root, split: str) -> tuple[list, list, list]:
    """A dataset split as ``pipe`` sees it: the encoded inputs, the label records, and per view
    the image the refinement looks for paint in (the compensated view L3 where the model sees
    L2, as the replay has it; None: the model's own input)."""
    from apps.lanes import data as D

    inputs, _, recs = D.load_split(root, split, pipe.source, pipe.densifier)
    if pipe.refine and pipe.source == "densified-l2":
        paints = [x[0] for x in D.load_split(root, split, "densified", pipe.densifier)[0]]
    else:
        paints = [None] * len(inputs)
    return inputs, recs, paints


def run_split(args) -> int:
    """TuSimple scores of the lane model on a dataset split, per condition / road / lane count;
    ``fps`` is the lane model's at batch 1 on these views."""
    import numpy as np
    import torch

    from apps.lanes import data as D
    from apps.lanes.replay import LanePipeline
    from apps.lanes.train import score_lanes
    from superlidar.io.atomic import write_json

    torch.set_num_threads(max(1, args.threads))
    pipe = LanePipeline(args.weights, args.densifier, args.source, precision=args.precision,
                        conf=args.conf, refine=not args.no_refine, visibility=not args.no_visibility,
                        nms=args.nms, far_end=args.far_end)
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


def run(args) -> int:
    import torch

    if args.data is not None and (args.fuse is not None or args.steady is not None
                                  or args.vertical is not None):
        raise InputError("--fuse, --steady and --vertical apply to the fresh drives: the --data "
                         "split's views are fused already")
    if args.data is not None:
        return run_split(args)

    from apps.lanes.replay import LanePipeline
    from superlidar import viz
    from superlidar.io.atomic import write_json

    torch.set_num_threads(max(1, args.threads))
    pipe = LanePipeline(args.weights, args.densifier, args.source, precision=args.precision,
                        conf=args.conf, refine=not args.no_refine, visibility=not args.no_visibility,
                        nms=args.nms, far_end=args.far_end)
    runs = []
    with tempfile.TemporaryDirectory(prefix="lanes_bench_") as tmpdir, \
            viz.recording(args.rrd, "superlidar-bench-lanes") as rec:
        work = Path(args.work) if args.work else Path(tmpdir)
        work.mkdir(parents=True, exist_ok=True)
        from tqdm import tqdm

        for name in tqdm(args.scenarios, desc="bench lanes", unit="scenario"):
            runs.append(run_scenario(name, args.seed, work, pipe, args.duration, args.speed,
                                     args.mount_height, args.mount_pitch, rec, args.figures,
                                     args.fuse or "imu",
                                     STEADY_HISTORY if args.steady is None else args.steady,
                                     VERTICAL_HISTORY if args.vertical is None else args.vertical))
    print(f"{'scenario':<11} {'accuracy':>9} {'FDR':>7} {'FNR':>7} {'FPS':>6} {'replay Hz':>9} "
          f"{'after 1st':>9} frames")
    for r in runs:
        print(f"{r['scenario']:<11} {100 * r['accuracy']:8.2f}% {100 * r['fdr']:6.2f}% "
              f"{100 * r['fnr']:6.2f}% {r['fps']:6.1f} {r['replay_hz']:9.2f} {r['steady_hz']:9.2f} "
              f"{r['frames']:>6}")
    if args.json:
        write_json(args.json, {"seed": args.seed, "runs": runs})
    return 0
