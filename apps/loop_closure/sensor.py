"""ISC, LiDAR-Iris and Scan Context configured for this sensor and mount, as their authors
configured them for theirs.

The three papers (and their code) set their height band and radius for KITTI's Velodyne
HDL-64E, mounted :data:`KITTI_MOUNT_HEIGHT` above the road and reaching :data:`KITTI_MAX_RANGE`.
Their config classes keep those values as defaults. :func:`baseline_configs` re-expresses them
for a sensor ``mount_height`` above the ground (the sensor frame's ground is at
``-mount_height``) that reaches ``max_range``, with two rules and nothing else:

* **heights** keep the same height above the ground: a sensor-frame height ``z`` on KITTI is
  ``z + KITTI_MOUNT_HEIGHT - mount_height`` here (:func:`kitti_height`); an offset added to
  ``z`` (Scan Context's ``lidar_height``, Iris's ``z_offset``) moves the other way;
* **radii** keep the same share of the sensor's reach: ``r * max_range / KITTI_MAX_RANGE``
  (:func:`kitti_radius`); cell counts (rings, sectors, rows) stay the authors'.

``bench loops`` drives the simulated MID-360 on the robot mount
(``superlidar.sim.drives.ROBOT.mount_height``, 0.45 m) with the reach of
:func:`sensor_max_range` (70 m at 80 % reflectivity, the datasheet's and the simulator's).
"""

from __future__ import annotations

from dataclasses import replace

KITTI_MOUNT_HEIGHT = 1.73   # m: the HDL-64E above the road (Geiger et al., IJRR 2013)
KITTI_MAX_RANGE = 120.0     # m: the HDL-64E's datasheet range (cars, foliage)


def sensor_max_range(reflectivity: float = 0.8, noise=None) -> float:
    """The simulated sensor's reach for a target of ``reflectivity``: the simulator's
    ``R_max = range_at_10pct (rho / 0.1) ^ range_exponent`` (:mod:`superlidar.sim.lidar`), 70 m at
    the datasheet's 80 %."""
    from superlidar.sim.lidar import SensorNoise

    n = noise or SensorNoise()
    return float(n.range_at_10pct * (reflectivity * 10.0) ** n.range_exponent)


def kitti_height(z: float, mount_height: float) -> float:
    """The sensor-frame height here of KITTI's sensor-frame height ``z`` (same height above the
    ground)."""
    return z + KITTI_MOUNT_HEIGHT - mount_height


def kitti_radius(r: float, max_range: float) -> float:
    """The radius here of KITTI's radius ``r`` (same share of the sensor's reach)."""
    return r * max_range / KITTI_MAX_RANGE


def baseline_configs(mount_height: float, max_range: float) -> dict:
    """``{"isc": ISCConfig, "iris": IrisConfig, "sc": SCConfig}`` for a sensor ``mount_height``
    metres above the ground reaching ``max_range`` metres (the module's two rules applied to
    each config's KITTI defaults)."""
    from .iris import IrisConfig
    from .isc import ISCConfig
    from .scan_context import SCConfig

    isc, iris, sc = ISCConfig(), IrisConfig(), SCConfig()
    return {
        "isc": replace(isc, z_min=kitti_height(isc.z_min, mount_height),
                       z_max=kitti_height(isc.z_max, mount_height),
                       max_dist=kitti_radius(isc.max_dist, max_range)),
        "iris": replace(iris, z_offset=-kitti_height(-iris.z_offset, mount_height),
                        ring=kitti_radius(iris.ring, max_range)),
        "sc": replace(sc, lidar_height=-kitti_height(-sc.lidar_height, mount_height),
                      max_radius=kitti_radius(sc.max_radius, max_range)),
    }
