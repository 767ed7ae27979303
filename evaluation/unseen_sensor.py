"""A sensor the densifier never saw: the self-supervised fine-tune (``train densifier
--from-bags``) against the shipped MID-360 model and against the same model fine-tuned with that
sensor's ground truth; then the real Livox frames of ``bench real``, fine-tuned on some and
scored on another (leave-one-frame-out, leave-points-out).

``python -m evaluation.unseen_sensor --work DIR [--json FILE]``

The simulated sensor (:func:`sensor`): the real Livox Mid-70 scan table
(``shared/data/real/livox_scan_patterns_mid40_mid70/mid70.npy``: a 70 deg rosette, 100,000 points/s,
so 10,000 a sweep against the MID-360's 20,000 over 360 deg) pitched up 20 deg so that it fits the
panorama's -7..52 deg; other intensity physics: Eq. 6-7 with another gain and near-field optics
(``C`` 9,000 against 15,000, ``r_d`` 0.05 mm against 0.09 mm: the near-field loss reaches twice as
far) and a detector response ``150 (I / 150)^0.8`` on the diffuse counts.

Data: robot drives through fresh layouts of the atrium and parking-lot kinds. Training worlds
(seeds 1, 2): one bag each (``bag_seconds`` of a drive at 1 m/s, the self-supervised input) and
``train_stops`` static stops each with the ground truth (5-sweep input, ``gt_sweeps``-sweep dense
image, true reflectance) for the supervised fine-tune. Scoring: ``test_stops`` stops each of the
validation worlds 501 and 502, never trained on. Both fine-tunes start from the shipped panorama
weights with the same steps, batch and learning rate; the supervised one trains on whole
panoramas, the self-supervised one on 384-column crops around the returns (the sensor sees about
100 deg). Scores: masked PSNR of L2 against the dense intensity (5-sweep input) and of L3 against the
true reflectance, and the share of the gap (shipped -> ground-truth fine-tune) that the
self-supervised fine-tune recovers.

Real frames: the four files of ``bench real`` (projected as it does); for each, the shipped
weights are fine-tuned self-supervised on the other three and scored on it with ``bench real``'s
hidden draw (seed 0 + file index, hide 0.2), against IP-basic and the shipped weights.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

KINDS = ("atrium_a", "parking_lot_a")
TRAIN_WORLDS = (1, 2)
TEST_WORLDS = (501, 502)
PITCH_DEG = 20.0
GAMMA = 0.8
REAL = Path(__file__).resolve().parents[1] / ".." / "shared" / "data" / "real"


def sensor():
    """(ScanPattern, IntensityModel) of the unseen sensor."""
    from superlidar.intensity import IntensityModel
    from superlidar.sim.pattern import ScanPattern

    pat = ScanPattern.from_file(REAL / "livox_scan_patterns_mid40_mid70" / "mid70.npy")
    v = pat.unit_vectors(pat.azimuth, pat.elevation).astype(np.float64)
    t = np.radians(PITCH_DEG)
    R = np.array([[np.cos(t), 0.0, -np.sin(t)], [0.0, 1.0, 0.0], [np.sin(t), 0.0, np.cos(t)]])
    v = v @ R.T
    az, el = np.arctan2(v[:, 1], v[:, 0]), np.arcsin(np.clip(v[:, 2], -1, 1))
    pattern = ScanPattern(points_per_second=pat.points_per_second, kind="table", name="mid70 pitched up 20 deg",
                          azimuth=az, elevation=el, fov_deg=(float(np.degrees(el.min())), float(np.degrees(el.max()))))
    return pattern, IntensityModel(C=9000.0, r_d=0.05e-3)


def response(raw: np.ndarray) -> np.ndarray:
    """The unseen sensor's detector response on the diffuse counts (retro-reflective ones kept)."""
    raw = np.asarray(raw, np.float32)
    return np.where(raw <= 150, np.round(150.0 * (raw / 150.0) ** GAMMA), raw).astype(np.float32)


