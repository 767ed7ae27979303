"""Simulate a MID-360 drive through a procedural scene into a real ROS bag.

The bag holds Livox ``CustomMsg`` sweeps on ``/livox/lidar`` (10 Hz; ``livox_ros_driver2`` for
ROS2, ``livox_ros_driver`` for ROS1) and the built-in IMU on ``/livox/imu``
(``sensor_msgs/Imu``, 200 Hz, noise and random-walk bias). Beside the bag: ``<bag>.gt.tum``, the
true sensor pose (world_T_sensor) at every sweep's header stamp, and for street scenes
``<bag>.lanes.json``, the lane polylines in 3D world coordinates with what rebuilds the scene as
simulated (``truth``: :func:`superlidar.sim.scenes.scene_truth`; the ``condition`` and the
stamps' ``t_offset``), so labels can judge visibility on the scene's own geometry.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from superlidar.errors import InputError

EPOCH = 1_700_000_000.0
"""Drive time 0 is this Unix time in the bag (stamps look like a real recording's)."""

SWEEP = 0.1


@dataclass
class SimResult:
    """What :func:`simulate_bag` wrote, and the truth behind it."""

    bag: Path
    gt_tum: Path
    lanes_json: Path | None
    scene: str
    n_sweeps: int
    n_points: int
    stamps: np.ndarray                 # (S,) sweep header stamps (absolute s)
    poses: np.ndarray                  # (S, 4, 4) true world_T_sensor at those stamps
    drive: object = None               # the superlidar.sim.drives.Drive
    t_offset: float = EPOCH            # absolute stamp = drive time + t_offset
    scans: list = field(default_factory=list)  # the simulated sweeps (only with keep_scans=True)


def resolve_scene(scene, seed: int = 0):
    """A Scene from a name in DEFAULT_SCENES, a scene kind (built with ``seed``) or a Scene."""
    from superlidar.sim import scenes

    if not isinstance(scene, str):
        return scene
    if scene in scenes.DEFAULT_SCENES:
        return scenes.make_scene(scene)
    if scene in scenes.SCENE_KINDS:
        return scenes.make_scene(scene, seed=seed)
    raise InputError(f"unknown scene '{scene}'; known scenes: {', '.join(scenes.DEFAULT_SCENES)}; "
                     f"or a kind: {', '.join(scenes.SCENE_KINDS)}")


def scene_lanes(scene) -> list[np.ndarray]:
    """The scene's lane polylines as (M, 3) float64 arrays (empty list if it has none)."""
    lanes = getattr(scene, "lanes", None) or []
    out = []
    for lane in lanes:
        pts = getattr(lane, "points", lane)
        pts = np.asarray(pts, dtype=np.float64)
        if pts.ndim == 2 and pts.shape[1] == 2:
            pts = np.c_[pts, np.zeros(len(pts))]
        if pts.ndim == 2 and len(pts) >= 2:
            out.append(pts[:, :3])
    return out


def clear_agents(scene, sensor_xy, t0: float, t1: float, margin: float = 1.0):
    """A copy of ``scene`` without the agents that would pass through the sensor in [t0, t1].

    Scene agents follow fixed paths and never stop for a robot in their way: a car in the lane
    the sensor stands or drives in would drive through it (and fill the view with its inside).
    ``sensor_xy``: a callable times -> (N, 2) sensor positions (or one fixed (2,) position).
    An agent goes when it comes within its own radius + ``margin`` of the sensor.
    """
    import copy

    agents = list(getattr(scene, "agents", None) or [])
    if not agents:
        return scene
    t = np.arange(t0, t1 + 0.05, 0.05)
    xy = sensor_xy(t) if callable(sensor_xy) else np.broadcast_to(np.asarray(sensor_xy)[:2],
                                                                     (len(t), 2))
    kept = []
    for a in agents:
        ax, ay, _, _ = a.planar(t)
        if np.min(np.hypot(ax - xy[:, 0], ay - xy[:, 1])) > getattr(a, "radius", 2.5) + margin:
            kept.append(a)
    if len(kept) == len(agents):
        return scene
    out = copy.copy(scene)
    out.agents = kept
    return out


def drive_for(scene, duration: float, start: float = 0.0, kind: str = "robot", seed: int = 0,
              **drive_kwargs):
    """A drive through ``scene`` that lasts at least ``start + duration`` seconds.

    When the scene's path is too short the drive goes round again (closed paths) or back and
    forth (open ones).
    """
    from superlidar.sim.drives import make_drive

    wp = np.asarray(scene.drive_path, dtype=np.float64).reshape(-1, 2)
    closed = len(wp) > 2 and np.linalg.norm(wp[0] - wp[-1]) < 0.5
    path, backwards = wp, True
    for _ in range(50):
        drive = make_drive(scene, kind=kind, seed=seed, waypoints=path, **drive_kwargs)
        if drive.duration >= start + duration:
            return drive
        if closed:
            path = np.concatenate([path, wp[1:]])
        else:  # back and forth
            path = np.concatenate([path, (wp[::-1] if backwards else wp)[1:]])
            backwards = not backwards
    raise InputError(f"scene path too short for a {start + duration:.0f} s drive")


def _sweeps(sim, drive, start: float, n: int, t_offset: float, progress: bool, keep: list | None,
            desc: str):
    """Generator of sweeps, shifted to absolute time; the pose of each point at its own time."""
    from superlidar.scan import Scan

    it = range(n)
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=desc, unit="sweep")
    for i in it:
        t0 = start + i * SWEEP
        s = sim.sweep(drive.pose_at, t0, duration=SWEEP)
        extra = {k: v for k, v in s.extra.items()}
        out = Scan(s.xyz, s.intensity, s.time + t_offset, s.stamp + t_offset, s.dropped, extra)
        if keep is not None:
            keep.append(out)
        yield out


