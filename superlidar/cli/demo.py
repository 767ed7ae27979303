"""Run the whole chain on a built-in simulated drive: no argument, no download.

1. simulate a night drive down a curved two-lane street (a real ROS2 MCAP bag with Livox
   CustomMsg sweeps and IMU) and a robot drive through a garden, out and back 1 m beside its path;
2. read the street bag back, KISS-ICP odometry, fuse 5 sweeps, project, densify with the
   shipped model (``superlidar densify``);
3. detect lanes on the densified front view and score them against the simulator's lane labels
   (``superlidar lanes``);
4. close loops on the garden drive with ORB bag-of-words + PnP-RANSAC and a GTSAM pose graph
   (``superlidar loops``);
5. write ``OUT/report.md`` and one Rerun recording ``OUT/demo.rrd`` with everything.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

from superlidar.errors import InputError

STREET = "street_2lane_curved"


def add_demo_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="demo_out", help="output folder")
    p.add_argument("--street-seconds", type=float, default=6.0, help="length of the street drive")
    p.add_argument("--loop-seconds", type=float, default=90.0, help="length of the loop drive")
    p.add_argument("--quick", action="store_true", help="shorter drives (a smoke test, ~1-2 min)")


def _stage(title: str, argv: list[str]) -> float:
    from superlidar.cli import main

    print(f"\n== {title}\n   superlidar {' '.join(argv)}", flush=True)
    t = time.perf_counter()
    code = main(argv)
    if code != 0:
        raise InputError(f"demo stage '{title}' failed (exit {code})")
    return time.perf_counter() - t


PARTS = ("densify", "lanes", "loops")


def demo_layout(sources, active_tab: int | str | None = None):
    """The demo recording's layout: one tab per part, each its command's own layout; the world
    views' eyes from the sensor paths logged in ``sources`` (the parts' .rrd files, or demo.rrd)."""
    import numpy as np

    from apps.lanes.viz import lanes_layout
    from apps.loop_closure.viz import loops_layout
    from densifier.viz import densify_layout
    from superlidar import viz

    def path(entity):
        return next((p for p in (viz.logged_path(s, entity) for s in sources) if len(p)), np.zeros((0, 3)))

    return viz.blueprint(densify_layout(eye=viz.eye_behind(path("densify/world/trajectory"))),
                         lanes_layout(eye=viz.eye_behind(path("lanes/world/trajectory"))),
                         loops_layout(eye=viz.eye_over(path("loops/world/odometry"))),
                         active_tab=active_tab)


def _read_json(path: Path):
    try:
        return json.loads(path.read_text())
    except (OSError, ValueError):
        return None


def run_demo(args) -> int:
    """Run the whole chain on a built-in simulated drive: no argument, no download."""
    from superlidar.sim.loop_drive import simulate_loop_drive as simulate_loop
    from superlidar.io.atomic import write_text

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    street_s = 3.0 if args.quick else args.street_seconds
    loop_s = 45.0 if args.quick else args.loop_seconds
    timings = {}

    street = out / f"street_{street_s:g}s"   # by its length: a quick run's bag is not the full one's
    if not street.exists():
        timings["simulate street"] = _stage("simulate a night street drive", [
            "simulate", "--scene", STREET, "--kind", "car", "--night", "--seed", "7",
            "--set", f"duration={street_s}", "--out", str(street)])
    print("\n== simulate a robot drive through a garden, out and back (night)", flush=True)
    t = time.perf_counter()
    # out and back: the way back passes every place of the way out (a plaza lap of this length
    # does not close, and its drive came back to no place)
    loop_bag, loop_gt = simulate_loop("garden", seed=3, speed=0.73, condition="night",
                                      duration=loop_s, cache=out)
    timings["simulate loop"] = time.perf_counter() - t

    timings["densify"] = _stage("densify the street drive (panorama)", [
        "densify", str(street), "--mode", "pano", "--out", str(out / "densified"),
        "--stride", "5", "--rrd", str(out / "densify.rrd")])
    timings["lanes"] = _stage("lane detection on the densified front view", [
        "lanes", str(street), "--labels", str(street) + ".lanes.json", "--out", str(out / "lanes"),
        "--rrd", str(out / "lanes.rrd")])
    timings["loops"] = _stage("loop closure on the garden drive", [
        "loops", str(loop_bag), "--gt", str(loop_gt), "--method", "ours,isc",
        "--out", str(out / "loops"), "--rrd", str(out / "loops.rrd")])

    from superlidar import viz

    rrd = out / "demo.rrd"        # one recording, one layout: a tab per part
    parts = [out / f"{p}.rrd" for p in PARTS]
    viz.join_recordings(parts, rrd, demo_layout(parts))
    report = _report(out, street, timings)
    write_text(out / "report.md", report)
    print("\n" + report)
    print(f"report:    {out / 'report.md'}")
    print(f"recording: {rrd}   (open with: rerun {rrd})")
    return 0


def _report(out: Path, street: Path, timings: dict) -> str:
    lines = ["# SuperLiDAR demo", "",
             f"Simulated drives: `{street}` (night street, {STREET}) and the garden loop "
             "bag in this folder; both are real ROS2 MCAP bags (Livox CustomMsg + IMU).", ""]
    lanes = _read_json(out / "lanes" / "metrics.json")
    if lanes:
        lines += ["## Lanes (TuSimple metric against the simulator's labels)", "",
                  "| accuracy | FDR | FNR | frames | replay Hz |", "|---|---|---|---|---|",
                  f"| {lanes.get('accuracy', float('nan')):.3f} | {lanes.get('fdr', float('nan')):.3f} | "
                  f"{lanes.get('fnr', float('nan')):.3f} | {lanes.get('frames', '')} | "
                  f"{lanes.get('replay_hz', float('nan')):.1f} |", "",
                  "One curved two-lane street at night, among the hardest roads for the shipped lane "
                  "model; its scores over many streets (the lane test split, and fresh drives by day, "
                  "at night, curved and multi-lane): EVALUATION.md, Lanes, or `superlidar bench "
                  "lanes`.", ""]
    loops = _read_json(out / "loops" / "summary.json")
    if loops and isinstance(loops, dict) and loops.get("runs"):
        lines += ["## Loop closure", "", "| method | revisits | detected | TP | FP | precision | "
                  "ATE odometry (m) | ATE optimised (m) |", "|---|---|---|---|---|---|---|---|"]
        for r in loops["runs"]:
            precision = f"{r['precision']:.3f}" if r.get("detected") else "-"   # 0/0: undefined
            lines.append(f"| {r.get('method')} | {r.get('n_revisits', '-')} | {r.get('detected')} | "
                         f"{r.get('tp')} | {r.get('fp')} | {precision} | "
                         f"{r.get('ate_odometry', float('nan')):.3f} | {r.get('ate_optimized', float('nan')):.3f} |")
        if all(r.get("n_revisits") == 0 for r in loops["runs"]):
            lines += ["", f"This drive comes back to no place outside the {loops['runs'][0].get('exclusion_s', 30):.0f} s "
                      "exclusion window, so there is no loop to find (`--quick` drives are short; "
                      "the full demo drives 90 s, out and back)."]
        lines.append("")
    lines += ["## Outputs", "",
              f"- densified panoramas (npz + PNG previews): `{out / 'densified'}`",
              f"- lane predictions (TuSimple json lines) and metrics: `{out / 'lanes'}`",
              f"- loop closures, PR curve, optimised trajectory (TUM): `{out / 'loops'}`",
              f"- Rerun recording: `{out / 'demo.rrd'}` (a tab per part; the parts alone: "
              f"{', '.join(f'`{p}.rrd`' for p in PARTS)})", "",
              "## Time per stage (s, this machine)", ""]
    lines += [f"- {k}: {v:.1f}" for k, v in timings.items()]
    return "\n".join(lines) + "\n"
