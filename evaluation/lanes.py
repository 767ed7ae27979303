"""The paper's lane table (Sec. IV-B-2): accuracy, FDR, FNR and FPS per scenario.

Four scenarios, each a fresh simulated street drive built from ``--seed`` (street seeds
``1000 + 16 seed + offset``, never used by the dataset, whose street scenes use seeds 0..7):
``day`` (2 lanes, straight, sunlight), ``night`` (2 lanes, straight, no sunlight), ``curved``
(2 lanes, curved, night) and ``multi-lane`` (4 lanes, straight, night). Each drive is written to a
real bag and replayed exactly as ``superlidar lanes`` does (KISS-ICP fusion of 5 sweeps, front
view, views densifier, lane model), once per image source (``sources``: ours, IP-basic's fill, the
sparse view; :mod:`apps.lanes.sources`); labels are the scene's 3D lanes projected at the true
poses, visible where the ray-cast geometry shows them, the same for every source.
The TuSimple metric at 480 px width; ``fps`` is the lane model's (network + decoding + NMS, batch
1, with the refinement and the visibility step after it), ``replay_hz`` the whole bag-to-lanes
loop (the first N sweeps read before the first frame included; the networks loaded and warmed up
before it, ``LanePipeline.warm_up``), ``steady_hz`` the same after the
first frame, the rate of a long drive. With ``--data DIR`` the model is scored on a split
of a lane dataset instead (``--split test``), with rows per condition, road shape and lane count.
"""

from __future__ import annotations

from pathlib import Path

from superlidar.errors import InputError
from superlidar.odometry import STEADY_HISTORY, VERTICAL_HISTORY

SCENARIOS = {  # name -> (seed offset, condition); street lanes = 1 + seed % 4, curved if (seed // 4) % 2
    "day": (1, "day"),
    "night": (9, "night"),
    "curved": (5, "night"),
    "multi-lane": (3, "night"),
}


def scenario_seed(seed: int, name: str) -> int:
    return 1000 + 16 * int(seed) + SCENARIOS[name][0]


def run_scenario(name: str, seed: int, work: Path, pipelines: dict, duration: float, speed: float,
                 mount_height: float, mount_pitch: float, rec=None, figures: Path | None = None,
                 fuse: str = "odometry", steady: int = STEADY_HISTORY,
                 vertical: int = VERTICAL_HISTORY, world: int | None = None) -> list[dict]:
    """One scenario's drive simulated, then replayed and scored once per image source
    (``pipelines``: source name -> :class:`apps.lanes.replay.LanePipeline`, :mod:`apps.lanes
    .sources`), all against the same labels: street ``scenario_seed(seed, name)``, its fixed
    layout or with ``world`` a fresh one (the same lane count and shape). One row per source;
    ``rec`` records the first source's replay."""
    from apps.lanes.replay import WorldLaneLabels, replay_bag
    from superlidar.sim.scenes import make_world
    from superlidar.sim.simulate import simulate_bag

    s = scenario_seed(seed, name)
    bag = work / (f"{name}_{s}" if world is None else f"{name}_w{world}_{s}")
    scene = "street" if world is None else make_world("street", world, seed=s)
    res = simulate_bag(scene, seed=s, duration=duration, out=bag,
                       condition=SCENARIOS[name][1],
                       kind="car", speed=speed, n_stops=0, mount_height=mount_height,
                       mount_pitch_deg=mount_pitch, progress=False)
    if res.lanes_json is None:
        raise InputError(f"scenario {name}: the street scene has no lanes")
    labels = None
    rows = []
    for k, (source, pipeline) in enumerate(pipelines.items()):
        if labels is None:   # one ray cast per frame for every source (the same rig)
            labels = WorldLaneLabels(res.lanes_json, Path(str(res.bag).rstrip("/") + ".gt.tum"),
                                     pipeline.rig)
        fig_dir = None
        if figures is not None:
            fig_dir = Path(figures) / (name if len(pipelines) == 1 else f"{name}_{source}")
            fig_dir.mkdir(parents=True, exist_ok=True)
        r = replay_bag(res.bag, pipeline, labels=labels, progress=False, rec=rec if k == 0 else None,
                       previews=10 if fig_dir else 0, preview_dir=fig_dir, fuse=fuse,
                       steady=steady, vertical=vertical)
        sc = r.scores
        rows.append({"scenario": name, "source": source, "accuracy": sc.accuracy, "fdr": sc.fdr,
                     "fnr": sc.fnr, "fps": r.lane_fps, "f1": sc.f1, "replay_hz": r.hz,
                     "steady_hz": r.steady_hz, "frames": r.frames, "street_seed": s, "world": world,
                     "condition": SCENARIOS[name][1],
                     "median_ms": {k: round(v, 2) for k, v in r.ms.items()}})
    return rows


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