def simulate_bag(scene, seed: int = 0, duration: float = 20.0, out="sim_drive",
                 condition: str = "night", speed: float | None = None, kind: str = "robot",
                 storage: str = "mcap", ros: int = 2, *, msg: str = "custom",
                 n_stops: int | None = None, stop_seconds: float | None = None,
                 mount_height: float | None = None, mount_pitch_deg: float | None = None,
                 start: float = 0.0, drive=None, pattern=None, imu_units: str = "g",
                 progress: bool = True, keep_scans: bool = False, clear_path: bool = True,
                 **drive_kwargs) -> SimResult:
    """Simulate ``duration`` s of a drive through ``scene`` into a ROS bag at ``out``.

    ``scene``: a DEFAULT_SCENES name, a scene kind (built with ``seed``) or a Scene object.
    ``seed`` seeds the drive (path jitter, roughness), the sensor noise and the IMU. The drive
    starts at drive time ``start`` (a ready ``drive`` may be given instead of the drive options).
    ``imu_units="g"`` writes linear acceleration in units of g as the real ``livox_ros_driver2``
    does; ``"si"`` writes m/s^2. Writes ``out`` (ROS2 folder, or ROS1 ``.bag`` with ``ros=1``),
    ``<out>.gt.tum`` and, when the scene has lanes, ``<out>.lanes.json``; each file atomically,
    the bag last. ``clear_path``: leave out the agents that would drive through the sensor
    (:func:`clear_agents`).
    """
    from superlidar.io import write_scans
    from superlidar.io.atomic import write_json
    from superlidar.odometry import write_tum
    from superlidar.sim.drives import GRAVITY
    from superlidar.sim.lidar import LidarSimulator

    if condition not in ("day", "night"):
        raise InputError(f"condition must be 'day' or 'night', not '{condition}'")
    if not duration or duration < SWEEP or not np.isfinite(duration):
        raise InputError(f"duration must be at least {SWEEP} s, got {duration}")
    if ros not in (1, 2):
        raise InputError(f"ros must be 1 or 2, not {ros}")
    if storage not in ("mcap", "sqlite3"):
        raise InputError(f"storage must be 'mcap' or 'sqlite3', not '{storage}'")
    if imu_units not in ("g", "si"):
        raise InputError(f"imu_units must be 'g' or 'si', not '{imu_units}'")
    if speed is not None and not speed > 0:
        raise InputError(f"speed must be positive, got {speed}")
    out = Path(out)
    if ros == 1 and out.suffix != ".bag":
        raise InputError(f"a ROS1 bag must be named *.bag: {out}")
    if ros == 2 and out.suffix == ".bag":
        raise InputError(f"a ROS2 bag is a folder; do not name it *.bag: {out}")
    scene_name = scene if isinstance(scene, str) else getattr(scene, "name", "scene")
    scene = resolve_scene(scene, seed)
    if drive is None:
        drive = drive_for(scene, duration, start, kind=kind, seed=seed, speed=speed,
                          n_stops=n_stops, stop_seconds=stop_seconds, mount_height=mount_height,
                          mount_pitch_deg=mount_pitch_deg, **drive_kwargs)
    elif drive.duration < start + duration - 1e-9:
        raise InputError(f"the drive lasts {drive.duration:.1f} s, shorter than "
                         f"{start + duration:.1f} s")
    n = int(np.floor(duration / SWEEP + 1e-9))
    if clear_path:
        scene = clear_agents(scene, lambda t: drive.pose_at(t)[:, :2, 3], start, start + duration)
    sim = LidarSimulator(scene, pattern=pattern, condition=condition, seed=seed)
    stamps_drive = start + SWEEP * np.arange(n)
    stamps = stamps_drive + EPOCH
    poses = drive.pose_at(stamps_drive)
    gt_path = Path(str(out) + ".gt.tum")
    lanes_path = Path(str(out) + ".lanes.json")
    lanes = scene_lanes(scene)
    write_tum(gt_path, stamps, poses)
    if lanes:
        from superlidar.sim.scenes import SCENE_KINDS, scene_truth

        styles = list(getattr(scene, "lane_styles", None) or [])
        doc = {"frame": "world", "scene": getattr(scene, "name", scene_name),
               "styles": styles if len(styles) == len(lanes) else [],
               "lanes": [np.round(l, 4).tolist() for l in lanes]}
        if getattr(scene, "kind", None) in SCENE_KINDS:
            doc.update(truth=scene_truth(scene), condition=condition, t_offset=EPOCH)
        write_json(lanes_path, doc, indent=None)
    elif lanes_path.exists():
        lanes_path.unlink()
    imu = drive.imu(rate=200.0, seed=seed, t_offset=EPOCH, t0=start, t1=start + n * SWEEP)
    if imu_units == "g":
        for s in imu:
            s.linear_acceleration = s.linear_acceleration / GRAVITY
    keep: list | None = [] if keep_scans else None
    counter = {"points": 0}

    def counted(it):
        for s in it:
            counter["points"] += len(s)
            yield s

    try:
        write_scans(out, counted(_sweeps(sim, drive, start, n, EPOCH, progress, keep,
                                         f"simulate {getattr(scene, 'name', scene_name)}")),
                    msg=msg, ros=ros, storage=storage, imu=imu)
    except BaseException:
        gt_path.unlink(missing_ok=True)
        if lanes:
            lanes_path.unlink(missing_ok=True)
        raise
    return SimResult(out, gt_path, lanes_path if lanes else None,
                     getattr(scene, "name", scene_name), n, counter["points"], stamps, poses,
                     drive, EPOCH, keep or [])
