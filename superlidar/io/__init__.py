"""Bags and point files in and out (ROS1/ROS2 via rosbags; PCD, KITTI .bin, Livox CSV, LAS/LAZ).

``read_scans``/``read_imu``/``write_scans`` live in :mod:`superlidar.io.bags`,
``read_point_file`` in :mod:`superlidar.io.pointfiles`, atomic writes in
:mod:`superlidar.io.atomic`.
"""

from superlidar.io.bags import (ImuSample, bag_summary, imu_topics, point_cloud_topic, read_imu,
                                read_scans, write_scans)

__all__ = ["ImuSample", "bag_summary", "imu_topics", "point_cloud_topic", "read_imu", "read_scans",
           "write_scans", "read_point_file"]


def __getattr__(name):
    if name == "read_point_file":
        from superlidar.io.pointfiles import read_point_file
        return read_point_file
    raise AttributeError(f"module 'superlidar.io' has no attribute {name!r}")
