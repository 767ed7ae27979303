"""The learning curve: fresh-seed masked PSNR against CPU-hours of training, one line per run.

    python -m evaluation.learning_curve RUN [RUN ...] --seed S [S ...] --json F --png F

Every checkpoint a training run kept (``RUN/steps/step_N.pt``, ``superlidar train densifier
--set keep_every=N``; and ``RUN/last.pt``) is scored on the fresh test scenes of each seed
(``bench densify --seed S``'s data: fresh layouts of the builder's test scenes, one static stop
each, built once into ``--cache``), 5-sweep input, masked protocol, beside IP-basic (fast) on the
same images. Its x is the CPU-seconds the run had spent when it saved that checkpoint (the
``cpu_s`` of its validation record: the training process and its loader workers, all threads;
``wall_s`` too), so runs of ours and of each baseline trained with the same budget can be laid
side by side and anyone can see whether more training would still pay.

The fresh seeds are read to report only: nothing here chooses a checkpoint (each run's own
``best.pt`` rule is validation loss). Exit status 2 with one line for bad input.
"""

from __future__ import annotations

import argparse
import math
import sys
from pathlib import Path

import numpy as np

from superlidar.errors import InputError

INPUT = "sparse_5"


def checkpoints(run: Path) -> list[tuple[Path, dict]]:
    """(path, checkpoint) of every checkpoint ``run`` kept, in step order, and its ``last.pt``
    where it is a later step."""
    from superlidar.checkpoint import load_checkpoint

    if not run.is_dir():
        raise InputError(f"{run}: not a training run folder")
    found = [(p, load_checkpoint(p, "densifier")) for p in (run / "steps").glob("step_*.pt")]
    if (run / "last.pt").is_file():
        found.append((run / "last.pt", load_checkpoint(run / "last.pt", "densifier")))
    if not found:
        raise InputError(f"{run}: no checkpoints (RUN/steps/step_N.pt or RUN/last.pt)")
    by_step: dict = {}
    for p, ck in found:           # a kept step's file first, last.pt only for a step not kept
        by_step.setdefault(int(ck.get("step", 0)), (p, ck))
    return [by_step[k] for k in sorted(by_step)]


def budget(ck: dict) -> tuple[float | None, float | None]:
    """(CPU-seconds, wall-seconds) the run had spent at checkpoint ``ck``: its validation record
    at that step (the last one before it). CPU None for runs saved before CPU time was logged."""
    step = int(ck.get("step", 0))
    recs = [h for h in ck.get("log", []) if "val" in h and int(h.get("step", -1)) <= step]
    rec = recs[-1] if recs else {}
    wall = rec.get("wall_s", (ck.get("train") or {}).get("wall_s"))
    return rec.get("cpu_s"), (float(wall) if wall is not None else None)


def fresh_samples(seed: int, cache: Path | None, sweeps_gt: int, scenes: list[str] | None, mode: str):
    """The static ``mode`` samples of seed ``seed``'s fresh test data (built if not there yet)."""
    from evaluation import runner as R

    out = cache / f"world_{seed}_gt{sweeps_gt}_static" if cache else \
        Path.home() / ".cache" / "superlidar" / "bench" / f"world_{seed}_gt{sweeps_gt}_static"
    R.build_test_data(seed, out, scenes, sweeps_gt, False)
    return R.Dataset(out).select("any", "static", mode)


def score(run_fn, samples) -> float:
    """Mean masked PSNR (L2 against the dense intensity) of ``run_fn`` over ``samples``."""
    from evaluation import metrics as M

    ps = []
    for s in samples:
        arr = s.load()
        out = run_fn(arr[f"{INPUT}_intensity"].astype(np.float32), arr[f"{INPUT}_depth"].astype(np.float32))
        ps.append(M.score(out["intensity"], arr["dense_intensity"], arr["dense_depth"] > 0)["masked"]["psnr"])
    return float(np.mean(ps))


