"""How repeatable is the simulator's dense ground truth, and what PSNR could any densifier reach?

    python -m evaluation.gt_repeatability --data DATA --split test [--methods ip_fast,ours]

The dense ground truth A of a static stop is the nearest return in each pixel over 500 sweeps of
the MID-360's non-repeating pattern, the input's own 5 sweeps among them. For each static
panorama of the split this rebuilds A from the simulator exactly as ``superlidar dataset build``
made it (and checks it against the stored file), then a second ground truth B: the same 5 input
sweeps and agents, and 495 *other* sweeps (a later window of the pattern, with its own noise).

Given the input, A and B are two independent draws, so for any densifier f
E[(f - A)^2] >= Var(A | input) = E[(A - B)^2] / 2: the "ceiling" column, the PSNR of half the
mean square difference, is the best masked PSNR a method could score on that panorama even if it
knew the scene exactly (thin structures and sub-pixel texture decide which return wins a pixel).
Beside it, the methods' masked PSNR (``superlidar bench densify``'s metric) on the same panoramas.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from superlidar.errors import InputError

INPUT_SWEEPS = 5


def second_ground_truth(sim, pose, t_first: float, sweeps_gt: int, window: list, offset_sweeps: int):
    """B: the input's first :data:`INPUT_SWEEPS` sweeps of the static scene, then
    ``sweeps_gt - INPUT_SWEEPS`` sweeps starting ``offset_sweeps`` sweeps after the stop's first,
    and the agents as ``window`` saw them (as in A). ``offset_sweeps = INPUT_SWEEPS`` gives A."""
    from superlidar.scan import Scan
    from superlidar.sim.dataset import SWEEP, with_agents

    first = sim.accumulate(pose, INPUT_SWEEPS, t0=t_first, dynamic=False)
    rest = sim.accumulate(pose, sweeps_gt - INPUT_SWEEPS, t0=t_first + offset_sweeps * SWEEP, dynamic=False)
    return with_agents(Scan.concatenate([first, rest]), window)


def stop_pair(cfg, task, offset_sweeps: int):
    """``(A, B)``: ``{"intensity", "depth"}`` panoramas of the stop's ground truth as built and of
    the second draw."""
    from superlidar.sim.dataset import MIN_RAW, SPARSE, SWEEP, dense_ground_truth, project_all, \
        projections, static_stop

    sim, pose, t_first = static_stop(cfg, task)
    window = [sim.sweep(pose, t_first + i * SWEEP, duration=SWEEP) for i in range(max(SPARSE))]
    assert max(SPARSE) <= MIN_RAW
    pano, rig = projections(cfg.views_pitch_deg)
    out = []
    for cloud in (dense_ground_truth(sim, pose, cfg.sweeps_gt, t_first, window),
                  second_ground_truth(sim, pose, t_first, cfg.sweeps_gt, window, offset_sweeps)):
        i, d, _ = project_all(cloud.xyz, cloud.intensity, None, pano, rig, ("pano",))["pano"]
        out.append({"intensity": i, "depth": d})
    return out


def ceiling_db(mse_between_draws: float) -> float:
    """The best PSNR against one draw, 10 log10(1 / (MSE / 2)) (100 when the draws agree)."""
    return 100.0 if mse_between_draws <= 0 else 10.0 * math.log10(2.0 / mse_between_draws)


def repeatability(root: Path, split: str, offset_sweeps: int | None = None, limit: int | None = None,
                  methods: list | None = None, progress: bool = True) -> list[dict]:
    """One row per static panorama of ``split``: ``{"id", "pixels", "psnr_b", "ceiling", <method
    key>: masked PSNR, ...}``. InputError if the dataset is not the simulator's or a stored
    ground truth differs from the rebuilt one (another build of the simulator)."""
    from tqdm import tqdm

    from evaluation import metrics as M
    from evaluation.runner import Dataset
    from superlidar.sim.dataset import BuildConfig, Task

    data = Dataset(root)
    man = data.manifest
    if man.get("source") != "simulator" or "build" not in man:
        raise InputError(f"{root}: not a simulator dataset (its manifest has no build settings)")
    cfg = BuildConfig(**{**man["build"], "scenes": man.get("scenes", [])})
    offset = 2 * cfg.sweeps_gt if offset_sweeps is None else offset_sweeps
    rows = []
    for s in tqdm(data.select(split, "static", "pano", limit), desc="ground truth twice", unit="stop",
                  disable=not progress):
        task = Task(s.scene, "static", int(s.id.rsplit("-stop", 1)[1].split("-")[0]))
        arr = s.load()
        A, B = stop_pair(cfg, task, offset)
        if not np.array_equal(A["intensity"], arr["dense_intensity"]) or \
                not np.array_equal(A["depth"], arr["dense_depth"]):
            raise InputError(f"{s.id}: the stored ground truth is not what this simulator builds "
                             f"(a dataset from another version?)")
        both = (A["depth"] > 0) & (B["depth"] > 0)
        mse = float(np.mean((A["intensity"][both] - B["intensity"][both]) ** 2)) if both.any() else 0.0
        row = {"id": s.id, "pixels": int(both.sum()), "b_share": float(both.sum() / max(1, (A["depth"] > 0).sum())),
               "psnr_b": M.score(B["intensity"], A["intensity"], both)["masked"]["psnr"],
               "ceiling": ceiling_db(mse)}
        inten = arr[f"sparse_{INPUT_SWEEPS}_intensity"].astype(np.float32)
        depth = arr[f"sparse_{INPUT_SWEEPS}_depth"].astype(np.float32)
        for m in methods or []:
            row[m.key] = M.score(m.run(inten, depth)["intensity"], arr["dense_intensity"],
                                 arr["dense_depth"] > 0)["masked"]["psnr"]
        rows.append(row)
    return rows


def table(rows: list[dict], methods: list) -> str:
    keys = [m.key for m in methods]
    head = ["panorama", "PSNR(B vs A)", "ceiling"] + [m.name for m in methods] + \
        [f"{m.name}: ceiling minus" for m in methods]
    lines = ["| " + " | ".join(head) + " |", "|" + " --- |" * len(head)]
    for r in rows + [{"id": "**mean**", **{k: float(np.mean([x[k] for x in rows]))
                                            for k in ["psnr_b", "ceiling"] + keys}}]:
        cells = [r["id"], f"{r['psnr_b']:.3f}", f"{r['ceiling']:.3f}"] + [f"{r[k]:.3f}" for k in keys] + \
            [f"{r['ceiling'] - r[k]:.2f}" for k in keys]
        lines.append("| " + " | ".join(cells) + " |")
    return "\n".join(lines)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.gt_repeatability",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="a simulator dataset (superlidar dataset build)")
    p.add_argument("--split", default="test", choices=("train", "val", "test"))
    p.add_argument("--methods", default="ip_fast,ours",
                   help="comma list of bench densify methods scored beside the ceiling ('' for none)")
    p.add_argument("--weights", default=str(Path(__file__).resolve().parents[1] / "weights"),
                   help="folder of the learned methods' weights (as bench densify --weights)")
    p.add_argument("--offset-sweeps", type=int, default=None,
                   help="where B's other sweeps start, in sweeps after the stop's first (default 2 x sweeps_gt)")
    p.add_argument("--limit", type=int, default=None, help="first N panoramas only")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", default=None, help="also write the rows here")
    args = p.parse_args(argv)
    try:
        from evaluation import runner as R

        cpu = R.set_threads(args.threads)
        if not Path(args.data, "manifest.json").is_file():
            raise InputError(f"{args.data}: no manifest.json (build one with superlidar dataset build)")
        notes: list[str] = []
        methods = R.make_methods(R.parse_methods(args.methods), Path(args.weights), "pano", "cpu", cpu,
                                 notes, False, False) if args.methods else []
        rows = repeatability(Path(args.data), args.split, args.offset_sweeps, args.limit, methods)
    except InputError as exc:
        print(f"gt_repeatability: {exc}", file=sys.stderr)
        return 2
    print(f"python -m evaluation.gt_repeatability --data {args.data} --split {args.split} "
          f"--methods {args.methods}  ({cpu}, fp32)\n")
    print(table(rows, methods))
    for n in notes:
        print(f"- {n}")
    if args.json:
        from superlidar.io.atomic import write_json

        write_json(args.json, {"rows": rows}, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
