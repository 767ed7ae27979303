"""Train the shipped ORB vocabulary (``weights/vocabulary_orb.npz``) on simulated training drives.

``python -m apps.loop_closure.train_vocab [--out weights/vocabulary_orb.npz] [--k 10] [--depth 3]
[--scene-seeds 0] [--conditions night] [--descriptors FILE]``

Images: in each training scene (the dataset's named training scenes ``TRAIN_SCENES``, plus, with
``--scene-seeds N``, N more of each of their kinds with seeds 300..300+N-1; never the benchmark's
seed-1000+ scenes), ``--per-scene`` poses spread along a robot drive, each the 5-sweep static
accumulation of the MID-360 simulator (``--conditions``, taken in turn along the drive),
projected to the 1380 x 240 panorama and densified like a keyframe (``--densifier``, default auto:
the shipped model, else IP-basic), then ORB (:class:`~apps.loop_closure.orb.OrbExtractor`
defaults). ``--descriptors FILE`` keeps the descriptors (made once, then read back: vocabularies of
other sizes from the same images). Clustering: :func:`~apps.loop_closure.vocabulary.train_vocabulary`.
The recipe is stored in the file's ``info``.
"""

from __future__ import annotations

import argparse
import time
from pathlib import Path

import numpy as np

TRAIN_SCENES = ("library_a", "garden_a", "campus_road_a", "parking_lot_a", "courtyard_a", "atrium_a",
                "plaza_b", "alley_a")
EXTRA_SEED0 = 300      # extra training scenes of each kind: seeds 300, 301, ...


def training_scenes(extra_seeds: int = 0) -> list:
    """The named training scenes, then ``extra_seeds`` more (kind, seed) of each of their kinds."""
    from superlidar.sim.scenes import DEFAULT_SCENES

    kinds = [DEFAULT_SCENES[n][0] for n in TRAIN_SCENES]
    return list(TRAIN_SCENES) + [(k, EXTRA_SEED0 + s) for s in range(extra_seeds) for k in kinds]


def collect_descriptors(scenes=TRAIN_SCENES, per_scene: int = 12, densifier: str = "auto",
                        seed: int = 0, sweeps: int = 5, conditions=("night",)):
    """ORB descriptors of ``per_scene`` densified panoramas in each scene (a name, or (kind, seed))."""
    from tqdm import tqdm

    from superlidar.projection import PanoramicProjection
    from superlidar.sim.drives import make_drive
    from superlidar.sim.lidar import LidarSimulator
    from superlidar.sim.scenes import make_scene

    from .keyframes import make_densify
    from .orb import OrbExtractor

    densify, what = make_densify(densifier)
    proj = PanoramicProjection()
    orb = OrbExtractor(projection=proj)
    out = []
    bar = tqdm(total=len(scenes) * per_scene, desc="vocabulary images", unit="img")
    for name in scenes:
        scene = make_scene(*name) if isinstance(name, tuple) else make_scene(name)
        drive = make_drive(scene, "robot", seed=seed, n_stops=0)
        sims = {c: LidarSimulator(scene, condition=c, seed=seed) for c in conditions}
        for i, t in enumerate(np.linspace(1.0, drive.duration - 1.0, per_scene)):
            s = sims[conditions[i % len(conditions)]].accumulate(drive.pose_at(t), sweeps, t0=float(t))
            p = proj.project(s.xyz, s.intensity)
            out.append(orb.extract(*densify(p.intensity, p.depth)).desc)
            bar.update()
    bar.close()
    return out, what


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--out", default=str(__import__("apps.loop_closure.vocabulary",
                                                    fromlist=["SHIPPED"]).SHIPPED))
    ap.add_argument("--k", type=int, default=10, help="branching of the vocabulary tree")
    ap.add_argument("--depth", type=int, default=3, help="levels (words <= k^depth)")
    ap.add_argument("--per-scene", type=int, default=12, help="images per training scene")
    ap.add_argument("--scene-seeds", type=int, default=0,
                    help=f"more scenes of each training kind (seeds {EXTRA_SEED0}, {EXTRA_SEED0 + 1}, ...)")
    ap.add_argument("--conditions", default="night", help="simulated conditions, taken in turn: night,day")
    ap.add_argument("--densifier", default="auto")
    ap.add_argument("--descriptors", default=None,
                    help="an .npz of the training descriptors: read if it exists, else made and written")
    ap.add_argument("--max-descriptors", type=int, default=200_000, help="clustered at most (a random subset)")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from superlidar.errors import InputError
    from superlidar.io.atomic import save_npz

    from .vocabulary import train_vocabulary

    conditions = tuple(c.strip() for c in args.conditions.split(",") if c.strip())
    if not conditions or any(c not in ("day", "night") for c in conditions):
        raise InputError(f"--conditions are day and/or night, got {args.conditions!r}")
    t0 = time.time()
    scenes = training_scenes(args.scene_seeds)
    recipe = {"scenes": [s if isinstance(s, str) else f"{s[0]}:{s[1]}" for s in scenes],
              "images_per_scene": args.per_scene, "conditions": list(conditions)}
    dpath = Path(args.descriptors) if args.descriptors else None
    if dpath is not None and dpath.exists():
        z = np.load(dpath, allow_pickle=False)
        desc, counts = z["descriptors"], z["counts"]
        sets = np.split(desc, np.cumsum(counts)[:-1])
        what = str(z["densifier"])
        print(f"read {len(sets)} images' descriptors from {dpath}")
    else:
        sets, what = collect_descriptors(scenes, args.per_scene, args.densifier, args.seed,
                                         conditions=conditions)
        if dpath is not None:
            save_npz(dpath, descriptors=np.concatenate(sets), counts=np.array([len(s) for s in sets]),
                     densifier=np.array(what))
    cmd = (f"python -m apps.loop_closure.train_vocab --k {args.k} --depth {args.depth} --per-scene "
           f"{args.per_scene} --scene-seeds {args.scene_seeds} --conditions {','.join(conditions)} "
           f"--max-descriptors {args.max_descriptors} --densifier {args.densifier} --seed {args.seed}")
    voc = train_vocabulary(sets, k=args.k, depth=args.depth, seed=args.seed,
                           max_descriptors=args.max_descriptors, info={
        **recipe, "densifier": what,
        "image": "5-sweep static accumulation, robot mount, 1380x240 panorama",
        "orb": "apps.loop_closure.orb.OrbConfig defaults", "command": cmd})
    voc.save(args.out)
    print(f"vocabulary of {voc.size} words from {len(sets)} images "
          f"({sum(len(s) for s in sets)} descriptors, densifier {what}) -> {args.out} "
          f"in {time.time() - t0:.0f} s")
    return 0


def _cli(argv=None) -> int:
    """``main`` with bad input reported as one line and exit status 2 (as ``superlidar`` does)."""
    import sys

    from superlidar.errors import InputError

    try:
        return main(argv)
    except InputError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    raise SystemExit(_cli())
