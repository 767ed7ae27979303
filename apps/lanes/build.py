"""Build the lane dataset: front views of simulated street drives with TuSimple labels.

``superlidar dataset lanes --out DIR`` gives the paper's split sizes (1,300 train / 300 val /
200 test front views; ``--train/--val/--test``) with up to four lanes, day and night, straight
and curved, 1-4 lane roads. Every street drive is made the way ``superlidar bench lanes`` makes
its drives and replayed the way ``superlidar lanes`` replays a bag:

1. a procedural street (``make_scene("street", seed=s)``: 1 + s % 4 lanes, curved if
   (s // 4) % 2) is driven by a car (sensor 1.7 m up, pitched 15 deg forward, 1-3.5 m/s) into a
   real ROS2 bag (``simulate_bag``), day or night;
2. the bag is read back, every sweep registered with KISS-ICP and the newest 5 sweeps fused
   (``superlidar.fusion.fused_frames``, paper Eq. 4, point by point with the bag's gyro:
   ``--fuse imu``, the default since 2026-12-24); every ``--stride``-th fused frame is
   kept (consecutive fused frames share 4 of their 5 sweeps; the default stride 3 keeps frames
   0.3 s apart, 0.3-1 m at the drive speeds);
3. the fused cloud is projected to the front view (``fused_5_intensity``/``fused_5_depth``: the
   sparse input the sensor gives) and densified by the shipped views densifier
   (``densified_intensity`` L3, ``densified_raw_intensity`` L2, ``densified_depth`` D2: what
   the deployed system feeds the lane model);
4. the exact dense view is ray cast at the true pose, one ray per pixel centre through
   ``LidarSimulator.trace`` (noise-free; the sensor's reflectivity-dependent range limit and the
   day range factor applied; moving agents where they are at that time): ``dense_intensity``
   (Eq. 6-7, quantised like the sensor), ``dense_depth`` (range, m) and ``reflectance``;
5. the labels are the scene's 3D lanes (a double centre line counts as one lane, its centre:
   ``apps.lanes.labels.merge_double_lines``, as the replay's labels do) projected at the true pose (the newest sweep's mid-time,
   ``GT_TIME_OFFSET``) with ``superlidar.sim.dataset.lane_labels``, visibility judged on the
   ray-cast ``dense_depth`` of step 4 (``apps.lanes.labels.geometry_labels``): the scene's geometry, never the
   densifier under test, and exactly the rule ``superlidar lanes --labels <bag>.lanes.json``
   (and so ``superlidar bench lanes``) scores with, so training targets and benchmark labels
   agree. Frames with no visible lane are left out.

Street seeds: train 100 + j, val 500 + j, test 700 + j (j = 0, 1, ...): no street in two splits,
none shared with the default dataset (0..7) or the bench (1000 + 16 seed + offset); within a
split the lane count and curvature cycle every 8 streets and day/night alternate so that each
combination gets both. ``--seed`` seeds the drives (speed, start, sensor noise), not the
streets. Layout (``apps.lanes.data.load_split`` reads it): ``DIR/manifest.json``
(``superlidar-dataset/1``), ``DIR/samples/<street>/<id>.npz``, ``DIR/lanes/<split>.json``
(TuSimple json lines, ``raw_file`` = sample id). Every file is written atomically; a street
counts as done once its record is in ``DIR/.progress/``, so a killed build resumes where it
stopped (rerun the same command).

After the shipped views densifier changes, ``--redensify`` refreshes a built dataset without
simulating it again: every stored ``fused_5`` view goes through the new densifier and its labels
are judged again on the stored ray-cast depth (the rule of step 5: a densifier never changes
them; a dataset built before the rule gets its labels from geometry this way), frames left with
no visible lane are dropped, and streets are added if a split falls short
(:func:`redensify_lane_dataset`).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from apps.lanes.labels import geometry_labels, label_lanes
from superlidar.errors import InputError
from superlidar.io.atomic import clean_stale_tree, dumps_json, resumable_build
from superlidar.odometry import STEADY_HISTORY, VERTICAL_HISTORY

SPLITS = ("train", "val", "test")
SEED_BASE = {"train": 100, "val": 500, "test": 700}
MAX_STREETS = {"train": 400, "val": 200, "test": 200}   # seeds stay below the next split's base


@dataclass
class LaneBuildConfig:
    """Everything that decides the lane dataset's content (all of it goes into the manifest)."""

    train: int = 1300
    val: int = 300
    test: int = 200
    seed: int = 0
    frames_per_street: int = 30     # kept frames per street drive (before frames without lanes)
    stride: int = 3
    fused_sweeps: int = 5
    speed: tuple = (1.0, 3.5)       # m/s, uniform per drive
    mount_height: float = 1.7
    mount_pitch_deg: float = 15.0
    min_lanes: int = 1
    compress: bool = True
    fuse: str = "imu"               # point by point with the gyro (fuse_deskewed), or "odometry"
    steady: int = STEADY_HISTORY    # imu: KISS-ICP's positions refit over this many sweeps (0: off)
    vertical: int = VERTICAL_HISTORY  # imu + steady: the accelerometer's height over this many (0: off)
    world: int | None = None        # fresh street layouts from this world seed (None: the fixed ones)

    def validate(self) -> None:
        for s in SPLITS:
            if getattr(self, s) < 0:
                raise InputError(f"{s} must be >= 0")
        if self.train + self.val + self.test == 0:
            raise InputError("nothing to build: --train, --val and --test are all 0")
        if self.frames_per_street < 1 or self.stride < 1 or self.fused_sweeps < 1:
            raise InputError("frames_per_street, stride and fused_sweeps must be >= 1")
        if not (0 < self.speed[0] <= self.speed[1]):
            raise InputError(f"speed must be 0 < min <= max, got {self.speed}")
        if self.fuse not in ("odometry", "imu"):
            raise InputError(f"fuse {self.fuse!r}: choose odometry or imu")
        from superlidar.fusion import check_steady

        check_steady(self.steady, "steady")
        check_steady(self.vertical, "vertical")
        if self.fuse == "imu" and self.fused_sweeps < 2:
            raise InputError("fuse imu needs 2 or more fused sweeps")

    def target(self, split: str) -> int:
        return int(getattr(self, split))


