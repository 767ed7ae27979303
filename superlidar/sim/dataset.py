"""Build the Super LiDAR Intensity dataset: sparse inputs, dense ground truth, reflectance, lanes.

From the simulator (default) or from your own bags (``--from-bags``, stationary spans found by
KISS-ICP odometry: 1 s median-filtered poses within 5 cm and 0.5 deg for >= 5 s). Layout (DESIGN.md and
INTERFACES.md, "Dataset on disk"): ``DIR/manifest.json``; one ``.npz`` per sample and view under
``DIR/samples/<scene>/``; the raw sweeps of every stop under ``DIR/sweeps/<scene>/``; TuSimple
lane labels of the front views of street drives in ``DIR/lanes/<split>.json``.

For every stop: sparse inputs from the first 1, 5 and 10 sweeps, the dense ground truth from
``--sweeps-gt`` sweeps (intensity and depth) and the true reflectance of each dense pixel's
z-buffer winner, in the panorama (1380x240) and the four virtual cameras (240x480, pitch 0 in
the sensor frame: the views look where the mounted sensor looks). Motion sequences: a moving
stretch is simulated into a real bag, read back, tracked with KISS-ICP, its last 5 sweeps fused
with the odometry poses (Eq. 4) as input, and the dense ground truth rendered by static
accumulation at the newest sweep's true pose. The split is by scene. The build is resumable
(every file atomic; a stop counts as done once its record is written; rerun to finish) and
deterministic (every stop is seeded from (seed, scene, stop) only: the same files byte for byte).
"""

from __future__ import annotations

import dataclasses
import hashlib
import json
import shutil
import time
import zlib
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from superlidar.errors import InputError
from superlidar.io.atomic import dumps_json, resumable_build
from superlidar.sim.seeds import sub_seed as _sub_seed

FORMAT = "superlidar-dataset/1"
SPARSE = (1, 5, 10)
MIN_RAW = 20
VIEWS = ("front", "left", "back", "right")
SWEEP = 0.1
H_SAMPLES = list(range(0, 240, 2))
"""TuSimple rows of the 240-row front view (every second row)."""

# --------------------------------------------------------------------------- configuration


@dataclass
class BuildConfig:
    """Everything that decides the dataset's content (all of it goes into the manifest)."""

    scenes: list = field(default_factory=list)
    seed: int = 0
    world: int | None = None      # fresh layouts of the scenes from this world seed (None: fixed)
    stops_per_scene: int = 3
    sweeps_gt: int = 500
    sweeps_raw: int = 20
    motion_seqs: int = 2
    motion_speeds: tuple = (0.7, 1.5)
    motion_sweeps: int = 15
    fused_sweeps: int = 5
    views_pitch_deg: float = 0.0
    day_fraction: float = 0.5
    compress: bool = True

    def validate(self) -> None:
        if self.stops_per_scene < 0 or self.motion_seqs < 0:
            raise InputError("stops_per_scene and motion_seqs must be >= 0")
        if self.sweeps_raw < MIN_RAW:
            raise InputError(f"sweeps_raw must be at least {MIN_RAW} (the dataset contract)")
        if self.sweeps_gt < max(SPARSE):
            raise InputError(f"sweeps_gt must be at least {max(SPARSE)}")
        if self.motion_sweeps < self.fused_sweeps + 3:
            raise InputError(f"motion_sweeps must be at least {self.fused_sweeps + 3}")
        if not self.scenes:
            raise InputError("no scenes to build")

    def record(self) -> dict:
        """The settings as the manifest and the resume check store them (``world`` only when
        given, so a fixed-layout build's records are what they were before worlds existed)."""
        return {k: (list(v) if isinstance(v, tuple) else v) for k, v in dataclasses.asdict(self).items()
                if not (k == "world" and v is None)}


def projections(views_pitch_deg: float = 0.0):
    from superlidar.projection import PanoramicProjection, VirtualCameraRig

    return PanoramicProjection(), VirtualCameraRig(pitch_deg=views_pitch_deg)




# --------------------------------------------------------------------------- splits


def split_scenes(names: list[str], street: set[str] | None = None) -> dict[str, str]:
    """train/val/test by scene (no scene in two splits), about 70/15/15.

    Fixed by the scene names (not the seed): every street scene group with >= 3 members puts at
    least one scene in val and one in test, so lanes exist in each split. 20 scenes -> 14/3/3.
    """
    names = list(dict.fromkeys(names))
    street = set(street or ()) & set(names)
    n = len(names)
    if n == 1:
        return {names[0]: "train"}
    if n == 2:
        return {names[0]: "train", names[1]: "val"}
    n_hold = max(1, int(round(0.15 * n)))
    rank = lambda s: hashlib.sha1(s.encode()).hexdigest()  # noqa: E731
    groups = [sorted([s for s in names if s in street], key=rank),
              sorted([s for s in names if s not in street], key=rank)]
    out = {s: "train" for s in names}
    quota = {"test": n_hold, "val": n_hold}
    if len(groups[0]) >= 3:
        k = max(1, int(round(0.15 * len(groups[0]))))
        for split in ("test", "val"):
            for s in groups[0][:k]:
                out[s] = split
            groups[0] = groups[0][k:]
            quota[split] -= k
    for split in ("test", "val"):
        for g in (groups[1], groups[0]):
            while quota[split] > 0 and g:
                out[g.pop(0)] = split
                quota[split] -= 1
    return out


