"""Keyframes of a drive: odometry, selection every d metres or theta degrees, fused panoramas.

For each sweep KISS-ICP gives ``world_T_sensor`` (:mod:`superlidar.odometry`). A keyframe is taken
when the sensor has moved ``distance`` metres or turned ``angle_deg`` since the last one (and at
least ``sweeps`` sweeps have been seen). Its panorama is the **odometry-fused** last ``sweeps``
sweeps (paper Eq. 4, :func:`superlidar.accumulate.fuse_with_poses`) projected with
:class:`~superlidar.projection.PanoramicProjection`, over the sensor's vertical field of view
(``fov_down_deg``..``fov_up_deg``: the MID-360's by default),
then densified (``densifier``):

* ``"model"``: the shipped densifier (``densifier.Densifier.load()``), its compensated L3 intensity
  and its D2 depth;
* ``"ip_basic"``: the classical IP-basic fill (``densifier.baselines.ip_basic``);
* ``"pncnn"``: the learned pNCNN baseline (``weights/densifier_pncnn_pano.pt``, or ``weights``)
  through the same loader as the model (its L2 intensity and its depth);
* ``"none"``: the raw sparse fused panorama (the comparison the issue asks for);
* ``"auto"``: ``model`` when the shipped weights load, else ``ip_basic`` (weights the user names
  must load: no fallback for those); which one ran is recorded
  in :attr:`KeyframeSet.densifier` and printed by the CLI.

A keyframe that the odometry finds tilted more than ``level_deg`` from the session's first sweep
(a handheld sensor) is projected **levelled** (:func:`level_rotation`: its roll and pitch removed,
its yaw kept), so that two passes of a place give panoramas that differ by a shift of columns, as
they do for an upright sensor; its features' bearings and points are then turned back into the
sensor frame (the verification's pose stays ``candidate_T_query`` of the sensor frames) and the
rotation is kept (``Features.level``) for the verification's yaw gate.

Each keyframe keeps what the detectors need (ORB features, ISC/IRIS/SC descriptors of the fused
cloud) and a small uint8 copy of its panorama for Rerun, not the full float images, so a long
drive stays within memory.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from pathlib import Path

from superlidar.projection import PanoramicProjection
from superlidar.config import knob


LEVEL_DEG = 5.0
"""Tilt (deg) above which a keyframe is projected levelled: see :func:`level_rotation`."""


def level_rotation(world_T_sensor: np.ndarray) -> tuple[np.ndarray, float]:
    """(``L`` (3,3), tilt in degrees): ``L`` turns sensor-frame vectors into the levelled frame of
    a pose, the frame with the pose's yaw (the heading of its x axis, or of its y axis where x
    points nearly straight up) and the world's z; the tilt is the angle between the two z axes."""
    R = np.asarray(world_T_sensor, np.float64)[:3, :3]
    tilt = float(np.degrees(np.arccos(np.clip(R[2, 2], -1.0, 1.0))))
    a = R[:2, 0] if np.hypot(*R[:2, 0]) > 0.1 else np.array([R[1, 1], -R[0, 1]])
    yaw = float(np.arctan2(a[1], a[0]))
    c, s = np.cos(yaw), np.sin(yaw)
    Rz = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return Rz.T @ R, tilt


@dataclass
class KeyframeConfig:
    distance: float = knob(1.0, "a keyframe every d metres")
    angle_deg: float = knob(20.0, "... or every theta degrees of rotation")
    sweeps: int = knob(5, "sweeps fused per keyframe (paper: 5)", low=1)
    densifier: str = knob("auto", "panorama densification: auto (the shipped model, else "
                                  "ip_basic, noted) | model | ip_basic | pncnn | none")
    weights: str | None = knob(None, "densifier checkpoint (null: shipped)")
    thumbnail_stride: int = 2     # down-sampling of the panorama kept for Rerun
    cloud_stride: int = 1         # point subsampling for the ISC/IRIS/SC descriptors
    icp_voxel: float = 0.2        # voxel of the cloud kept for the geometric check's ICP (0: none)
    fov_up_deg: float = knob(52.0, "top of the keyframe panorama's vertical field of view (deg; "
                                   "the MID-360's 52; a 64-beam Ouster OS0: 45)", low=-90.0, high=90.0)
    fov_down_deg: float = knob(-7.0, "bottom of it (deg; the MID-360's -7; an OS0: -45)",
                               low=-90.0, high=90.0)
    level_deg: float = knob(LEVEL_DEG, "project a keyframe levelled (its odometry roll and pitch "
                                       "removed) when it tilts more than this (deg); negative: never")

    def projection(self) -> PanoramicProjection:
        """The keyframe panorama: 1380 x 240 over this vertical field of view (InputError if it
        is not one)."""
        from superlidar.errors import InputError

        try:
            return PanoramicProjection(fov_up_deg=float(self.fov_up_deg),
                                       fov_down_deg=float(self.fov_down_deg))
        except (TypeError, ValueError) as exc:
            raise InputError(f"keyframes.fov_down_deg / fov_up_deg: {exc}") from None