def street_seed(split: str, j: int) -> int:
    return SEED_BASE[split] + j


def street_scene(s: int, world: int | None = None):
    """Street ``s`` of the lane dataset: its fixed layout, or a fresh one of world ``world``
    (the same lane count and shape, :func:`superlidar.sim.scenes.make_world`)."""
    from superlidar.sim import scenes

    return scenes.make_world("street", world, seed=s)


def street_condition(j: int) -> str:
    """Day/night alternate, and flip every 8 streets, so every (lanes, curved) combination of a
    split's 8-street cycle is seen by day and by night."""
    return ("day", "night")[(j + j // 8) % 2]


def _drive_rng(cfg: LaneBuildConfig, s: int) -> np.random.Generator:
    return np.random.default_rng([int(cfg.seed) & 0xFFFFFFFF, s, 7])


# --------------------------------------------------------------------------- one frame


# --------------------------------------------------------------------------- one street


@dataclass(frozen=True)
class Street:
    split: str
    index: int

    @property
    def seed(self) -> int:
        return street_seed(self.split, self.index)

    @property
    def id(self) -> str:
        return f"street{self.seed:04d}"


def build_street(out: Path, cfg: LaneBuildConfig, st: Street, densifier=None) -> dict:
    """Simulate, replay and label one street drive; returns its record (samples + lane lines)."""
    from apps.lanes.data import load_densifier
    from superlidar.io import read_scans
    from superlidar.odometry import interpolate_poses, read_tum
    from superlidar.fusion import fused_frames, resolve_fusion
    from superlidar.projection import VirtualCameraRig
    from superlidar.sim.simulate import EPOCH, clear_agents, drive_for, simulate_bag
    from superlidar.sim.dataset import GT_TIME_OFFSET, H_SAMPLES, SWEEP
    from superlidar.sim.lidar import LidarSimulator

    s = st.seed
    rng = _drive_rng(cfg, s)
    n_lanes, curved = 1 + s % 4, bool((s // 4) % 2)
    cond = street_condition(st.index)
    speed = float(rng.uniform(*cfg.speed))
    n_sweeps = cfg.fused_sweeps + cfg.stride * (cfg.frames_per_street - 1)
    duration = n_sweeps * SWEEP
    scene = street_scene(s, cfg.world)
    lanes_world = label_lanes(scene)
    if not lanes_world:
        raise RuntimeError(f"street {s} has no lanes")
    drive_seed = int(rng.integers(0, 2**31 - 1))
    drive = drive_for(scene, duration + 0.5, kind="car", seed=drive_seed, speed=speed, n_stops=0,
                      mount_height=cfg.mount_height, mount_pitch_deg=cfg.mount_pitch_deg)
    start = float(np.floor(rng.uniform(0.0, max(0.0, drive.duration - duration - 0.5)) * 10) / 10)
    densifier = densifier or load_densifier(None)
    rig = VirtualCameraRig()
    work = out / ".work" / st.id
    shutil.rmtree(work, ignore_errors=True)
    work.mkdir(parents=True)
    samples, lines = [], []
    try:
        res = simulate_bag(scene, seed=drive_seed, duration=duration, out=work / "bag",
                           condition=cond, drive=drive, start=start, progress=False)
        stamps, poses = read_tum(res.gt_tum)
        seen = clear_agents(scene, lambda t: drive.pose_at(t)[:, :2, 3], start, start + duration)
        sim = LidarSimulator(seen, condition=cond, seed=drive_seed, noise=False)   # as in the bag
        fuse, gyro = resolve_fusion(res.bag, cfg.fuse, cfg.fused_sweeps)
        for k, (i, scan, fused, _T) in enumerate(fused_frames(read_scans(res.bag), cfg.fused_sweeps,
                                                              fuse, gyro=gyro, steady=cfg.steady,
                                                              vertical=cfg.vertical)):
            if k % cfg.stride:
                continue
            t_abs = scan.stamp + GT_TIME_OFFSET
            pose = interpolate_poses(stamps, poses, np.array([t_abs]))[0]
            lanes, (di, dd, dr) = geometry_labels(sim, lanes_world, pose, rig, t_abs - EPOCH, seed=i)
            if len(lanes) < cfg.min_lanes:
                continue
            sp = rig.project_view(fused.xyz, fused.intensity, "front")
            dn = densifier.densify(sp.intensity, sp.depth)
            sid = f"{st.id}-f{i:04d}"
            rel = Path("samples") / st.id / f"{sid}.npz"
            from superlidar.io.atomic import save_npz

            (out / rel).parent.mkdir(parents=True, exist_ok=True)
            save_npz(out / rel, compressed=cfg.compress,
                     fused_5_intensity=sp.intensity.astype(np.float32),
                     fused_5_depth=sp.depth.astype(np.float32),
                     densified_intensity=dn.intensity, densified_raw_intensity=dn.raw_intensity,
                     densified_depth=dn.depth, dense_intensity=di, dense_depth=dd, reflectance=dr)
            samples.append({"id": sid, "split": st.split, "scene": st.id, "kind": "motion",
                            "view": "front", "path": rel.as_posix(), "street_seed": s,
                            "lanes_on_road": n_lanes, "curved": curved, "condition": cond,
                            "speed": round(speed, 4), "drive": "car",
                            "mount_height": cfg.mount_height, "mount_pitch_deg": cfg.mount_pitch_deg,
                            "fused_sweeps": cfg.fused_sweeps, "frame": i,
                            "pose": np.round(pose, 6).tolist(), "labelled_lanes": len(lanes)})
            lines.append({"lanes": lanes, "h_samples": list(H_SAMPLES), "raw_file": sid})
    finally:
        shutil.rmtree(work, ignore_errors=True)
    return {"street": st.id, "split": st.split, "samples": samples, "lanes": lines, "labels": LABELS}


def redensify_street(out: Path, cfg: LaneBuildConfig, rec: dict, densifier) -> dict:
    """One built street through another densifier: its samples' ``densified_*`` arrays rewritten
    (atomically) from their stored ``fused_5`` views and their labels judged again on the stored
    ray-cast depth (geometry, whatever the densifier); frames left with fewer than
    ``cfg.min_lanes`` lanes drop out of the returned record (their files are removed by the
    caller once the record is saved)."""
    from superlidar.io.atomic import save_npz
    from superlidar.projection import VirtualCameraRig
    from superlidar.sim.dataset import H_SAMPLES, lane_labels

    rig = VirtualCameraRig()
    seed = int(rec["samples"][0]["street_seed"]) if rec["samples"] else None
    lanes_world = label_lanes(street_scene(seed, cfg.world)) if seed is not None else []
    samples, lines, dropped = [], [], []
    for smp in rec["samples"]:
        path = out / smp["path"]
        with np.load(path) as z:
            arrays = {k: z[k] for k in z.files}
        lanes = lane_labels(lanes_world, np.asarray(smp["pose"]), rig, "front",
                            depth=arrays["dense_depth"])
        if len(lanes) < cfg.min_lanes:
            dropped.append(smp["path"])
            continue
        dn = densifier.densify(arrays["fused_5_intensity"], arrays["fused_5_depth"])
        arrays.update(densified_intensity=dn.intensity, densified_raw_intensity=dn.raw_intensity,
                      densified_depth=dn.depth)
        save_npz(path, compressed=cfg.compress, **arrays)
        samples.append({**smp, "labelled_lanes": len(lanes)})
        lines.append({"lanes": lanes, "h_samples": list(H_SAMPLES), "raw_file": smp["id"]})
    return {**rec, "samples": samples, "lanes": lines, "dropped": dropped, "labels": LABELS}


_WORKER: dict = {}


def _shipped_densifier():
    """The shipped views densifier, loaded once per process (and again if the file changes)."""
    from apps.lanes.data import load_densifier

    sha = _densifier_id()["sha256"]
    if _WORKER.get("densifier_sha256") != sha:
        _WORKER["densifier"], _WORKER["densifier_sha256"] = load_densifier(None), sha
    return _WORKER["densifier"]


def _run_street(args) -> dict:
    out, cfg, st = args
    out = Path(out)
    import torch

    torch.set_num_threads(1)
    t = time.perf_counter()
    rec = build_street(out, cfg, st, _shipped_densifier())
    rec["seconds"] = round(time.perf_counter() - t, 2)
    from superlidar.io.atomic import write_json

    write_json(out / ".progress" / f"{st.split}-{st.id}.json", rec, indent=None)  # done only now
    return rec


def _redensify_record(args) -> int:
    """Pool task: refresh one street's record to densifier ``sha``; returns its kept frames."""
    out, cfg, rec_path, sha = args
    out, rec_path = Path(out), Path(rec_path)
    import torch

    from superlidar.io.atomic import write_json

    torch.set_num_threads(1)
    rec = redensify_street(out, cfg, json.loads(rec_path.read_text()), _shipped_densifier())
    dropped = rec.pop("dropped")   # the record now carries labels from geometry (LABELS)
    write_json(rec_path, {**rec, "densifier_sha256": sha}, indent=None)  # done only now
    for rel in dropped:
        (out / rel).unlink(missing_ok=True)
    return len(rec["samples"])


# --------------------------------------------------------------------------- the build


def _progress_path(out: Path, st: Street) -> Path:
    return out / ".progress" / f"{st.split}-{st.id}.json"


def _done(out: Path, st: Street) -> dict | None:
    p = _progress_path(out, st)
    return json.loads(p.read_text()) if p.exists() else None


def _densifier_id() -> dict:
    from densifier.infer import SHIPPED

    p = Path(SHIPPED["views"])
    h = hashlib.sha256(p.read_bytes()).hexdigest() if p.is_file() else None
    return {"weights": p.name, "sha256": h}


LABELS = "geometry"
"""How the labels' visibility is judged: on the ray-cast depth (since 2026-12-25; the sets built
before judged it on the densified depth, ``"densified"``: ``--redensify`` relabels them)."""

LATER_SETTINGS = {"fuse": "odometry", "steady": 0, "vertical": 0, "labels": "densified"}
"""Build settings added after the first sets were built, with what those sets did."""


def _build_settings(cfg: LaneBuildConfig) -> dict:
    """What decides a street's content (the split sizes do not), as stored in config.json
    (``world`` only when given: a fixed-layout build's settings are what they were)."""
    build = {k: v for k, v in dataclasses.asdict(cfg).items() if not (k == "world" and v is None)}
    for split in SPLITS:
        build.pop(split)
    build["labels"] = LABELS
    return json.loads(json.dumps(build))


def _stored_settings(conf: dict) -> dict:
    """A stored config.json's ``build``, with the settings it predates filled in."""
    return {**LATER_SETTINGS, **conf.get("build", {})}


def _check_same_build(out: Path, cfg: LaneBuildConfig, dens: dict) -> None:
    from superlidar.io.atomic import write_json

    key = {"build": _build_settings(cfg), "densifier": json.loads(json.dumps(dens))}
    p = out / ".progress" / "config.json"
    if p.exists():
        old = json.loads(p.read_text())
        if {**old, "build": _stored_settings(old)} != key:
            raise InputError(f"{out} holds a lane build with other settings or another densifier; "
                             f"use a fresh --out")
    else:
        write_json(p, key)


@resumable_build()
def build_lane_dataset(out, cfg: LaneBuildConfig, workers: int = 1, progress: bool = True) -> dict:
    """Build (or finish) the lane dataset in ``out``; returns the manifest."""
    from tqdm import tqdm

    from superlidar.io.atomic import write_json, write_text
    from superlidar.sim.dataset import H_SAMPLES, manifest_header, BuildConfig, FORMAT

    cfg.validate()
    out = Path(out)
    if out.exists() and not out.is_dir():
        raise InputError(f"--out {out} exists and is not a folder")
    (out / ".progress").mkdir(parents=True, exist_ok=True)
    dens = _densifier_id()
    _check_same_build(out, cfg, dens)
    shutil.rmtree(out / ".work", ignore_errors=True)
    clean_stale_tree(out)

    total = sum(cfg.target(s) for s in SPLITS)
    bar = tqdm(total=total, desc="lane dataset", unit="view", disable=None if progress else True)
    got = {s: [] for s in SPLITS}        # per split: records of streets in order
    order = ("val", "train", "test")     # val first: training can start before test is built
    pool = None
    try:
        if workers > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor

            pool = ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn"))
        for split in order:
            need = cfg.target(split)
            j, have = 0, 0
            while have < need:
                # the streets this split still needs (an estimate; more follow if frames drop out)
                batch = []
                est = have
                while est < need:
                    if j >= MAX_STREETS[split]:
                        raise InputError(f"split {split}: {MAX_STREETS[split]} streets give fewer "
                                         f"than {need} labelled views; lower --{split}")
                    batch.append(Street(split, j))
                    est += cfg.frames_per_street
                    j += 1
                todo = [st for st in batch if _done(out, st) is None]
                if pool is None:
                    for st in todo:
                        _run_street((str(out), cfg, st))
                        bar.update(len(_done(out, st)["samples"]))
                else:
                    from concurrent.futures import as_completed

                    futs = [pool.submit(_run_street, (str(out), cfg, st)) for st in todo]
                    for f in as_completed(futs):
                        bar.update(len(f.result()["samples"]))
                for st in batch:
                    rec = _done(out, st)
                    got[split].append(rec)
                    have += len(rec["samples"])
    finally:
        bar.close()
        if pool is not None:
            pool.shutdown(cancel_futures=True)
    shutil.rmtree(out / ".work", ignore_errors=True)

    # assemble: exactly the target count per split (the last street's surplus frames dropped)
    samples, streets = [], {s: [] for s in SPLITS}
    for split in SPLITS:
        keep, lines = [], []
        for rec in got[split]:
            room = cfg.target(split) - len(keep)
            if room <= 0:
                break
            keep += rec["samples"][:room]
            lines += rec["lanes"][:room]
            if rec["samples"]:
                streets[split].append(rec["street"])
        samples += keep
        write_text(out / "lanes" / f"{split}.json",
                   "".join(dumps_json(l, separators=(",", ":")) + "\n" for l in lines))
    header = manifest_header(BuildConfig(scenes=["street"]), {"street": "train"})
    header.update({
        "format": FORMAT, "source": "simulator (street drives replayed through KISS-ICP fusion)",
        "seed": cfg.seed, "build": {**{k: (list(v) if isinstance(v, tuple) else v)
                                      for k, v in dataclasses.asdict(cfg).items()
                                      if not (k == "world" and v is None)},
                                   "labels": LABELS, "command": "superlidar dataset lanes"},
        "scenes": [n for s in SPLITS for n in streets[s]],
        "splits": streets,
        "densifier": dens,
        "ground_truth": "dense_*: one ray per pixel centre cast at the true pose (noise-free, the "
                        "sensor's range limit); densified_*: the fused_5 view through the shipped "
                        "views densifier (L3, L2, D2); lanes: scene lanes at the true pose, "
                        "visibility judged on the ray-cast dense_depth (as `superlidar lanes "
                        "--labels`): geometry, never a model output",
    })
    header["projection"]["views"]["note"] = ("views in the sensor frame (pitch_deg 0); the sensor "
                                             f"is mounted {cfg.mount_pitch_deg} deg forward-down")
    header["lanes"]["h_samples"] = list(H_SAMPLES)
    manifest = {**header, "samples": samples}
    write_json(out / "manifest.json", manifest)
    return manifest


def redensify_lane_dataset(out, cfg: LaneBuildConfig, workers: int = 1, progress: bool = True) -> dict:
    """Bring a built lane dataset to the shipped views densifier without simulating it again.

    Every street record in ``DIR/.progress`` not yet made with the shipped weights (its
    ``densifier_sha256``) is refreshed by :func:`redensify_street`, each saved when done (a
    killed refresh resumes: rerun it); then the build settings are re-keyed to the new densifier
    and :func:`build_lane_dataset` reassembles the splits, simulating more streets where frames
    dropped out. Returns the manifest."""
    from tqdm import tqdm

    from superlidar.io.atomic import write_json

    out = Path(out)
    if not (out / "manifest.json").is_file() or not (out / ".progress" / "config.json").is_file():
        raise InputError(f"{out} holds no lane build to redensify (no manifest.json / .progress)")
    cfg.validate()
    dens = _densifier_id()
    conf_path = out / ".progress" / "config.json"
    conf = json.loads(conf_path.read_text())
    same = lambda b: {k: v for k, v in b.items() if k != "labels"}  # noqa: E731  (relabelled here)
    if same(_build_settings(cfg)) != same(_stored_settings(conf)):
        raise InputError(f"{out} was built with other settings; pass the build's own options")
    recs = sorted(p for p in (out / ".progress").glob("*.json") if p.name != "config.json")
    todo = [p for p in recs if (lambda r: r.get("densifier_sha256") != dens["sha256"]
                                or r.get("labels", "densified") != LABELS)(json.loads(p.read_text()))]
    bar = tqdm(total=len(todo), desc="redensify streets", unit="street",
               disable=None if progress else True)
    tasks = [(str(out), cfg, str(p), dens["sha256"]) for p in todo]
    try:
        if workers > 1 and len(tasks) > 1:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
                for f in as_completed([pool.submit(_redensify_record, t) for t in tasks]):
                    f.result()
                    bar.update(1)
        else:
            for t in tasks:
                _redensify_record(t)
                bar.update(1)
    finally:
        bar.close()
    write_json(conf_path, {**conf, "densifier": dens, "build": _build_settings(cfg)})
    return build_lane_dataset(out, cfg, workers=workers, progress=progress)