# --------------------------------------------------------------------------- lanes (TuSimple)


def lane_labels(lanes_world, world_T_sensor, rig=None, view: str = "front",
                h_samples=H_SAMPLES, depth=None, max_lanes: int = 4,
                min_forward: float = 0.5) -> list[list[float]]:
    """TuSimple ``lanes`` of one view: per lane, the x of every ``h_samples`` row (-2 if absent).

    Each (M, 3) world polyline is densified (<= 0.2 m), moved into the sensor frame and projected
    with the rig's continuous pixel coordinates; x is reported in the pixel-centre convention
    (pixel c spans [c - 0.5, c + 0.5), so x = col - 0.5 of the projection formula) where the lane
    crosses the centre of row y (continuous row y + 0.5), at the nearest crossing. With ``depth``
    (the view's dense depth image) a point is kept only where some pixel within +-1 column of it
    holds a return not nearer than the lane (occlusion-aware; no return = not visible).
    At most ``max_lanes`` lanes, the ones passing nearest the sensor sideways, left to right.
    """
    from superlidar.projection import VirtualCameraRig

    rig = rig or VirtualCameraRig()
    T = np.asarray(world_T_sensor, dtype=np.float64)
    h = np.asarray(h_samples, dtype=np.float64)
    out = []
    for lane in lanes_world:
        P = np.asarray(lane, dtype=np.float64)[:, :3]
        if len(P) < 2:
            continue
        seg = np.linalg.norm(np.diff(P, axis=0), axis=1)
        s = np.r_[0.0, np.cumsum(seg)]
        if s[-1] <= 0:
            continue
        sd = np.linspace(0.0, s[-1], max(int(np.ceil(s[-1] / 0.2)) + 1, 2))
        P = np.stack([np.interp(sd, s, P[:, k]) for k in range(3)], -1)
        ps = (P - T[:3, 3]) @ T[:3, :3]                       # sensor frame
        pv = ps @ rig.sensor_R_view(view)                      # view frame
        row, col, _ = rig.pixel_coords(ps, view)
        rng = np.linalg.norm(ps, axis=1)
        ok = pv[:, 0] > min_forward
        a, b = np.arange(len(P) - 1), np.arange(1, len(P))
        segok = ok[a] & ok[b]
        ra, rb = row[a] - 0.5, row[b] - 0.5                    # pixel-centre rows
        # crossing of each segment with each sample row: (S, H)
        dr = (rb - ra)[:, None]
        with np.errstate(divide="ignore", invalid="ignore"):
            f = (h[None] - ra[:, None]) / dr
        cross = segok[:, None] & (np.abs(dr) > 1e-12) & (f >= 0) & (f <= 1)
        xc = (col[a] - 0.5)[:, None] + f * (col[b] - col[a])[:, None]
        rc = rng[a][:, None] + f * (rng[b] - rng[a])[:, None]
        yc = ps[a, 1][:, None] + f * (ps[b, 1] - ps[a, 1])[:, None]
        rc = np.where(cross, rc, np.inf)
        best = np.argmin(rc, axis=0)
        cols = np.arange(len(h))
        has = np.isfinite(rc[best, cols])
        x = np.where(has, xc[best, cols], -2.0)
        r_at = rc[best, cols]
        y_at = yc[best, cols]
        has &= (x >= 0) & (x <= rig.width - 1)
        if depth is not None and has.any():
            d = np.asarray(depth)
            hi = np.clip(h.astype(np.int64), 0, d.shape[0] - 1)
            xi = np.clip(np.rint(np.where(has, x, 0)).astype(np.int64), 0, d.shape[1] - 1)
            win = np.stack([d[hi, np.clip(xi + k, 0, d.shape[1] - 1)] for k in (-1, 0, 1)], -1)
            seen = ((win > 0) & (win >= (r_at[:, None] * 0.93 - 0.3))).any(-1)
            has &= seen
        if has.sum() < 2:
            continue
        x = np.where(has, np.round(x, 2), -2.0)
        out.append((float(np.min(np.abs(y_at[has]))), float(x[has][np.argmax(h[has])]), x))
    out.sort(key=lambda item: item[0])
    out = sorted(out[:max_lanes], key=lambda item: item[1])
    return [[float(v) for v in item[2]] for item in out]


# --------------------------------------------------------------------------- images


def project_all(xyz, intensity, reflectance, pano, rig, views_wanted=("pano",) + VIEWS):
    """{view: (intensity, depth, reflectance-of-the-winner)} float32 images of one cloud."""
    out = {}
    xyz = np.asarray(xyz, np.float32)
    intensity = np.asarray(intensity, np.float32)
    az = np.degrees(np.arctan2(xyz[:, 1], xyz[:, 0])) if len(views_wanted) > 1 else None
    half = np.degrees(np.arctan(rig.width / 2 / rig.fx)) + 1.0
    for v in views_wanted:
        if v == "pano":
            sel, p = None, pano.project(xyz, intensity)
        elif rig.pitch_deg == 0.0 and az is not None:
            # a level view only sees azimuths within its half field of view: project only those
            # (same image: the subset keeps the points' order, so z-buffer ties resolve alike)
            yaw = rig.yaws_deg[rig.names.index(v)]
            sel = np.flatnonzero(np.abs((az - yaw + 180.0) % 360.0 - 180.0) < half)
            p = rig.project_view(xyz[sel], intensity[sel], v)
        else:
            sel, p = None, rig.project_view(xyz, intensity, v)
        refl = None
        if reflectance is not None:
            refl = np.zeros(p.index.shape, np.float32)
            m = p.index >= 0
            idx = p.index[m] if sel is None else sel[p.index[m]]
            refl[m] = np.asarray(reflectance, np.float32)[idx]
        out[v] = (p.intensity.astype(np.float32), p.depth.astype(np.float32), refl)
    return out