@dataclass
class Keyframe:
    index: int
    session: int
    sweep: int                    # index of the newest fused sweep in its bag
    stamp: float                  # the fused cloud's instant (mid newest sweep: accumulate.fused_stamp)
    odom_pose: np.ndarray         # 4x4 world_T_sensor at ``stamp`` (the session's odometry frame)
    features: object = None       # apps.loop_closure.orb.Features
    descriptors: dict = field(default_factory=dict)   # method name -> descriptor
    thumbnail: np.ndarray | None = None               # uint8 panorama for display
    cloud: np.ndarray | None = None                   # voxel-downsampled fused cloud (for ICP)
    timings: dict = field(default_factory=dict)        # ms: fuse, densify, orb, describe_<m>


@dataclass
class KeyframeSet:
    keyframes: list
    densifier: str                # what actually ran, e.g. "model (weights/densifier_pano.pt)"
    odometry: list                # per session: all sweep poses (list of 4x4)
    sweep_stamps: list            # per session: (N,) times of those poses (odometry.pose_stamps)
    methods: tuple = ()           # the detectors whose data the keyframes hold

    def poses(self) -> np.ndarray:
        return np.array([k.odom_pose for k in self.keyframes])

    def stamps(self) -> np.ndarray:
        return np.array([k.stamp for k in self.keyframes])

    def sessions(self) -> np.ndarray:
        return np.array([k.session for k in self.keyframes])


def select_keyframes(poses, distance: float = 1.0, angle_deg: float = 20.0, first: int = 0) -> list[int]:
    """Indices of the poses where the sensor moved ``distance`` m or turned ``angle_deg`` since the
    previous keyframe (the first keyframe is ``first``)."""
    poses = np.asarray(poses, dtype=np.float64)
    if len(poses) <= first:
        return []
    out = [first]
    last = poses[first]
    cos_lim = np.cos(np.radians(angle_deg))
    for i in range(first + 1, len(poses)):
        rel = np.linalg.inv(last) @ poses[i]
        moved = np.linalg.norm(rel[:3, 3]) >= distance
        turned = (np.trace(rel[:3, :3]) - 1) / 2 <= cos_lim
        if moved or turned:
            out.append(i)
            last = poses[i]
    return out


DENSIFIERS = ("auto", "model", "ip_basic", "pncnn", "none")


def densifier_weights(kind: str, weights: str | None = None):
    """The weights file a learned densifier choice loads (None for ip_basic and none): the
    named ``weights``, else the shipped ones (``pncnn``: ``weights/densifier_pncnn_pano.pt``)."""
    from densifier.infer import SHIPPED, WEIGHTS_DIR

    if kind not in ("auto", "model", "pncnn"):
        return None
    if weights:
        return Path(weights)
    return WEIGHTS_DIR / "densifier_pncnn_pano.pt" if kind == "pncnn" else SHIPPED["pano"]


def make_densify(kind: str = "auto", weights: str | None = None):
    """``(fn(intensity, depth) -> (intensity, depth), description)`` for a densifier choice."""
    from superlidar.errors import InputError, one_line

    if kind not in DENSIFIERS:
        raise InputError(f"unknown densifier '{kind}'; choose {', '.join(DENSIFIERS)}")
    if kind == "none":
        return (lambda i, d: (i, d)), "none (raw sparse fused panorama)"
    if kind in ("auto", "model", "pncnn"):
        try:
            from densifier import Densifier

            path = densifier_weights(kind, weights) if kind == "pncnn" else weights
            model = Densifier.load(path, mode="pano")           # loop closure: panoramas

            def fn(i, d):
                out = model.densify(i, d)
                return out.intensity, out.depth

            if kind == "pncnn":
                return fn, f"pncnn ({weights or Path(path).name})"
            return fn, f"model ({weights or 'shipped weights'})"
        except Exception as exc:  # missing module, missing or bad weights
            if kind != "auto" or weights is not None:   # weights the user named must load
                if isinstance(exc, InputError):
                    raise
                raise InputError(f"the densifier model cannot be loaded: {exc}") from None
            reason = f"densifier model unavailable: {type(exc).__name__}: {one_line(exc)}"
    else:
        reason = ""
    from densifier.baselines import ip_basic

    note = "ip_basic" + (f" (FALLBACK: {reason})" if reason else "")
    return (lambda i, d: ip_basic(i, d, wrap=True)), note


