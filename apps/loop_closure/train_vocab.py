"""Train the shipped ORB vocabulary (``weights/vocabulary_orb.npz``) on simulated training drives.

``python -m apps.loop_closure.train_vocab [--out weights/vocabulary_orb.npz] [--k 10] [--depth 3]``

Images: in each training scene (the dataset's ``DEFAULT_SCENES``, never the benchmark's seed-1000+
scenes), ``--per-scene`` poses spread along a robot drive, each the 5-sweep static accumulation of
the MID-360 simulator at night, projected to the 1380 x 240 panorama and densified like a
keyframe (``--densifier``, default auto: the shipped model, else IP-basic), then ORB
(:class:`~apps.loop_closure.orb.OrbExtractor` defaults). Clustering:
:func:`~apps.loop_closure.vocabulary.train_vocabulary`. The recipe is stored in the file's ``info``.
"""

from __future__ import annotations

import argparse
import time

import numpy as np

TRAIN_SCENES = ("library_a", "garden_a", "campus_road_a", "parking_lot_a", "courtyard_a", "atrium_a",
                "plaza_b", "alley_a")


def collect_descriptors(scenes=TRAIN_SCENES, per_scene: int = 12, densifier: str = "auto",
                        seed: int = 0, sweeps: int = 5):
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
    for name in tqdm(scenes, desc="vocabulary scenes"):
        scene = make_scene(name)
        drive = make_drive(scene, "robot", seed=seed, n_stops=0)
        sim = LidarSimulator(scene, condition="night", seed=seed)
        for t in np.linspace(1.0, drive.duration - 1.0, per_scene):
            s = sim.accumulate(drive.pose_at(t), sweeps, t0=float(t))
            p = proj.project(s.xyz, s.intensity)
            out.append(orb.extract(*densify(p.intensity, p.depth)).desc)
    return out, what


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--out", default=str(__import__("apps.loop_closure.vocabulary",
                                                    fromlist=["SHIPPED"]).SHIPPED))
    ap.add_argument("--k", type=int, default=10, help="branching of the vocabulary tree")
    ap.add_argument("--depth", type=int, default=3, help="levels (words <= k^depth)")
    ap.add_argument("--per-scene", type=int, default=12, help="images per training scene")
    ap.add_argument("--densifier", default="auto")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    from .vocabulary import train_vocabulary

    t0 = time.time()
    sets, what = collect_descriptors(per_scene=args.per_scene, densifier=args.densifier, seed=args.seed)
    voc = train_vocabulary(sets, k=args.k, depth=args.depth, seed=args.seed, info={
        "scenes": list(TRAIN_SCENES), "images_per_scene": args.per_scene, "densifier": what,
        "image": "5-sweep static accumulation, night, robot mount, 1380x240 panorama",
        "orb": "apps.loop_closure.orb.OrbConfig defaults", "command":
        f"python -m apps.loop_closure.train_vocab --k {args.k} --depth {args.depth} --per-scene {args.per_scene} "
        f"--densifier {args.densifier} --seed {args.seed}"})
    voc.save(args.out)
    print(f"vocabulary of {voc.size} words from {len(sets)} images "
          f"({sum(len(s) for s in sets)} descriptors, densifier {what}) -> {args.out} "
          f"in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