def dense_ground_truth(sim, pose, n_sweeps: int, t0: float, window: list):
    """The dense cloud: the static scene from ``n_sweeps`` sweeps, complete behind the agents,
    plus the moving agents as the input ``window`` sweeps saw them.

    Cars and people moving through 50 s of accumulation would leave nearest-wins trails across
    the ground truth (a car driving off down the lane paints the road with its underside), so
    the agents appear only where the input saw them.
    """
    return with_agents(sim.accumulate(pose, n_sweeps, t0=t0, dynamic=False), window)


def with_agents(static, window: list):
    """``static`` (a cloud of the static scene) plus the moving agents as the ``window`` sweeps
    saw them, each point's true reflectance in ``extra["reflectance"]``."""
    from superlidar.scan import Scan

    parts = [static]
    for w in window:
        dyn = w.extra.get("dynamic") if w.extra else None
        if dyn is not None and np.any(dyn):
            dyn = np.asarray(dyn, bool)
            parts.append(Scan(w.xyz[dyn], w.intensity[dyn], w.time[dyn], w.stamp,
                              extra={"reflectance": _reflectance_of(w)[dyn]}))
    if len(parts) == 1:
        return static
    dense = Scan.concatenate(parts)
    dense.extra = {"reflectance": np.concatenate([_reflectance_of(p) for p in parts])}
    return dense


def _reflectance_of(scan):
    r = scan.extra.get("reflectance") if scan.extra else None
    return np.zeros(len(scan), np.float32) if r is None else np.asarray(r, np.float32)


# --------------------------------------------------------------------------- per-scene setup


_SCENE_CACHE: dict = {}


def _scene(name: str, world: int | None = None):
    """The dataset scene ``name``: its fixed layout, or with ``world`` a fresh one
    (:func:`superlidar.sim.scenes.make_world`)."""
    from superlidar.sim import scenes as sc
    from superlidar.sim.simulate import resolve_scene

    key = (name, world)
    if key not in _SCENE_CACHE:
        _SCENE_CACHE.clear()                         # one scene at a time per process (memory)
        _SCENE_CACHE[key] = resolve_scene(name) if world is None else sc.make_world(name, world)
    return _SCENE_CACHE[key]


CAR_KINDS = ("street", "campus_road")
"""Scene kinds driven by a car following the street's right lane (with lane labels); the others
are driven by the ground robot."""


def scene_kind(name: str) -> str:
    from superlidar.sim import scenes as sc

    if name in sc.DEFAULT_SCENES:
        return sc.DEFAULT_SCENES[name][0]
    return _scene(name).kind


def scene_setup(name: str, seed: int) -> dict:
    """Drive kind and mount of a scene's stops, seeded from (seed, scene)."""
    rng = np.random.default_rng(_sub_seed(seed, name, "mount"))
    if scene_kind(name) in CAR_KINDS:
        return {"kind": "car", "mount_height": float(rng.uniform(1.6, 1.9)),
                "mount_pitch_deg": float(rng.uniform(10.0, 20.0)), "street": True}
    return {"kind": "robot", "mount_height": float(rng.uniform(0.35, 0.8)),
            "mount_pitch_deg": 0.0, "street": False}


def stop_drive(name: str, cfg: BuildConfig):
    """The drive whose stops are the scene's static samples (seeded from (seed, scene))."""
    from superlidar.sim.simulate import drive_for

    setup = scene_setup(name, cfg.seed)
    scene = _scene(name, cfg.world)
    return drive_for(scene, 0.0, kind=setup["kind"], seed=_sub_seed(cfg.seed, name, "drive"),
                     n_stops=max(cfg.stops_per_scene, 1),
                     stop_seconds=max(cfg.sweeps_gt, cfg.sweeps_raw) * SWEEP + 1.0,
                     mount_height=setup["mount_height"], mount_pitch_deg=setup["mount_pitch_deg"])


# --------------------------------------------------------------------------- tasks


@dataclass(frozen=True)
class Task:
    scene: str
    kind: str          # static | motion
    index: int

    @property
    def id(self) -> str:
        return f"{self.scene}-{'stop' if self.kind == 'static' else 'motion'}{self.index:02d}"


def _save(path: Path, compress: bool, **arrays) -> None:
    from superlidar.io.atomic import save_npz

    path.parent.mkdir(parents=True, exist_ok=True)
    save_npz(path, compressed=compress, **arrays)


def _condition(cfg: BuildConfig, task: Task) -> str:
    rng = np.random.default_rng(_sub_seed(cfg.seed, task.scene, task.kind, task.index, "cond"))
    return "day" if rng.random() < cfg.day_fraction else "night"