def _sim(scene, seed):
    from superlidar.sim.lidar import LidarSimulator

    pattern, model = sensor()
    return LidarSimulator(scene, pattern=pattern, intensity_model=model, seed=seed)


def write_bag(scene, seed: int, seconds: float, out: Path):
    """A drive at 1 m/s through ``scene`` seen by the unseen sensor, as a ROS2 bag."""
    from superlidar.io import write_scans
    from superlidar.scan import Scan
    from superlidar.sim.drives import make_drive
    from superlidar.sim.simulate import EPOCH, SWEEP, clear_agents

    drive = make_drive(scene, seed=seed, n_stops=0, speed=1.0)
    seconds = min(seconds, drive.duration - 0.2)
    scene = clear_agents(scene, lambda t: drive.pose_at(t)[:, :2, 3], 0.0, seconds)
    sim = _sim(scene, seed)

    def sweeps():
        for i in range(int(seconds / SWEEP)):
            s = sim.sweep(drive.pose_at, i * SWEEP, SWEEP)
            yield Scan(s.xyz, response(s.intensity), s.time + EPOCH, s.stamp + EPOCH)

    write_scans(out, sweeps(), msg="custom", ros=2, storage="mcap", overwrite=True)
    return out


def stops(scene, seed: int, n: int, gt_sweeps: int) -> list[dict]:
    """``n`` static stops along the scene's drive: 5-sweep input, dense ground truth, reflectance."""
    from superlidar.sim.dataset import project_all, projections
    from superlidar.sim.drives import make_drive

    pano, rig = projections()
    drive = make_drive(scene, seed=seed, n_stops=0, speed=1.0)
    sim = _sim(scene, seed)
    out = []
    for k, t in enumerate(np.linspace(0.1, 0.9, n) * drive.duration):
        pose = drive.pose_at(float(t))
        acc = sim.accumulate(pose, gt_sweeps, t0=100.0 * k, dynamic=False)
        raw = response(acc.intensity)
        refl = acc.extra["reflectance"]
        few = acc.extra["sweep"] < 5
        si, sd, _ = project_all(acc.xyz[few], raw[few], None, pano, rig, ("pano",))["pano"]
        di, dd, rr = project_all(acc.xyz, raw, refl, pano, rig, ("pano",))["pano"]
        out.append({"sparse_5_intensity": si, "sparse_5_depth": sd, "dense_intensity": di,
                    "dense_depth": dd, "reflectance": rr})
    return out


def write_dataset(root: Path, samples: dict[str, list[dict]]) -> Path:
    """A superlidar-dataset/1 folder of static panorama samples (split -> list of sample arrays)."""
    from densifier.data import FORMAT
    from superlidar.io.atomic import save_npz, write_json

    rows = []
    for split, items in samples.items():
        for k, arr in enumerate(items):
            rel = f"samples/{split}-{k:03d}-pano.npz"
            save_npz(root / rel, **arr)
            rows.append({"id": f"{split}-{k:03d}-pano", "split": split, "scene": f"{split}{k}", "kind": "static",
                         "view": "pano", "path": rel})
    write_json(root / "manifest.json", {"format": FORMAT, "sensor": "unseen (Mid-70 table)",
                                        "projection": {"pano": {"width": 1380, "height": 240}},
                                        "samples": rows})
    return root


