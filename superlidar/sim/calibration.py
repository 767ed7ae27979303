"""Simulated calibration sessions: a wall of one material at controlled distances and angles."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from superlidar.intensity import IntensityModel


@dataclass
class WallStation:
    """One station of a calibration session: the wall at ``distance`` (m, along the sensor's x
    axis, to the wall's centre) and rotated by ``angle_deg`` about the vertical axis."""
    distance: float
    angle_deg: float


def calibration_stations(distances=(1, 1.5, 2, 3, 4, 5, 6, 8, 10, 13, 16, 20, 25, 30, 35, 40),
                         angles_deg=(0, 15, 30, 45, 60, 75)) -> list[WallStation]:
    """The default session: a wall at 1..40 m and 0..75 deg."""
    return [WallStation(float(r), float(a)) for r in distances for a in angles_deg]


def wall_pose(station: WallStation, t: float = 0.0) -> np.ndarray:
    """world_T_sensor for a station: the sensor at the origin facing +x... expressed by moving the
    sensor instead of the wall (the wall is fixed at x = 0 facing -x in :func:`wall_scene`)."""
    a = np.deg2rad(station.angle_deg)
    # the sensor looks at the wall centre (0, 0, 1.5) from `distance`, along a direction at angle a
    # to the wall normal (-x); it keeps its own x axis pointing at the wall centre.
    pos = np.array([-station.distance * np.cos(a), station.distance * np.sin(a), 1.5])
    fwd = -pos.copy()
    fwd[2] = 0.0
    fwd /= np.linalg.norm(fwd)
    left = np.array([-fwd[1], fwd[0], 0.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = fwd, left, (0, 0, 1), pos
    return T


def simulate_calibration_session(rho: float = 0.2, stations: list[WallStation] | None = None,
                                 sweeps_per_station: int = 3, seed: int = 0,
                                 condition: str = "night", params: IntensityModel | None = None,
                                 dt_station: float = 1.0):
    """Scans of the simulator looking at a planar wall of reflectance ``rho`` at each station.

    Returns ``(scans, stations_per_scan)``: every scan is a normal sensor-frame :class:`Scan` whose
    ``extra`` also holds ``station_distance`` and ``station_angle_deg`` (for the record; the fit
    does not need them because it measures range and incidence from the points).
    """
    from superlidar.sim.lidar import LidarSimulator
    from superlidar.sim.scenes import wall_scene

    stations = stations or calibration_stations()
    scene = wall_scene(rho=rho)
    sim = LidarSimulator(scene, condition=condition, seed=seed, intensity_model=params)
    scans = []
    t = 0.0
    for st in stations:
        T = wall_pose(st)
        for _ in range(sweeps_per_station):
            s = sim.sweep(T, t)
            s.extra["station_distance"] = st.distance
            s.extra["station_angle_deg"] = st.angle_deg
            scans.append(s)
            t += 0.1
        t += dt_station
    return scans