def static_stop(cfg: BuildConfig, task: Task):
    """The simulator of one static stop (its scene cleared of agents passing the sensor, its
    condition and noise seeded from (seed, scene, index)), the sensor pose and the time of the
    stop's first sweep: ``(sim, pose, t_first)``."""
    from superlidar.sim.simulate import clear_agents
    from superlidar.sim.lidar import LidarSimulator

    drive = stop_drive(task.scene, cfg)
    t0, _ = drive.stops[task.index]
    pose = drive.pose_at(t0 + 0.5)
    scene = clear_agents(_scene(task.scene, cfg.world), pose[:2, 3], t0, t0 + 1.0 + (cfg.sweeps_gt + 1) * SWEEP)
    sim = LidarSimulator(scene, condition=_condition(cfg, task),
                         seed=_sub_seed(cfg.seed, task.scene, "static", task.index))
    return sim, pose, t0 + 0.5


def build_static_stop(out: Path, cfg: BuildConfig, task: Task) -> dict:
    """All files of one stop; returns its record (manifest samples + lane lines)."""
    from superlidar.scan import Scan
    from superlidar.sim.simulate import scene_lanes

    setup = scene_setup(task.scene, cfg.seed)
    sim, pose, t_first = static_stop(cfg, task)
    scene, cond = sim.scene, sim.condition
    pano, rig = projections(cfg.views_pitch_deg)
    sweeps = [sim.sweep(pose, t_first + i * SWEEP, duration=SWEEP) for i in range(cfg.sweeps_raw)]
    dense = dense_ground_truth(sim, pose, cfg.sweeps_gt, t_first, sweeps[:max(SPARSE)])
    sw_rel = Path("sweeps") / task.scene / f"{task.id}.npz"
    _save(out / sw_rel, cfg.compress,
          xyz=np.concatenate([s.xyz for s in sweeps]).astype(np.float32),
          intensity=np.concatenate([s.intensity for s in sweeps]).astype(np.float32),
          reflectance=np.concatenate([_reflectance_of(s) for s in sweeps]),
          sweep=np.concatenate([np.full(len(s), i, np.int32) for i, s in enumerate(sweeps)]),
          time=np.concatenate([s.time for s in sweeps]).astype(np.float64))
    sparse = {n: Scan.concatenate(sweeps[:n]) for n in SPARSE}
    sp_img = {n: project_all(sc.xyz, sc.intensity, None, pano, rig) for n, sc in sparse.items()}
    gt_img = project_all(dense.xyz, dense.intensity, _reflectance_of(dense), pano, rig)
    lanes = scene_lanes(scene) if setup["street"] else []
    samples, lane_lines = [], []
    for v in ("pano",) + VIEWS:
        arrays = {}
        for n in SPARSE:
            arrays[f"sparse_{n}_intensity"], arrays[f"sparse_{n}_depth"], _ = sp_img[n][v]
        arrays["dense_intensity"], arrays["dense_depth"], arrays["reflectance"] = gt_img[v]
        rel = Path("samples") / task.scene / f"{task.id}-{v}.npz"
        _save(out / rel, cfg.compress, **arrays)
        sid = f"{task.id}-{v}"
        samples.append({"id": sid, "scene": task.scene, "kind": "static", "view": v,
                        "path": rel.as_posix(), "sweeps": sw_rel.as_posix(), "condition": cond,
                        "drive": setup["kind"], "mount_height": round(setup["mount_height"], 4),
                        "mount_pitch_deg": round(setup["mount_pitch_deg"], 4),
                        "pose": np.round(pose, 6).tolist(), "sweeps_gt": cfg.sweeps_gt})
        if v == "front" and lanes:
            lane_lines.append({"lanes": lane_labels(lanes, pose, rig, "front",
                                                    depth=arrays["dense_depth"]),
                               "h_samples": H_SAMPLES, "raw_file": sid})
    return {"task": task.id, "samples": samples, "lanes": lane_lines}


GT_TIME_OFFSET = 0.5 * SWEEP
"""The moving ground truth is rendered at the newest sweep's mid-time pose (stamp + 0.05 s).

``fuse_with_poses`` moves whole raw sweeps (points measured along the 0.1 s of each sweep) by
one pose per sweep, so the fused cloud straddles its sweep's time span; the sensor pose at
mid-sweep is the one that minimises the mean point displacement (measured on a synthetic room
at 1.5 m/s with KISS-ICP: 7.4 cm mean at mid-sweep against 14.4 / 14.7 cm at start / end).
"""


def quantise_pose(T: np.ndarray, q: float = 1e-9) -> np.ndarray:
    """A pose with its rotation vector and translation rounded to ``q`` (rad, m).

    KISS-ICP's results vary in the last bits from run to run (2e-15 seen across processes);
    rounding 6 orders of magnitude above that keeps the fused input byte-identical between
    builds, at no cost in accuracy.
    """
    from scipy.spatial.transform import Rotation

    T = np.asarray(T, np.float64)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_rotvec(np.round(Rotation.from_matrix(T[:3, :3]).as_rotvec() / q)
                                       * q).as_matrix()
    out[:3, 3] = np.round(T[:3, 3] / q) * q
    return out


def motion_speed(cfg: BuildConfig, task: Task) -> float:
    """Speeds alternate along a scene's sequences, starting at a scene-dependent one (so one
    sequence per scene still gives both speeds across scenes)."""
    k = len(cfg.motion_speeds)
    return float(cfg.motion_speeds[(task.index + zlib.crc32(task.scene.encode())) % k])