def score(weights, samples: list[dict]) -> dict:
    """Mean masked PSNR of L2 (dense intensity) and L3 (reflectance) of ``weights`` (None: IP-basic)."""
    from densifier.baselines import ip_basic
    from densifier.infer import Densifier
    from evaluation.metrics import psnr

    d = None if weights is None else Densifier.load(weights, precision="fp32")
    l2, l3 = [], []
    for s in samples:
        valid = s["dense_depth"] > 0
        if d is None:
            pi, _ = ip_basic(s["sparse_5_intensity"], s["sparse_5_depth"])
            l2.append(psnr(np.clip(pi, 0, 1), s["dense_intensity"], valid))
            continue
        r = d.densify(s["sparse_5_intensity"], s["sparse_5_depth"])
        l2.append(psnr(r.raw_intensity, s["dense_intensity"], valid))
        rv = valid & (s["reflectance"] > 0)
        l3.append(psnr(np.clip(r.intensity, 0, 1), np.clip(s["reflectance"], 0, 1), rv))
    return {"psnr_l2": float(np.mean(l2)), "psnr_l3": float(np.mean(l3)) if l3 else None}


def _train(argv: list[str]) -> None:
    # the user's command, as a user runs it (a process: evaluation sits below the command layer)
    code = subprocess.call([sys.executable, "-m", "superlidar.cli", "train", "densifier", *argv])
    if code:
        raise SystemExit(f"train densifier {' '.join(argv)} exited {code}")


def simulated(work: Path, steps: int, lr: float, bag_seconds: float, train_stops: int, test_stops: int,
              gt_sweeps: int, threads: int) -> dict:
    from densifier.infer import SHIPPED
    from superlidar.sim import scenes as sc

    t0 = time.perf_counter()
    bags, train, test = [], [], []
    for kind, w in zip(KINDS, TRAIN_WORLDS):
        scene = sc.make_world(kind, w)
        bag = work / f"bag_{kind}_w{w}"
        if not bag.exists():
            write_bag(scene, w, bag_seconds, bag)
        bags.append(bag)
        train += stops(scene, w + 100, train_stops, gt_sweeps)
    for kind, w in zip(KINDS, TEST_WORLDS):
        test += stops(sc.make_world(kind, w), w, test_stops, gt_sweeps)
    data = write_dataset(work / "gt_dataset", {"train": train[1:], "val": train[:1]})
    t_sim = time.perf_counter() - t0
    common = ["--init", str(SHIPPED["pano"]), "--threads", str(threads), "--no-progress", "--overwrite",
              "--set", f"steps={steps}", "--set", f"lr={lr}", "--set", "batch=2",
              "--set", f"ckpt_every={max(1, steps // 3)}", "--set", "val_samples=4"]
    t1 = time.perf_counter()
    _train(["--from-bags", *map(str, bags), "--out", str(work / "run_selfsup"), *common])
    t_ss = time.perf_counter() - t1
    t1 = time.perf_counter()
    _train(["--data", str(data), "--out", str(work / "run_gt"), *common, "--set", "augment=false"])
    t_gt = time.perf_counter() - t1
    res = {"shipped": score(SHIPPED["pano"], test), "ip_basic": score(None, test),
           "selfsup": score(work / "run_selfsup" / "last.pt", test),
           "gt_finetune": score(work / "run_gt" / "last.pt", test)}
    gap = res["gt_finetune"]["psnr_l2"] - res["shipped"]["psnr_l2"]
    res["recovered_share_l2"] = (res["selfsup"]["psnr_l2"] - res["shipped"]["psnr_l2"]) / gap if gap else None
    g3 = res["gt_finetune"]["psnr_l3"] - res["shipped"]["psnr_l3"]
    res["recovered_share_l3"] = (res["selfsup"]["psnr_l3"] - res["shipped"]["psnr_l3"]) / g3 if g3 else None
    res.update(test_samples=len(test), train_stops=len(train) - 1, seconds={"simulate": t_sim,
               "selfsup": t_ss, "gt_finetune": t_gt}, steps=steps, lr=lr)
    return res