def curve(runs: list[Path], seeds: list[int], cache: Path | None = None, sweeps_gt: int = 500,
          scenes: list[str] | None = None, labels: list[str] | None = None) -> dict:
    """Every run's points ``{step, cpu_s, cpu_h, wall_s, psnr, per_seed}`` and IP-basic's score."""
    from densifier.baselines import ip_basic
    from evaluation import runner as R

    plan = []
    for i, run in enumerate(runs):
        found = checkpoints(run)
        plan.append((run, [p for p, _ in found], [ck for _, ck in found], labels[i] if labels else None))
    modes = {ck.get("mode", "pano") for _, _, cks, _ in plan for ck in cks}
    if len(modes) != 1:
        raise InputError(f"the runs were trained for different modes ({', '.join(sorted(modes))})")
    mode = modes.pop()
    data = {s: fresh_samples(s, cache, sweeps_gt, scenes, mode) for s in seeds}
    wrap = mode == "pano"
    ip = {s: score(lambda i, d: dict(zip(("intensity", "depth"), ip_basic(i, d, wrap=wrap, mode="fast"))), data[s])
          for s in seeds}
    out_runs = []
    for run, paths, cks, label in plan:
        points = []
        for path, ck in zip(paths, cks):
            model, _ = R.load_checkpoint(path, "cpu")
            fn = R.torch_runner(model, "cpu")
            per = {s: score(fn, data[s]) for s in seeds}
            cpu, wall = budget(ck)
            points.append({"checkpoint": path.name, "step": int(ck.get("step", 0)), "cpu_s": cpu,
                           "cpu_h": None if cpu is None else cpu / 3600.0, "wall_s": wall,
                           "psnr": float(np.mean(list(per.values()))),
                           "per_seed": {str(s): v for s, v in per.items()}})
        train = cks[-1].get("train") or {}
        out_runs.append({"run": str(run), "label": label or f"{cks[-1]['arch']} ({run.name})",
                         "arch": cks[-1]["arch"], "kwargs": cks[-1].get("kwargs"),
                         "batch": train.get("batch"), "crop": train.get("crop"),
                         "data": train.get("data"), "points": points})
    return {"seeds": list(seeds), "protocol": "masked", "input": INPUT, "mode": mode,
            "samples_per_seed": {str(s): len(v) for s, v in data.items()},
            "ip_basic": {"psnr": float(np.mean(list(ip.values()))), "per_seed": {str(s): v for s, v in ip.items()}},
            "runs": out_runs}


def plot(path: Path, res: dict) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from superlidar.io.atomic import atomic_path

    fig, ax = plt.subplots(figsize=(6.5, 4), dpi=110)
    for r in res["runs"]:
        pts = [(p["cpu_h"], p["psnr"]) for p in r["points"] if p["cpu_h"] is not None]
        if pts:
            ax.plot(*zip(*pts), "o-", ms=3, lw=1.2, label=r["label"])
    ax.axhline(res["ip_basic"]["psnr"], color="k", ls="--", lw=1, label="IP-basic (fast)")
    ax.set_xlabel("training CPU-hours")
    ax.set_ylabel("masked PSNR (L2), dB")
    ax.set_title(f"fresh seeds {', '.join(map(str, res['seeds']))} ({res['input']}, {res['mode']})", fontsize=9)
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.learning_curve",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("runs", nargs="+", type=Path, metavar="RUN", help="training run folders")
    p.add_argument("--seed", nargs="+", type=int, required=True, metavar="S",
                   help="fresh seeds (report only; the scoreboard's: 91001 91002 91003)")
    p.add_argument("--label", nargs="+", default=None, help="a legend name per RUN (default: arch (folder))")
    p.add_argument("--cache", type=Path, default=None,
                   help="where the seeds' test data are built (default: bench densify's, ~/.cache/superlidar/bench)")
    p.add_argument("--seed-sweeps-gt", type=int, default=500, help="sweeps of the fresh ground truth")
    p.add_argument("--seed-scenes", nargs="+", default=None, help="scenes (default: the builder's test scenes)")
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--json", type=Path, default=None)
    p.add_argument("--png", type=Path, default=None)
    args = p.parse_args(argv)
    try:
        from evaluation import runner as R

        if args.label and len(args.label) != len(args.runs):
            raise InputError(f"--label: {len(args.label)} names for {len(args.runs)} runs")
        if args.seed_sweeps_gt < 1:
            raise InputError("--seed-sweeps-gt must be >= 1")
        cpu = R.set_threads(args.threads)
        res = curve(args.runs, args.seed, args.cache, args.seed_sweeps_gt, args.seed_scenes, args.label)
    except InputError as exc:
        print(f"superlidar: error: {exc}", file=sys.stderr)
        return 2
    from evaluation import tables as T

    res["header"] = T.header("python -m evaluation.learning_curve " + " ".join(sys.argv[1:] if argv is None else argv),
                             None, scored_on=f"{cpu}, fp32")
    print(f"IP-basic (fast): {res['ip_basic']['psnr']:.2f} dB (mean of seeds {', '.join(map(str, args.seed))})")
    for r in res["runs"]:
        for q in r["points"]:
            ch = "-" if q["cpu_h"] is None else f"{q['cpu_h']:.3f}"
            gain = q["psnr"] - res["ip_basic"]["psnr"]
            print(f"{r['label']}: step {q['step']}, {ch} CPU-h: {q['psnr']:.2f} dB "
                  f"({'+' if gain >= 0 else ''}{gain:.2f} over IP-basic)")
    if args.json:
        from superlidar.io.atomic import write_json

        write_json(args.json, res, indent=1)
    if args.png:
        plot(args.png, res)
    return 0 if all(math.isfinite(q["psnr"]) for r in res["runs"] for q in r["points"]) else 1


if __name__ == "__main__":
    sys.exit(main())