@dataclass
class MotionSeq:
    """What decides one motion sequence (seeded from (seed, scene, index)): the drive, the
    scene cleared of agents crossing its path, the start time and the newest sweep's stamp."""

    scene: object
    drive: object
    speed: float
    seed: int
    condition: str
    mount_height: float
    start: float
    t_gt: float

    def record(self, duration: float, work: Path) -> tuple[list, list]:
        """The sequence's drive simulated into a real bag under ``work`` (removed after) and
        read back: ``(scans, imu)``, the sweeps and the built-in IMU's samples."""
        from superlidar.io import read_imu, read_scans
        from superlidar.sim.simulate import simulate_bag

        if work.exists():
            shutil.rmtree(work)
        work.mkdir(parents=True)
        try:
            res = simulate_bag(self.scene, seed=self.seed, duration=duration, out=work / "bag",
                               condition=self.condition, drive=self.drive, start=self.start,
                               progress=False)
            return list(read_scans(res.bag)), list(read_imu(res.bag))
        finally:
            shutil.rmtree(work, ignore_errors=True)

    def ground_truth_sim(self):
        """The simulator of the dense ground truth, its pose and its first sweep's time:
        ``(sim, pose, t_sweep)`` (the sensor stands at the newest sweep's mid-time pose)."""
        from superlidar.sim.lidar import LidarSimulator

        t_new = self.t_gt + GT_TIME_OFFSET
        sim = LidarSimulator(self.scene, condition=self.condition, seed=_sub_seed(self.seed, "gt"))
        return sim, self.drive.pose_at(t_new), t_new - GT_TIME_OFFSET


def motion_seq(cfg: BuildConfig, task: Task) -> MotionSeq:
    """The :class:`MotionSeq` of a motion task, drawn as the dataset builder draws it."""
    from superlidar.sim.simulate import clear_agents, drive_for

    scene = _scene(task.scene, cfg.world)
    setup = scene_setup(task.scene, cfg.seed)
    speed = motion_speed(cfg, task)
    seed = _sub_seed(cfg.seed, task.scene, "motion", task.index)
    rng = np.random.default_rng(seed)
    seq = cfg.motion_sweeps * SWEEP
    mount_h = setup["mount_height"] if setup["kind"] == "robot" else float(rng.uniform(0.4, 0.8))
    drive = drive_for(scene, seq + 8.0, kind="robot", seed=seed, speed=speed, n_stops=0,
                      mount_height=mount_h, mount_pitch_deg=0.0)
    # start once cruising: after the standing start and the acceleration ramp
    t_lo = 1.0 + speed / drive.config.accel + 1.0
    t_hi = max(t_lo, drive.duration - seq - speed / drive.config.accel - 1.0)
    start = float(np.floor(rng.uniform(t_lo, t_hi) * 10) / 10)
    cond = _condition(cfg, task)
    t_gt = start + seq - SWEEP                          # the newest sweep's stamp (drive time)
    scene = clear_agents(scene, lambda t: drive.pose_at(np.minimum(t, t_gt))[:, :2, 3], start,
                         t_gt + (cfg.sweeps_gt + 1) * SWEEP)
    return MotionSeq(scene, drive, speed, seed, cond, mount_h, start, t_gt)


def window_error(poses, drive, t_new: float, k: int) -> tuple[float, float]:
    """The odometry's error over a fused window of ``k`` sweeps whose newest shows ``t_new``:
    the relative pose oldest -> newest sweep against the drive's (metres, degrees)."""
    rel = np.linalg.inv(poses[-1]) @ poses[-k]
    truth = np.linalg.inv(drive.pose_at(t_new)) @ drive.pose_at(t_new - (k - 1) * SWEEP)
    err = np.linalg.inv(truth) @ rel
    cos = np.clip((np.trace(err[:3, :3]) - 1) / 2, -1, 1)
    return float(np.linalg.norm(err[:3, 3])), float(np.degrees(np.arccos(cos)))