def real(work: Path, steps: int, lr: float, threads: int, hide: float = 0.2, seed: int = 0) -> dict:
    """Leave-one-frame-out on the real frames of ``bench real``."""
    import dataclasses

    from densifier.baselines import ip_basic
    from densifier.config import SelfSupConfig, TrainConfig
    from densifier.infer import SHIPPED, Densifier
    from densifier.selfsup import fine_tune
    from evaluation.bench_real import REAL_FILES, project_real
    from evaluation.metrics import psnr

    imgs = [project_real(REAL / f, "pano", 100.0)[:2] for f in REAL_FILES]
    shipped = Densifier.load(SHIPPED["pano"], precision="fp32")
    cfg = TrainConfig(steps=steps, lr=lr, batch=2, ckpt_every=steps, val_samples=3,
                      selfsup=SelfSupConfig(hide=hide, w_consist=0.0))
    rows = []
    for k, name in enumerate(REAL_FILES):
        others = [i for i in range(len(imgs)) if i != k]
        frames = {"intensity": np.stack([imgs[i][0] for i in others]), "depth": np.stack([imgs[i][1] for i in others]),
                  "pose": np.stack([np.eye(4)] * len(others)), "group": np.arange(len(others)),
                  "held": np.zeros(len(others), bool), "pair_a": np.zeros(0, np.int64),
                  "pair_b": np.zeros(0, np.int64), "pair_count": np.zeros(0, np.int64),
                  "flat_a": np.zeros(0, np.int64), "flat_b": np.zeros(0, np.int64)}
        run = work / f"real_fold{k}"
        fine_tune(dataclasses.replace(cfg), frames, SHIPPED["pano"], run, seed=k, threads=threads,
                  precision="fp32", progress=False)
        tuned = Densifier.load(run / "last.pt", precision="fp32")
        inten, depth = imgs[k]
        valid = depth > 0
        rng = np.random.default_rng(seed + k)            # bench real's draw
        hidden = valid & (rng.random(valid.shape) < hide)
        si, sd = np.where(hidden, 0, inten).astype(np.float32), np.where(hidden, 0, depth).astype(np.float32)
        row = {"file": name}
        for key, fn in (("ip_basic", lambda: ip_basic(si, sd)[0]),
                        ("shipped", lambda: shipped.densify(si, sd).raw_intensity),
                        ("selfsup", lambda: tuned.densify(si, sd).raw_intensity)):
            row[key] = psnr(np.clip(fn(), 0, 1), inten, hidden)
        rows.append(row)
    mean = {k: float(np.mean([r[k] for r in rows])) for k in ("ip_basic", "shipped", "selfsup")}
    return {"frames": rows, "mean": mean, "steps": steps, "lr": lr, "hide": hide}


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.unseen_sensor", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--work", type=Path, required=True, help="folder for the bags, datasets and runs")
    ap.add_argument("--json", type=Path, default=None, help="results, machine-readable")
    ap.add_argument("--steps", type=int, default=150, help="fine-tune steps (both fine-tunes)")
    ap.add_argument("--lr", type=float, default=3e-4)
    ap.add_argument("--bag-seconds", type=float, default=30.0)
    ap.add_argument("--train-stops", type=int, default=5, help="ground-truth stops per training world")
    ap.add_argument("--test-stops", type=int, default=4, help="stops per test world")
    ap.add_argument("--gt-sweeps", type=int, default=40, help="sweeps of the dense ground truth (40: the whole 4 s Mid-70 table)")
    ap.add_argument("--real-steps", type=int, default=60, help="fine-tune steps per real fold")
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--skip", choices=("sim", "real"), default=None)
    a = ap.parse_args(argv)
    import torch

    torch.set_num_threads(a.threads)
    a.work.mkdir(parents=True, exist_ok=True)
    res = {}
    if a.skip != "sim":
        res["simulated"] = simulated(a.work, a.steps, a.lr, a.bag_seconds, a.train_stops, a.test_stops,
                                     a.gt_sweeps, a.threads)
        print(json.dumps(res["simulated"], indent=1))
    if a.skip != "real":
        res["real"] = real(a.work, a.real_steps, a.lr, a.threads)
        print(json.dumps(res["real"], indent=1))
    if a.json:
        from superlidar.io.atomic import write_json

        write_json(a.json, res)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
