"""The loop detectors' acceptance thresholds, chosen on val drives by one rule for every method.

    python -m evaluation.loop_thresholds --seeds 2 3 --work DIR [--set KEY=VALUE ...]
        [--out configs/loop_thresholds.yaml]

runs ``superlidar bench loops --seed S`` for each val seed with every threshold open (0: each
candidate that passes the geometric check is a loop; every method's score is >= 0), pools the
checked candidates of all the drives per threshold key (a descriptor by its name, ours per
image source: ``apps.loop_closure.detect.threshold_key``) and applies :func:`choose_threshold`:

    the lowest threshold at which the pooled precision is at least 99 % (the most recall at
    that precision); where no threshold reaches it, the threshold of max F1 (ties: the higher).

A loop is then ``score >= threshold``. The file it writes (``--out``) is where
``DetectConfig.thresholds`` takes its defaults from (``configs/loop_thresholds.yaml``): the
command, the drives and each key's val precision and recall are in it.

Val seeds are training seeds (``VAL_SEEDS``, 2-3: worlds 2-3, scenes 1002-1003): never a
reporting seed (91001-91003) nor seed 1, whose garden drive was reported as held out. The
``--set`` keys are ``bench loops``' (envs, speeds, conditions, methods, sources, ...).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np

from superlidar.errors import InputError

VAL_SEEDS = (2, 3)
REPORTING_SEEDS = (1, 91001, 91002, 91003)   # read to report, never to choose
MIN_PRECISION = 0.99
OUT = Path(__file__).resolve().parents[1] / "configs" / "loop_thresholds.yaml"


def choose_threshold(scores, good, n_revisits: int, min_precision: float = MIN_PRECISION) -> dict:
    """The threshold of the rule (module docstring) for candidates ``scores`` (each true where
    ``good``) of drives with ``n_revisits`` revisits in all: ``{"threshold", "rule", "precision",
    "recall", "tp", "fp"}`` at it (``rule``: "precision" or "max F1"). InputError where there is
    no candidate at all."""
    s = np.asarray(scores, float)
    g = np.asarray(good, bool)
    if s.size == 0:
        raise InputError("no checked candidate on the val drives: no threshold can be chosen")
    cuts = np.unique(s)[::-1]                         # distinct scores, highest first
    tp = np.array([(g & (s >= c)).sum() for c in cuts])
    fp = np.array([(~g & (s >= c)).sum() for c in cuts])
    P = tp / (tp + fp)
    R = tp / max(n_revisits, 1)
    ok = np.flatnonzero(P >= min_precision)
    if len(ok):
        k, rule = int(ok[-1]), "precision"           # the lowest cut that keeps the precision
    else:
        F = np.where(P + R > 0, 2 * P * R / np.maximum(P + R, 1e-12), 0.0)
        k, rule = int(np.argmax(F)), "max F1"         # first maximum: the higher threshold
    return {"threshold": float(cuts[k]), "rule": rule, "precision": float(P[k]),
            "recall": float(R[k]), "tp": int(tp[k]), "fp": int(fp[k])}


def pooled(rows) -> dict:
    """``{key: (scores, good, revisits)}`` of ``bench loops`` rows (their ``candidates``)."""
    out: dict = {}
    for r in rows:
        sc, gd, nr = out.setdefault(r["threshold_key"], ([], [], [0]))
        sc += [c[0] for c in r["candidates"]]
        gd += [c[1] for c in r["candidates"]]
        nr[0] += int(r["n_revisits"])
    return {k: (sc, gd, nr[0]) for k, (sc, gd, nr) in out.items()}


def open_thresholds(sets: list[str]) -> list[str]:
    """``--set`` pairs opening every threshold key that ``bench loops`` with ``sets`` runs."""
    from superlidar.config import override

    from apps.loop_closure.experiment import METHODS

    from .loops import loop_sources, threshold_keys

    from .config import BenchLoopsConfig

    cfg = override(BenchLoopsConfig(), sets)
    methods = list(METHODS) if cfg.methods == ["all"] else cfg.methods
    return [f"detect.thresholds.{k}=0" for k in threshold_keys(methods, loop_sources(cfg))]


def write(path: Path, chosen: dict, command: str, drives: dict) -> None:
    """The thresholds file: a header naming the command, ``thresholds`` (what
    ``DetectConfig`` reads) and ``val`` (each key's figures at its threshold)."""
    import yaml

    from superlidar.io.atomic import write_text

    head = ("# The loop detectors' acceptance thresholds (a loop: score >= threshold), chosen on val\n"
            "# drives, the same rule for every method (evaluation/loop_thresholds.py): the lowest\n"
            f"# threshold with pooled precision >= {MIN_PRECISION:.0%}, else the max-F1 one.\n"
            f"# Written by: {command}\n")
    body = {"thresholds": {k: v["threshold"] for k, v in chosen.items()},
            "val": chosen, "drives": drives}
    write_text(path, head + yaml.safe_dump(body, sort_keys=False))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.loop_thresholds",
                                description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seeds", type=int, nargs="+", default=list(VAL_SEEDS),
                   help=f"val seeds (training seeds; default {' '.join(map(str, VAL_SEEDS))})")
    p.add_argument("--work", type=Path, required=True,
                   help="bench loops' output per seed (WORK/seed_S) and its bags (WORK/bags)")
    p.add_argument("--out", type=Path, default=OUT, help="the thresholds file (default: the shipped one)")
    p.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                   help="a bench loops config key (repeatable)")
    args = p.parse_args(argv)
    try:
        bad = sorted(set(args.seeds) & set(REPORTING_SEEDS))
        if bad:
            raise InputError(f"seed {bad[0]} is a reporting seed; choose on training seeds "
                             f"(e.g. {' '.join(map(str, VAL_SEEDS))})")
        sets = sum((["--set", kv] for kv in args.sets + open_thresholds(args.sets)), [])
        rows = []
        for seed in args.seeds:
            out = args.work / f"seed_{seed}"
            # the user's command as a user runs it (a process: evaluation sits below the commands)
            code = subprocess.call([sys.executable, "-m", "superlidar.cli", "bench", "loops", "--seed",
                                    str(seed), "--out", str(out), "--cache", str(args.work / "bags"),
                                    "--reuse-keyframes", *sets])
            if code:
                return code
            rows += json.loads((out / "bench_loops.json").read_text())["runs"]
        chosen = {k: choose_threshold(*v) for k, v in pooled(rows).items()}
    except InputError as exc:
        print(f"superlidar: error: {exc}", file=sys.stderr)
        return 2
    command = " ".join(["python -m evaluation.loop_thresholds", "--seeds", *map(str, args.seeds),
                        "--work", "WORK", *sum((["--set", kv] for kv in args.sets), [])])
    if args.out != OUT:
        command += f" --out {args.out.name}"
    drives = {"seeds": args.seeds, "runs": sorted({f"{r['env']} {r['speed']:.2f} {r['condition']}"
                                                   for r in rows})}
    write(args.out, chosen, command, drives)
    for k, v in chosen.items():
        print(f"{k}: threshold {v['threshold']:.4g} ({v['rule']}): val precision "
              f"{v['precision']:.3f}, recall {v['recall']:.3f} ({v['tp']} TP, {v['fp']} FP)")
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