def build_motion_seq(out: Path, cfg: BuildConfig, task: Task) -> dict:
    """One motion sample: odometry-fused input from a real simulated bag + exact dense GT."""
    from superlidar.accumulate import fuse_with_poses
    from superlidar.odometry import run_odometry
    from superlidar.sim.simulate import scene_lanes

    ms = motion_seq(cfg, task)
    scene, drive, speed, cond = ms.scene, ms.drive, ms.speed, ms.condition
    setup, mount_h, t_gt = scene_setup(task.scene, cfg.seed), ms.mount_height, ms.t_gt
    scans, _ = ms.record(cfg.motion_sweeps * SWEEP, out / ".work" / task.id)
    poses = [quantise_pose(T) for T in run_odometry(scans)]
    k = cfg.fused_sweeps
    fused = fuse_with_poses(scans[-k:], poses[-k:])
    if len(scans) != cfg.motion_sweeps:
        raise RuntimeError(f"{task.id}: {len(scans)} sweeps read back, {cfg.motion_sweeps} written")
    t_new = t_gt + GT_TIME_OFFSET
    pose = drive.pose_at(t_new)
    err_t, err_r = window_error(poses, drive, t_new, k)
    sim, _, t_sweep = ms.ground_truth_sim()
    dense = dense_ground_truth(sim, pose, cfg.sweeps_gt, t_sweep, [sim.sweep(pose, t_sweep)])
    pano, rig = projections(cfg.views_pitch_deg)
    in_img = project_all(fused.xyz, fused.intensity, None, pano, rig)
    gt_img = project_all(dense.xyz, dense.intensity, _reflectance_of(dense), pano, rig)
    lanes = scene_lanes(scene) if setup["street"] else []
    samples, lane_lines = [], []
    for v in ("pano",) + VIEWS:
        arrays = {}
        arrays[f"fused_{k}_intensity"], arrays[f"fused_{k}_depth"], _ = in_img[v]
        arrays["dense_intensity"], arrays["dense_depth"], arrays["reflectance"] = gt_img[v]
        rel = Path("samples") / task.scene / f"{task.id}-{v}.npz"
        _save(out / rel, cfg.compress, **arrays)
        sid = f"{task.id}-{v}"
        samples.append({"id": sid, "scene": task.scene, "kind": "motion", "view": v,
                        "path": rel.as_posix(), "speed": speed, "condition": cond,
                        "drive": "robot", "mount_height": round(mount_h, 4),
                        "mount_pitch_deg": 0.0, "pose": np.round(pose, 6).tolist(),
                        "sweeps_gt": cfg.sweeps_gt, "fused_sweeps": k,
                        "odometry_error_m": round(err_t, 5),
                        "odometry_error_deg": round(err_r, 5)})
        if v == "front" and lanes:
            lane_lines.append({"lanes": lane_labels(lanes, pose, rig, "front",
                                                    depth=arrays["dense_depth"]),
                               "h_samples": H_SAMPLES, "raw_file": sid})
    return {"task": task.id, "samples": samples, "lanes": lane_lines}


def _run_task(args) -> dict:
    out, cfg, task = args
    out = Path(out)
    t = time.perf_counter()
    rec = (build_static_stop if task.kind == "static" else build_motion_seq)(out, cfg, task)
    from superlidar.io.atomic import write_json

    write_json(out / ".progress" / f"{task.id}.json", rec)   # the stop is done only now
    return {"task": task.id, "seconds": time.perf_counter() - t}


# --------------------------------------------------------------------------- the build


def _clean_temporaries(out: Path) -> None:
    """Remove what a killed build left half-written (atomic writes' temporaries, work dirs)."""
    from superlidar.io.atomic import clean_stale_tree

    if (out / ".work").exists():
        shutil.rmtree(out / ".work", ignore_errors=True)
    clean_stale_tree(out)


def manifest_header(cfg: BuildConfig, splits: dict, source: str = "simulator") -> dict:
    pano, rig = projections(cfg.views_pitch_deg)
    return {
        "format": FORMAT,
        "source": source,
        "sensor": {"model": "Livox MID-360" + (" (simulated)" if source == "simulator" else ""),
                   "sweep_rate_hz": 10, "points_per_sweep": 20000, "imu_rate_hz": 200,
                   "fov_deg": {"horizontal": 360, "up": 52.0, "down": -7.0}},
        "projection": {
            "pano": dataclasses.asdict(pano),
            "views": {**dataclasses.asdict(rig), "names": list(VIEWS),
                      "note": "views in the sensor frame; pitch_deg 0 uses the sensor's whole "
                              "field of view (a pitched mount already makes the front view look "
                              "down at the road)"}},
        "seed": cfg.seed,
        "ground_truth": "dense_*: static accumulation of sweeps_gt sweeps at the sample's true "
                        "pose of the static scene (complete behind moving agents), plus the "
                        "agents as the input window saw them (static: the first 10 sweeps; "
                        "motion: the newest sweep's time); reflectance: true surface reflectance "
                        "of each dense pixel's z-buffer winner (0 = none/unknown)",
        "build": {k: v for k, v in cfg.record().items() if k not in ("scenes",)},
        "scenes": list(cfg.scenes),
        "splits": {s: [n for n in cfg.scenes if splits[n] == s] for s in ("train", "val", "test")},
        "lanes": {"format": "tusimple", "view": "front", "h_samples": H_SAMPLES,
                  "files": {s: f"lanes/{s}.json" for s in ("train", "val", "test")},
                  "x_convention": "pixel centres at integer x; -2 = no lane at that row"},
    }


def _assemble(out: Path, header: dict, tasks: list[Task], splits: dict) -> dict:
    from superlidar.io.atomic import write_json, write_text

    samples, lanes = [], {"train": [], "val": [], "test": []}
    for task in tasks:
        rec = json.loads((out / ".progress" / f"{task.id}.json").read_text())
        split = splits[task.scene]
        for s in rec["samples"]:
            samples.append({"id": s["id"], "split": split, **{k: v for k, v in s.items()
                                                               if k != "id"}})
        lanes[split] += rec["lanes"]
    for split, lines in lanes.items():
        if lines or any(splits[t.scene] == split for t in tasks):
            write_text(out / "lanes" / f"{split}.json",
                       "".join(dumps_json(l, separators=(",", ":")) + "\n" for l in lines))
    manifest = {**header, "samples": samples}
    write_json(out / "manifest.json", manifest)
    return manifest


