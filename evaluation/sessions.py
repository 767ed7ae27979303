"""The night session in the day's map: ``superlidar loops DAY NIGHT`` on fresh simulated pairs.

    python -m evaluation.sessions --seed S --cache CACHE --out DIR [--env garden] [--speed 0.73]
                                  [--start 0.3] [--duration 90] [--json FILE]

For world ``S`` (a fresh layout of the scene kind, as ``bench loops --seed S``): the day drive of
``bench loops`` (out along the scene's path and back beside it) and a night drive of the same
place that begins ``--start`` of the way along that closed path, so at another place and
heading; its odometry starts at identity there, as a real bag's would. Then ``superlidar loops
DAY NIGHT --out DIR/S`` with the shipped defaults (a keyframe queries both sessions). Printed and
written (``--json``): the offset between the two starts (from the ground truth), the loops
between the sessions, whether the night joined the day, and the night's ATE in the day's frame
(the day's Umeyama alignment applied to it, not one of its own: ``summary.json``'s
``sessions.ate``).
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
from pathlib import Path

import numpy as np


def start_offset(day_gt, night_gt) -> tuple[float, float]:
    """(metres, degrees of yaw) between the first poses of two ground-truth TUM files."""
    from superlidar.odometry import read_tum

    A = read_tum(day_gt)[1][0]
    B = read_tum(night_gt)[1][0]
    D = np.linalg.inv(A) @ B
    return float(np.linalg.norm(D[:3, 3])), float(np.degrees(np.arctan2(D[1, 0], D[0, 0])))


def run(seed: int, cache: Path, out: Path, env: str = "garden", speed: float = 0.73,
        start: float = 0.3, duration: float = 90.0) -> dict:
    """One day + night pair of world ``seed``: the row described in the module docstring."""
    from superlidar.sim.loop_drive import simulate_loop_drive

    cache.mkdir(parents=True, exist_ok=True)
    day, day_gt = simulate_loop_drive(env, seed, speed, "day", duration, cache, world=seed)
    night, night_gt = simulate_loop_drive(env, seed, speed, "night", duration, cache, world=seed,
                                          start=start)
    dest = out / f"s{seed}"
    # the user's command, as a user runs it (a process: evaluation sits below the command layer)
    code = subprocess.call([sys.executable, "-m", "superlidar.cli", "loops", str(day), str(night),
                            "--out", str(dest), "--rrd", str(out / f"s{seed}.rrd"), "--overwrite"])
    if code != 0:
        raise SystemExit(code)
    summary = json.loads((dest / "summary.json").read_text())
    ses = summary["sessions"]
    metres, degrees = start_offset(day_gt, night_gt)
    run0 = summary["runs"][0]
    return {"seed": seed, "env": env, "speed": speed, "start": start,
            "start_offset_m": metres, "start_offset_yaw_deg": degrees,
            "keyframes": summary["keyframes"], "loops_between_sessions": ses["loops_between_sessions"],
            "loops_dropped": len(ses["loops_dropped"]), "joined": ses["joined"][1],
            "day_ate_m": ses["ate"]["0"]["optimized"],
            "night_ate_in_day_frame_m": ses["ate"]["1"]["optimized"],
            "night_odometry_ate_own_alignment_m": ses["ate"]["1"]["odometry_own_alignment"],
            "tp": run0["tp"], "fp": run0["fp"], "densifier": summary["densifier"]}


def main(argv=None) -> int:
    p = argparse.ArgumentParser(prog="python -m evaluation.sessions", description=__doc__.split("\n\n")[0],
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--seed", type=int, nargs="+", required=True, help="fresh world seed(s)")
    p.add_argument("--cache", required=True, help="simulated bags are kept (and reused) here")
    p.add_argument("--out", required=True, help="one `loops` output folder per seed goes here")
    p.add_argument("--env", default="garden", help="scene kind (default: garden)")
    p.add_argument("--speed", type=float, default=0.73, help="m/s (default: 0.73)")
    p.add_argument("--start", type=float, default=0.3,
                   help="where the night drive begins, a fraction of the closed path (default: 0.3)")
    p.add_argument("--duration", type=float, default=90.0, help="seconds of each drive at most "
                   "(default: 90, bench loops')")
    p.add_argument("--json", default=None, help="write the rows here")
    a = p.parse_args(argv)
    rows = [run(s, Path(a.cache), Path(a.out), a.env, a.speed, a.start, a.duration) for s in a.seed]
    for r in rows:
        print(json.dumps({k: round(v, 4) if isinstance(v, float) else v for k, v in r.items()}))
    if a.json:
        from superlidar.io.atomic import write_json

        write_json(a.json, {"rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
