"""Train the shipped ORB vocabulary (``weights/vocabulary_orb.npz``) on simulated training drives.

``superlidar train vocabulary [--out weights/vocabulary_orb.npz] [--k 10] [--depth 3]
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