def _tasks(cfg: BuildConfig) -> list[Task]:
    tasks = []
    for name in cfg.scenes:
        tasks += [Task(name, "static", k) for k in range(cfg.stops_per_scene)]
        tasks += [Task(name, "motion", k) for k in range(cfg.motion_seqs)]
    return tasks


def _execute(out: Path, cfg: BuildConfig, todo: list[Task], workers: int, progress: bool,
             desc: str):
    from tqdm import tqdm

    bar = tqdm(total=len(todo), desc=desc, unit="stop", disable=None if progress else True)
    timings = []
    try:
        if workers <= 1:
            for task in todo:
                timings.append(_run_task((str(out), cfg, task)))
                bar.update(1)
        else:
            import multiprocessing as mp
            from concurrent.futures import ProcessPoolExecutor, as_completed

            with ProcessPoolExecutor(workers, mp_context=mp.get_context("spawn")) as pool:
                futs = [pool.submit(_run_task, (str(out), cfg, t)) for t in todo]
                for f in as_completed(futs):
                    timings.append(f.result())
                    bar.update(1)
    finally:
        bar.close()
    return timings


@resumable_build()
def build_dataset(out, cfg: BuildConfig, workers: int = 1, progress: bool = True) -> dict:
    """Build (or finish building) the simulated dataset in ``out``; returns the manifest."""
    from superlidar.sim import scenes as sc
    from superlidar.sim.simulate import resolve_scene

    cfg.validate()
    for name in cfg.scenes:
        if name not in sc.DEFAULT_SCENES:
            if name not in sc.SCENE_KINDS:
                resolve_scene(name)   # raises InputError listing the known scenes
            raise InputError(f"dataset scenes must be default scenes (fixed seeds): '{name}' is a "
                             f"kind; known scenes: {', '.join(sc.DEFAULT_SCENES)}")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_same_build(out, cfg)
    _clean_temporaries(out)
    street = {n for n in cfg.scenes if scene_setup(n, cfg.seed)["street"]}
    splits = split_scenes(cfg.scenes, street)
    tasks = _tasks(cfg)
    todo = [t for t in tasks if not (out / ".progress" / f"{t.id}.json").exists()]
    _execute(out, cfg, todo, workers, progress, "dataset")
    return _assemble(out, manifest_header(cfg, splits), tasks, splits)


def _check_same_build(out: Path, cfg: BuildConfig, source: str = "simulator") -> None:
    """Refuse to resume into a folder built with other settings (it would mix datasets)."""
    from superlidar.io.atomic import write_json

    stamp = {"source": source, **cfg.record()}
    p = out / ".progress" / "config.json"
    if p.exists():
        old = json.loads(p.read_text())
        if old != json.loads(json.dumps(stamp)):
            diff = sorted(k for k in set(old) | set(stamp) if old.get(k) != json.loads(
                json.dumps(stamp)).get(k))
            raise InputError(f"{out} holds a dataset built with other settings ({', '.join(diff)}); "
                             f"use another --out or the same options")
    else:
        write_json(p, stamp)


# --------------------------------------------------------------------------- user bags


STILL_TRANSLATION = 0.05
STILL_ROTATION_DEG = 0.5
STILL_SECONDS = 5.0


