"""How long the dataset builder takes: one stop, one motion sequence, the default dataset.

    python -m evaluation.speed.dataset [--scenes A B ...] [--sweeps-gt 500] [--full] [--json F]

Times one static stop and one motion sequence per chosen scene (each in a fresh folder, scene
construction timed separately; wall and process CPU seconds, with the load average, because the
development machine is shared), then estimates the default dataset (all 20 scenes,
``DEFAULT_STOPS`` stops and ``DEFAULT_MOTION`` motion sequences each, 1 worker) from the means:
as measured (wall) and for an idle 2-core machine (between CPU/2 and CPU seconds). ``--full``
builds the default dataset for real instead of estimating (long).
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
import tempfile
import time
from pathlib import Path


def main(argv=None) -> int:
    from superlidar.sim import dataset as ds
    from superlidar.sim import scenes as sc

    p = argparse.ArgumentParser(prog="python -m evaluation.speed.dataset",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--scenes", nargs="+", default=None, help="scenes to time (default: 3)")
    p.add_argument("--sweeps-gt", type=int, default=500)
    p.add_argument("--full", action="store_true", help="build the whole default dataset")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    names = list(sc.DEFAULT_SCENES)
    result = {"cpu_count": os.cpu_count(), "sweeps_gt": args.sweeps_gt}
    tmp = Path(tempfile.mkdtemp(prefix="bench_dataset_"))
    try:
        if args.full:
            cfg = ds.BuildConfig(scenes=names, stops_per_scene=ds.DEFAULT_STOPS,
                                 motion_seqs=ds.DEFAULT_MOTION, sweeps_gt=args.sweeps_gt)
            t = time.perf_counter()
            man = ds.build_dataset(tmp / "full", cfg, workers=1)
            result["full_dataset_s"] = time.perf_counter() - t
            result["full_samples"] = len(man["samples"])
        else:
            chosen = args.scenes or ([ds.small_scenes()[0]] + ds.small_scenes()[1:] + names[5:6])
            rows = []
            for name in chosen:
                t = time.perf_counter()
                ds._SCENE_CACHE.clear()
                ds._scene(name)
                t_scene = time.perf_counter() - t
                cfg = ds.BuildConfig(scenes=[name], stops_per_scene=1, sweeps_gt=args.sweeps_gt)
                out = tmp / name
                out.mkdir()
                t, c = time.perf_counter(), time.process_time()
                ds.build_static_stop(out, cfg, ds.Task(name, "static", 0))
                t_static, c_static = time.perf_counter() - t, time.process_time() - c
                t, c = time.perf_counter(), time.process_time()
                ds.build_motion_seq(out, cfg, ds.Task(name, "motion", 0))
                t_motion, c_motion = time.perf_counter() - t, time.process_time() - c
                rows.append({"scene": name, "street": ds.scene_setup(name, 0)["street"],
                             "scene_build_s": round(t_scene, 2),
                             "static_stop_s": round(t_static, 2),
                             "static_stop_cpu_s": round(c_static, 2),
                             "motion_seq_s": round(t_motion, 2),
                             "motion_seq_cpu_s": round(c_motion, 2),
                             "load_avg_1min": round(os.getloadavg()[0], 1)})
                print(json.dumps(rows[-1]), flush=True)
            result["per_scene"] = rows
            mean = lambda k: sum(r[k] for r in rows) / len(rows)  # noqa: E731
            est = len(names) * (mean("scene_build_s") + ds.DEFAULT_STOPS * mean("static_stop_s")
                                + ds.DEFAULT_MOTION * mean("motion_seq_s"))
            result["one_stop_s"] = round(mean("static_stop_s"), 2)
            result["one_stop_cpu_s"] = round(mean("static_stop_cpu_s"), 2)
            cpu = len(names) * (ds.DEFAULT_STOPS * mean("static_stop_cpu_s")
                                + ds.DEFAULT_MOTION * mean("motion_seq_cpu_s"))
            # on an idle machine: wall >= CPU / 2 (two cores busy), <= CPU (one core busy)
            result["estimate_idle_2core_s"] = [round(cpu / 2 + len(names) * mean("scene_build_s")
                                                     * 0.5, 1), round(cpu, 1)]
            result["estimate"] = {"scenes": len(names), "stops_per_scene": ds.DEFAULT_STOPS,
                                  "motion_seqs": ds.DEFAULT_MOTION, "workers": 1,
                                  "default_dataset_s": round(est, 1),
                                  "method": f"mean of {len(rows)} scenes x 20 scenes"}
    finally:
        shutil.rmtree(tmp, ignore_errors=True)
    print(json.dumps(result, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