def build_keyframes(sessions_scans, config: KeyframeConfig | None = None, methods=("ours",),
                    orb=None, baselines: dict | None = None, odometry_poses=None,
                    progress: bool = True, projection: PanoramicProjection | None = None) -> KeyframeSet:
    """Keyframes of one or several sessions (``sessions_scans``: list of lists of Scans).

    ``methods``: which detectors' data to compute ("ours" -> ORB features; names in ``baselines``
    -> ``baselines[name].describe(xyz, intensity)`` of the fused cloud). ``odometry_poses``: per
    session precomputed sweep poses (else KISS-ICP runs here).
    """
    from superlidar.accumulate import fuse_with_poses, fused_pose, fused_stamp
    from superlidar.errors import InputError
    from superlidar.odometry import pose_stamps, run_odometry

    from .orb import OrbExtractor, to_uint8

    cfg = config or KeyframeConfig()
    proj = projection or cfg.projection()
    densify, what = make_densify(cfg.densifier, cfg.weights) if "ours" in methods else (None, "n/a")
    orb = orb or (OrbExtractor(projection=proj) if "ours" in methods else None)
    baselines = baselines or {}
    kfs, odo_all, stamps_all = [], [], []
    for si, scans in enumerate(sessions_scans):
        scans = _usable(scans)
        if len(scans) < cfg.sweeps:
            raise InputError(f"session {si}: {len(scans)} usable sweeps, need at least {cfg.sweeps}")
        poses = (odometry_poses[si] if odometry_poses is not None
                 else run_odometry(scans, progress=progress))
        odo_all.append(poses)
        stamps_all.append(pose_stamps(scans))     # KISS-ICP's poses hold at their sweeps' ends
        sel = select_keyframes(poses, cfg.distance, cfg.angle_deg, first=cfg.sweeps - 1)
        it = sel
        if progress:
            from tqdm import tqdm

            it = tqdm(sel, desc=f"keyframes (session {si})", unit="kf")
        for i in it:
            t0 = time.perf_counter()
            window = slice(i - cfg.sweeps + 1, i + 1)
            fused = fuse_with_poses(scans[window], poses[window])
            # the keyframe's time and pose are those of its fused cloud (mid newest sweep), so
            # its loops, its odometry and the ground truth all refer to one instant
            kf = Keyframe(len(kfs), si, i, fused_stamp(scans[i]),
                          fused_pose(scans[window], poses[window]))
            t1 = time.perf_counter()
            kf.timings["fuse"] = 1e3 * (t1 - t0)
            if "ours" in methods:
                L, tilt = level_rotation(kf.odom_pose)
                level = cfg.level_deg >= 0 and tilt > cfg.level_deg
                p = proj.project(fused.xyz @ L.T if level else fused.xyz, fused.intensity)
                inten, depth = densify(p.intensity, p.depth)
                t2 = time.perf_counter()
                kf.features = orb.extract(inten, depth)
                if level:                # back to the sensor frame; the rotation kept
                    f = kf.features
                    f.bearings, f.points, f.level = f.bearings @ L, f.points @ L, L
                t3 = time.perf_counter()
                kf.timings["densify"] = 1e3 * (t2 - t1)
                kf.timings["orb"] = 1e3 * (t3 - t2)
                st = max(1, cfg.thumbnail_stride)
                kf.thumbnail = to_uint8(inten, clahe=False)[::st, ::st].copy()
            if cfg.icp_voxel > 0:        # the geometric check registers every method's loops
                from .icp import voxel_downsample

                kf.cloud = voxel_downsample(fused.xyz, cfg.icp_voxel).astype(np.float32)
            _describe(kf, fused, cfg, {n: m for n, m in baselines.items() if n in methods})
            kfs.append(kf)
    return KeyframeSet(kfs, what, odo_all, stamps_all, tuple(sorted(methods)))


def _usable(scans) -> list:
    """The sweeps keyframes are made of: cleaned, the empty ones dropped (a keyframe's ``sweep``
    indexes this list)."""
    return [s for s in (s.cleaned() for s in scans) if len(s)]


def _describe(kf, fused, cfg: KeyframeConfig, baselines: dict) -> None:
    """Each of ``baselines``' descriptors of the keyframe's fused cloud, timed."""
    xyz = fused.xyz[::cfg.cloud_stride]
    ints = fused.intensity[::cfg.cloud_stride]
    for name, m in baselines.items():
        t0 = time.perf_counter()
        kf.descriptors[name] = m.describe(xyz, ints)
        kf.timings[f"describe_{name}"] = 1e3 * (time.perf_counter() - t0)


def add_descriptors(kfset: KeyframeSet, sessions_scans, baselines: dict,
                    config: KeyframeConfig | None = None, progress: bool = True) -> KeyframeSet:
    """Add ``baselines``' descriptors to keyframes made without them, from the same sweeps
    (``sessions_scans``, as given to :func:`build_keyframes`) fused with the kept odometry: no
    odometry, densification or ORB again. Returns ``kfset`` with its ``methods`` extended."""
    from superlidar.accumulate import fuse_with_poses

    cfg = config or KeyframeConfig()
    cleaned = [_usable(scans) for scans in sessions_scans]
    it = kfset.keyframes
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="descriptors", unit="kf")
    for kf in it:
        scans, poses = cleaned[kf.session], kfset.odometry[kf.session]
        window = slice(kf.sweep - cfg.sweeps + 1, kf.sweep + 1)
        _describe(kf, fuse_with_poses(scans[window], poses[window]), cfg, baselines)
    kfset.methods = tuple(sorted(set(kfset.methods) | set(baselines)))
    return kfset
