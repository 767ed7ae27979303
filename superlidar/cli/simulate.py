"""`superlidar simulate`: a MID-360 drive through a procedural scene into a real ROS bag."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np

from superlidar.cli.checks import add_derived_outputs, add_output, nonneg_int
from superlidar.config import save
from superlidar.sim.config import SimulateConfig

CONFIGS = {"simulate": SimulateConfig}


def add_simulate_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scene", required=True,
                   help="a default scene name (see the error for the list) or a scene kind")
    p.add_argument("--seed", type=nonneg_int, default=0, help="drive, sensor-noise and IMU seed")
    add_output(p, "--out", kind=lambda a: "file" if a.ros1 else "dir", required=True,
               help="bag to write (ROS2 folder; *.bag with --ros1)")
    add_derived_outputs(p, lambda a: {f"--out's {what}": (f"{a.out}.{ext}", "file") for what, ext in
                                      (("ground truth", "gt.tum"), ("lanes", "lanes.json"),
                                       ("config", "config.yaml"))})
    cond = p.add_mutually_exclusive_group()
    cond.add_argument("--night", dest="condition", action="store_const", const="night",
                      help="no solar background")
    cond.add_argument("--day", dest="condition", action="store_const", const="day",
                      help="solar background noise points and a slightly shorter range")
    p.set_defaults(condition="night")
    p.add_argument("--kind", choices=["robot", "car"], default="robot",
                   help="ground robot (0.7 m/s, sensor 0.45 m up) or a car following a street "
                        "lane (6 m/s, sensor 1.7 m up pitched 15 deg forward)")
    p.add_argument("--storage", choices=["mcap", "sqlite3"], default="mcap", help="ROS2 storage")
    p.add_argument("--ros1", action="store_true", help="write a ROS1 .bag (livox_ros_driver)")
    p.add_argument("--pointcloud2", action="store_true",
                   help="sensor_msgs/PointCloud2 instead of Livox CustomMsg")
    p.add_argument("--imu-si", action="store_true",
                   help="IMU acceleration in m/s^2 (default: in g, as livox_ros_driver2 does)")
    add_output(p, "--rrd", kind="native", default=None, help="write a Rerun recording of the drive")


def run_simulate(args) -> int:
    """Simulate a MID-360 drive through a procedural scene into a real ROS bag.

    The bag holds Livox ``CustomMsg`` sweeps on ``/livox/lidar`` (10 Hz; ``livox_ros_driver2`` for
    ROS2, ``livox_ros_driver`` for ROS1) and the built-in IMU on ``/livox/imu``
    (``sensor_msgs/Imu``, 200 Hz, noise and random-walk bias). Beside the bag: ``<bag>.gt.tum``, the
    true sensor pose (world_T_sensor) at every sweep's header stamp, ``<bag>.config.yaml``, the
    drive's config, and for street scenes ``<bag>.lanes.json``, the lane polylines in 3D world
    coordinates.
    """
    from superlidar.sim.simulate import simulate_bag

    cfg = args.config
    res = simulate_bag(args.scene, seed=args.seed, duration=cfg.duration, out=args.out,
                       condition=args.condition, speed=cfg.speed, kind=args.kind,
                       storage=args.storage, ros=1 if args.ros1 else 2,
                       msg="pointcloud2" if args.pointcloud2 else "custom",
                       n_stops=cfg.stops, stop_seconds=cfg.stop_seconds,
                       mount_height=cfg.mount_height, mount_pitch_deg=cfg.mount_pitch,
                       imu_units="si" if args.imu_si else "g", keep_scans=bool(args.rrd),
                       overwrite=args.overwrite)
    save(cfg, f"{res.bag}.config.yaml")   # the drive's record of its config, beside the bag
    if args.rrd:
        from superlidar import viz

        with viz.recording(args.rrd, "superlidar-simulate", name="simulate") as rec:
            viz.log_trajectory(rec, "world/gt", res.poses, static=True)
            if res.lanes_json is not None:
                lanes = json.loads(Path(res.lanes_json).read_text())["lanes"]
                viz.log_lines3d(rec, "world/lanes", [np.asarray(l) for l in lanes], static=True)
            for i, s in enumerate(res.scans[::10]):
                viz.set_frame(rec, i * 10, s.stamp)
                T = res.poses[i * 10]
                viz.log_pose(rec, "world/sensor", T)
                viz.log_points(rec, "world/sweep", s.xyz @ T[:3, :3].T + T[:3, 3], s.intensity)
            eye = viz.eye_over(np.asarray(res.poses)[:, :3, 3])
            viz.send_layout(rec, viz.blueprint(viz.world_view(
                None, "world: true path (orange), lanes, every 10th sweep", eye)))
    print(f"wrote {res.bag} ({res.n_sweeps} sweeps, {res.n_points} points, "
          f"{res.n_sweeps * 20} IMU samples), ground truth {res.gt_tum}"
          + (f", lanes {res.lanes_json}" if res.lanes_json else ""))
    return 0