def stationary_spans(stamps, poses, max_translation: float = STILL_TRANSLATION,
                     max_rotation_deg: float = STILL_ROTATION_DEG,
                     min_seconds: float = STILL_SECONDS, smooth_s: float = 1.0):
    """Index spans [i, j] (inclusive) where the sensor stood still for >= ``min_seconds``.

    KISS-ICP poses of a sensor standing still jitter by a few cm from sweep to sweep (measured
    on simulated MID-360 stops: 5 cm / 0.3 deg in a hall, 14 cm / 0.6 deg among vegetation,
    with the default 0.7 m voxels), so the poses are first median-filtered over ``smooth_s``;
    a span is still while every filtered pose stays within ``max_translation`` m and
    ``max_rotation_deg`` of the span's median pose. Spans are grown greedily, do not overlap, and lose half a filter
    window at each end that borders motion.
    """
    from scipy.ndimage import median_filter
    from scipy.spatial.transform import Rotation

    stamps = np.asarray(stamps, dtype=np.float64)
    P = np.asarray(poses, dtype=np.float64)
    n = len(P)
    if n == 0:
        return []
    rate = 1.0 / max(np.median(np.diff(stamps)), 1e-6) if n > 1 else 10.0
    w = max(1, int(round(smooth_s * rate)) | 1)
    rv = Rotation.from_matrix(np.einsum("ji,njk->nik", P[0, :3, :3], P[:, :3, :3])).as_rotvec()
    X = np.c_[P[:, :3, 3], np.degrees(rv)]
    Xf = median_filter(X, size=(w, 1), mode="nearest") if w > 1 else X

    def still(i, j):
        ref = np.median(Xf[i:j + 1], axis=0)
        d = Xf[i:j + 1] - ref
        return (np.linalg.norm(d[:, :3], axis=1).max() < max_translation
                and np.linalg.norm(d[:, 3:], axis=1).max() < max_rotation_deg)

    spans, i = [], 0
    while i < n:
        j = i
        step = max(1, int(rate))                     # grow a second at a time, then refine
        while j + step < n and still(i, j + step):
            j += step
        while j + 1 < n and still(i, j + 1):
            j += 1
        # the filter blurs the span's edges by half a window: trim them where motion borders
        a, b = (i + w // 2 if i > 0 else i), (j - w // 2 if j < n - 1 else j)
        if b > a and stamps[b] - stamps[a] >= min_seconds:
            spans.append((a, b))
            i = j + 1
        else:
            i += max(1, w // 2)
    return spans


@resumable_build()
def build_from_bags(bags, out, cfg: BuildConfig, topic: str | None = None,
                    split: str | None = None, progress: bool = True,
                    still: tuple = (STILL_TRANSLATION, STILL_ROTATION_DEG, STILL_SECONDS)) -> dict:
    """A dataset from your own bags: one static sample set per stationary span (no reflectance).

    Each bag is a scene; ``split`` forces one split for all, else by scene as for the simulator.
    """
    from superlidar.accumulate import accumulate_static
    from superlidar.io import read_scans
    from superlidar.io.atomic import write_json
    from superlidar.odometry import run_odometry

    bags = [Path(b) for b in bags]
    for b in bags:
        if not b.exists():
            raise InputError(f"bag not found: {b}")
    names = []
    for b in bags:
        stem = b.name[:-len(b.suffix)] if b.suffix in (".bag", ".mcap", ".db3") else b.name
        name = stem
        k = 2
        while name in names:
            name, k = f"{stem}_{k}", k + 1
        names.append(name)
    cfg = dataclasses.replace(cfg, scenes=names, motion_seqs=0)
    if cfg.sweeps_raw < MIN_RAW:
        raise InputError(f"--sweeps-raw must be at least {MIN_RAW} (the dataset contract)")
    if split is not None and split not in ("train", "val", "test"):
        raise InputError(f"--split must be train, val or test, not '{split}'")
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    _check_same_build(out, cfg, source="bags")
    _clean_temporaries(out)
    splits = {n: split for n in names} if split else split_scenes(names)
    pano, rig = projections(cfg.views_pitch_deg)
    tasks: list[Task] = []
    for bag, name in zip(bags, names):
        scans = [s for s in read_scans(bag, topic) if len(s)]
        if len(scans) < max(SPARSE):
            raise InputError(f"{bag}: only {len(scans)} non-empty sweeps")
        poses = run_odometry(scans, progress=progress)
        stamps = np.array([s.stamp for s in scans])
        spans = stationary_spans(stamps, poses, *still)
        for k, (i, j) in enumerate(spans):
            task = Task(name, "static", k)
            tasks.append(task)
            if (out / ".progress" / f"{task.id}.json").exists():
                continue
            span = scans[i:j + 1]
            raw = span[:max(cfg.sweeps_raw, 1)]
            dense = accumulate_static(span[:cfg.sweeps_gt])
            sw_rel = Path("sweeps") / name / f"{task.id}.npz"
            _save(out / sw_rel, cfg.compress,
                  xyz=np.concatenate([s.xyz for s in raw]).astype(np.float32),
                  intensity=np.concatenate([s.intensity for s in raw]).astype(np.float32),
                  reflectance=np.zeros(sum(len(s) for s in raw), np.float32),
                  sweep=np.concatenate([np.full(len(s), q, np.int32) for q, s in enumerate(raw)]),
                  time=np.concatenate([s.time for s in raw]).astype(np.float64))
            sp_img = {}
            for n in SPARSE:
                acc = accumulate_static(span[:n])
                sp_img[n] = project_all(acc.xyz, acc.intensity, None, pano, rig)
            gt_img = project_all(dense.xyz, dense.intensity, None, pano, rig)
            samples = []
            for v in ("pano",) + VIEWS:
                arrays = {}
                for n in SPARSE:
                    arrays[f"sparse_{n}_intensity"], arrays[f"sparse_{n}_depth"], _ = sp_img[n][v]
                arrays["dense_intensity"], arrays["dense_depth"], _ = gt_img[v]
                arrays["reflectance"] = np.zeros_like(arrays["dense_depth"])
                rel = Path("samples") / name / f"{task.id}-{v}.npz"
                _save(out / rel, cfg.compress, **arrays)
                samples.append({"id": f"{task.id}-{v}", "scene": name, "kind": "static",
                                "view": v, "path": rel.as_posix(), "sweeps": sw_rel.as_posix(),
                                "bag": str(bag), "span_s": [float(stamps[i]), float(stamps[j])],
                                "sweeps_gt": min(cfg.sweeps_gt, len(span))})
            write_json(out / ".progress" / f"{task.id}.json",
                       {"task": task.id, "samples": samples, "lanes": []})
    if not tasks:
        raise InputError(f"no stationary span (>= {still[2]:g} s, < {still[0]:g} m, "
                         f"< {still[1]:g} deg) found in the bags")
    return _assemble(out, manifest_header(cfg, splits, source="bags"), tasks, splits)


DEFAULT_STOPS = 3
DEFAULT_MOTION = 2
SMALL = dict(stops_per_scene=1, sweeps_gt=50, sweeps_raw=20, motion_seqs=1)


def small_scenes() -> list[str]:
    """Two default scenes: the first street scene and the first other one."""
    from superlidar.sim import scenes as sc

    names = list(sc.DEFAULT_SCENES)
    street = [n for n in names if scene_setup(n, 0)["street"]]
    other = [n for n in names if n not in street]
    return (street[:1] + other[:1]) or names[:2]
