"""Message definitions and type stores for the bags we read and write.

The Livox driver messages are registered from their ``.msg`` text, because a bag may not carry
their definitions (ROS2 sqlite3 bags recorded by Humble carry none at all). ROS1 uses the package
``livox_ros_driver``, ROS2 ``livox_ros_driver2``; the fields are the same.
"""

from __future__ import annotations

import functools

from rosbags.typesys import Stores, get_types_from_msg, get_typestore

CUSTOM_POINT_MSG = """\
# Livox costom pointcloud format.
uint32 offset_time      # offset time relative to the base time
float32 x               # X axis, unit:m
float32 y               # Y axis, unit:m
float32 z               # Z axis, unit:m
uint8 reflectivity      # reflectivity, 0~255
uint8 tag               # livox tag
uint8 line              # laser number in lidar
"""

CUSTOM_MSG = """\
# Livox publish pointcloud msg format.
std_msgs/Header header  # ROS standard message header
uint64 timebase         # The time of first point
uint32 point_num        # Total number of pointclouds
uint8  lidar_id         # Lidar device id number
uint8[3]  rsvd          # Reserved use
CustomPoint[] points    # Pointcloud data
"""

LIVOX_PACKAGES = {1: "livox_ros_driver", 2: "livox_ros_driver2"}
POINTCLOUD2 = "sensor_msgs/msg/PointCloud2"
IMU = "sensor_msgs/msg/Imu"
CUSTOM_TYPES = tuple(f"{pkg}/msg/CustomMsg" for pkg in LIVOX_PACKAGES.values())
POINT_CLOUD_TYPES = (POINTCLOUD2, *CUSTOM_TYPES)


def custom_msgtype(ros: int) -> str:
    """The Livox CustomMsg type name for ROS version ``ros`` (1 or 2)."""
    return f"{LIVOX_PACKAGES[ros]}/msg/CustomMsg"


def livox_types(package: str) -> dict:
    """rosbags field definitions of ``<package>/msg/CustomPoint`` and ``CustomMsg``."""
    types = dict(get_types_from_msg(CUSTOM_POINT_MSG, f"{package}/msg/CustomPoint"))
    types.update(get_types_from_msg(CUSTOM_MSG, f"{package}/msg/CustomMsg"))
    return types


@functools.lru_cache(maxsize=None)
def typestore(ros: int = 2):
    """ROS1 Noetic or ROS2 Humble type store with both Livox packages registered."""
    if ros not in (1, 2):
        raise ValueError(f"ros must be 1 or 2, not {ros!r}")
    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    for package in LIVOX_PACKAGES.values():
        store.register(livox_types(package))
    return store
