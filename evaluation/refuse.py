"""The builder's moving sequences recorded again from their bags and fused as superlidar fuses.

The dataset stores each moving sample's input fused once, by whole sweeps moved by KISS-ICP's
poses (``superlidar dataset build``). :func:`refused_input` records the sequence's bag again (the
builder's drive and sweeps, bit for bit: :meth:`superlidar.sim.dataset.MotionSeq.record`) and
fuses it by another rule, such as the point-by-point IMU fusion ``superlidar densify`` uses on a
bag with an IMU; ``evaluation/motion_cost.py`` and ``superlidar bench motion --set fusion=imu`` score
those inputs.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from superlidar.errors import InputError

INPUT_SWEEPS = 5


def refused_input(cfg, task, fusion: str, voxel: float | None, work: Path,
                  steady: int = 0, vertical: int = 0) -> tuple[dict, tuple]:
    """The moving input of a motion task recorded again from its bag and fused by ``fusion``
    (``sweeps``: :func:`~superlidar.accumulate.fuse_with_poses`; ``imu``:
    :func:`~superlidar.accumulate.fuse_deskewed`, with KISS-ICP's positions over the last
    ``steady`` sweeps refit by :func:`~superlidar.odometry.steady_positions` where ``steady`` >= 3,
    the height from the accelerometer over the last ``vertical`` (0: off), as
    :func:`superlidar.fusion.fused_frames` fuses), KISS-ICP at ``voxel`` m (None: its
    default): ``({"intensity", "depth"}, (odometry error m, deg))``, the error of the poses fused."""
    from superlidar.accumulate import fuse_deskewed, fuse_with_poses
    from superlidar.odometry import GyroAttitude, pose_stamps, run_odometry, steady_positions
    from superlidar.sim.dataset import (GT_TIME_OFFSET, SWEEP, motion_seq, project_all, projections,
                                        quantise_pose, window_error)

    ms = motion_seq(cfg, task)
    scans, imu = ms.record(cfg.motion_sweeps * SWEEP, work)
    kwargs = {} if voxel is None else {"voxel_size": voxel}
    poses = [quantise_pose(T) for T in run_odometry(scans, **kwargs)]
    k = INPUT_SWEEPS
    if fusion == "imu":
        gyro = GyroAttitude(imu)
        if steady >= 3:
            poses = list(steady_positions(poses, pose_stamps(scans), gyro, steady, vertical))
        fused = fuse_deskewed(scans[-k:], poses[-k:], gyro)
    else:
        fused = fuse_with_poses(scans[-k:], poses[-k:])
    pano, rig = projections(cfg.views_pitch_deg)
    i, d, _ = project_all(fused.xyz, fused.intensity, None, pano, rig, ("pano",))["pano"]
    return {"intensity": i, "depth": d}, window_error(poses, ms.drive, ms.t_gt + GT_TIME_OFFSET, k)


def build_config(data):
    """The :class:`~superlidar.sim.dataset.BuildConfig` an opened simulator dataset was built
    with; InputError if ``data`` is not one."""
    from superlidar.sim.dataset import BuildConfig

    man = data.manifest
    if man.get("source") != "simulator" or "build" not in man:
        raise InputError(f"{data.root}: not a simulator dataset (its manifest has no build settings)")
    return BuildConfig(**{**man["build"], "scenes": man.get("scenes", [])})


def motion_task(sample):
    """The builder's :class:`~superlidar.sim.dataset.Task` of a moving sample (from its id)."""
    from superlidar.sim.dataset import Task

    return Task(sample.scene, "motion", int(sample.id.rsplit("-motion", 1)[1].split("-")[0]))


def moving_sequences(root: Path, split: str, limit: int | None = None):
    """``(cfg, [(sample, task), ...])``: a simulator dataset's build settings and its moving
    panoramas of ``split`` with the builder's task of each. InputError if ``root`` is not a
    simulator dataset."""
    from evaluation.runner import Dataset

    if not Path(root, "manifest.json").is_file():
        raise InputError(f"{root}: no manifest.json (build one with superlidar dataset build)")
    data = Dataset(root)
    cfg = build_config(data)
    return cfg, [(s, motion_task(s)) for s in data.select(split, "motion", "pano", limit)]


class RefusedSample:
    """A stored moving sample whose ``fused_5`` input is replaced by its sequence fused again as
    superlidar fuses a bag with an IMU (:func:`refused_input` with ``imu`` and the default
    histories); everything else, the ground truth included, is the stored file's."""

    def __init__(self, sample, cfg, work: Path):
        from superlidar.odometry import STEADY_HISTORY, VERTICAL_HISTORY

        self._sample = sample
        img, _ = refused_input(cfg, motion_task(sample), "imu", None, work, STEADY_HISTORY,
                               VERTICAL_HISTORY)
        self._fused = {f"fused_{INPUT_SWEEPS}_intensity": img["intensity"].astype(np.float32),
                       f"fused_{INPUT_SWEEPS}_depth": img["depth"].astype(np.float32)}

    def __getattr__(self, name):
        return getattr(self._sample, name)

    def load(self) -> dict:
        return {**self._sample.load(), **self._fused}
