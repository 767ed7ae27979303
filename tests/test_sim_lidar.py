"""The simulator against hand-computed physics, the datasheet and the paper's coverage claim."""

import math

import numpy as np
import pytest

from superlidar.projection import PanoramicProjection
from superlidar.sim.lidar import LidarSimulator
from superlidar.sim.pattern import ScanPattern
from superlidar.sim.scenes import DEFAULT_SCENES, SCENE_KINDS, make_scene, wall_scene


_SCENES = {}


def scene(name):
    """Scenes are deterministic: build each once per test session."""
    if name not in _SCENES:
        _SCENES[name] = make_scene(name)
    return _SCENES[name]


def one_ray(az_deg=0.0, el_deg=0.0, rate=10.0):
    """A pattern that fires a single direction ``rate`` times a second."""
    return ScanPattern(points_per_second=rate, kind="table", name="one",
                       azimuth=np.array([np.deg2rad(az_deg)]), elevation=np.array([np.deg2rad(el_deg)]))


def facing_wall(distance, incidence_deg, height=1.5):
    """world_T_sensor with the sensor's x axis hitting the wall (plane x = 0) at its point
    (0, 0, height) under ``incidence_deg`` from the wall normal."""
    a = math.radians(incidence_deg)
    pos = np.array([-distance * math.cos(a), distance * math.sin(a), height])
    fwd = np.array([math.cos(a), -math.sin(a), 0.0])
    T = np.eye(4)
    T[:3, 0], T[:3, 1], T[:3, 2], T[:3, 3] = fwd, [-fwd[1], fwd[0], 0.0], [0, 0, 1], pos
    return T


def eq6_by_hand(R, alpha_deg, rho, C=15000.0, r_d=0.09e-3, d=0.10, D=25e-3, S_d=30e-3):
    eta = 1.0 - math.exp(-2.0 * r_d ** 2 * (R + d) ** 2 / (D ** 2 * S_d ** 2))
    return C * eta * rho * math.cos(math.radians(alpha_deg)) / R ** 2


@pytest.mark.parametrize("R,alpha,rho", [(5.0, 30.0, 0.3), (2.0, 0.0, 0.2), (12.0, 60.0, 0.8),
                                         (25.0, 10.0, 0.2), (1.0, 45.0, 0.3)])
def test_one_ray_on_a_plane_gives_eq6_intensity(R, alpha, rho):
    sim = LidarSimulator(wall_scene(rho=rho), pattern=one_ray(), noise=False)
    scan = sim.sweep(facing_wall(R, alpha), 0.0, duration=1.0)
    assert len(scan) == 10
    expect = round(eq6_by_hand(R, alpha, rho))
    assert 0 < expect < 150
    np.testing.assert_array_equal(scan.intensity, np.full(10, expect, np.float32))
    np.testing.assert_allclose(scan.range, R, atol=1e-4)
    np.testing.assert_allclose(scan.xyz[:, 1:], 0.0, atol=1e-4)     # straight ahead
    np.testing.assert_allclose(scan.extra["reflectance"], rho, atol=1e-6)


def test_diffuse_saturates_at_150():
    sim = LidarSimulator(wall_scene(rho=0.5), pattern=one_ray(), noise=False)
    s = sim.sweep(facing_wall(2.0, 0.0), 0.0, duration=1.0)
    assert eq6_by_hand(2.0, 0.0, 0.5) > 150
    np.testing.assert_array_equal(s.intensity, 150)


def test_retro_reflector_reads_151_to_255():
    sim = LidarSimulator(wall_scene(rho=3.0), pattern=one_ray(), noise=False)
    s = sim.sweep(facing_wall(8.0, 20.0), 0.0, duration=1.0)
    lin = eq6_by_hand(8.0, 20.0, 3.0)
    expect = round(151 + 104 * min(max(math.log10(lin / 150.0) / 2.0, 0.0), 1.0))
    assert 151 <= expect <= 255
    np.testing.assert_array_equal(s.intensity, expect)
    assert np.all(s.extra["reflectance"] == 1.0)  # ground-truth reflectance is clipped to [0, 1]


@pytest.mark.parametrize("rho,seen,unseen", [(0.1, 38.0, 42.0), (0.8, 68.0, 72.0)])
def test_max_range_depends_on_reflectivity(rho, seen, unseen):
    sim = LidarSimulator(wall_scene(rho=rho, width=400, height=300), pattern=one_ray(), noise=False)
    assert len(sim.sweep(facing_wall(seen, 0.0), 0.0, 1.0)) == 10
    assert len(sim.sweep(facing_wall(unseen, 0.0), 0.0, 1.0)) == 0


def test_min_range():
    sim = LidarSimulator(wall_scene(rho=0.5), pattern=one_ray(), noise=False)
    assert len(sim.sweep(facing_wall(0.2, 0.0), 0.0, 1.0)) == 10
    assert len(sim.sweep(facing_wall(0.08, 0.0), 0.0, 1.0)) == 0


def test_range_noise_is_2cm_at_10m():
    sim = LidarSimulator(wall_scene(rho=0.5), pattern=one_ray(rate=4000), seed=1)
    s = sim.sweep(facing_wall(10.0, 0.0), 0.0, duration=1.0)
    err = s.range - 10.0
    assert abs(err.mean()) < 0.003
    assert 0.017 < err.std() < 0.023
    # angular noise: bearing scatter well under the datasheet's 0.15 deg
    ang = np.degrees(np.arctan2(np.hypot(s.xyz[:, 1], s.xyz[:, 2]), s.xyz[:, 0]))
    assert np.percentile(ang, 50) < 0.15


def test_moving_sensor_distorts_the_sweep():
    """Driving at 10 m/s toward a wall, each point is measured from the pose at its own time."""
    v, t0 = 10.0, 2.0

    def pose_at(t):
        return facing_wall(20.0 - v * (t - t0), 0.0)

    sim = LidarSimulator(wall_scene(rho=0.5, width=200, height=150), noise=False)
    s = sim.sweep(pose_at, t0)
    fwd = (s.xyz[:, 0] > 0) & (np.abs(s.xyz[:, 1]) < 0.3 * s.xyz[:, 0]) & (np.abs(s.xyz[:, 2]) < 0.3 * s.xyz[:, 0])
    assert fwd.sum() > 200
    x = s.xyz[fwd, 0].astype(np.float64)   # the wall distance along the sensor's x axis
    slope = np.polyfit(s.time[fwd] - t0, x, 1)[0]
    assert slope == pytest.approx(-v, rel=0.01)
    np.testing.assert_allclose(x, 20.0 - v * (s.time[fwd] - t0), atol=2e-3)


def test_day_adds_solar_noise_night_does_not():
    room = scene("atrium_a")
    T = np.eye(4)
    T[:3, 3] = [0.0, -2.5, 0.5]
    night = LidarSimulator(room, condition="night", seed=2).sweep(T, 0.0)
    day = LidarSimulator(room, condition="day", seed=2).sweep(T, 0.0)
    assert (night.extra["reflectance"] == 0).sum() == 0
    noise = day.extra["reflectance"] == 0
    assert 0.002 * 20000 < noise.sum() < 0.008 * 20000
    assert day.intensity[noise].max() <= 6
    # noise returns lie anywhere before the surface; real ones on it
    assert np.median(day.range[noise]) < np.median(night.range)


def test_points_per_sweep_in_a_closed_room():
    T = np.eye(4)
    T[:3, 3] = [0.0, -2.5, 0.5]
    s = LidarSimulator(scene("atrium_a"), seed=0).sweep(T, 0.0)
    assert s.extra["n_fired"] == 20000
    assert 18500 < len(s) <= 20000   # a few weak returns drop out
    el = np.degrees(np.arctan2(s.xyz[:, 2], np.hypot(s.xyz[:, 0], s.xyz[:, 1])))
    assert el.min() > -7.5 and el.max() < 52.5


def test_coverage_grows_with_integration_time():
    """Paper Fig. 2: sparse after 1 sweep, nearly complete after 500 (closed room)."""
    room = scene("atrium_a")
    T = np.eye(4)
    T[:3, 3] = [0.0, -2.5, 0.5]
    sim = LidarSimulator(room, seed=0)
    acc = sim.accumulate(T, 500, t0=0.0, dynamic=False)
    proj = PanoramicProjection()
    # pixels that see geometry: cast every pixel centre with trimesh's embree directly
    from trimesh.ray.ray_pyembree import RayMeshIntersector
    dirs = proj.pixel_bearings().reshape(-1, 3)
    sees = RayMeshIntersector(room.mesh).intersects_first(np.tile(T[:3, 3], (len(dirs), 1)), dirs) >= 0
    sees = sees.reshape(proj.shape)
    assert sees.mean() > 0.99
    cov = {}
    for n in (1, 5, 10, 500):
        m = acc.extra["sweep"] < n
        img = proj.project(acc.xyz[m], acc.intensity[m])
        cov[n] = (img.mask & sees).sum() / sees.sum()
    assert cov[1] < cov[5] < cov[10] < cov[500]
    assert cov[1] < 0.08
    assert cov[500] > 0.9


def test_scene_catalogue():
    assert len(SCENE_KINDS) >= 8
    assert len(DEFAULT_SCENES) == 20 and len(set(DEFAULT_SCENES.values())) == 20
    s = scene("street_4lane_curved")
    assert s.kind == "street" and len(s.drive_path) > 5
    styles = set(s.lane_styles)
    assert {"solid", "dashed", "double"} <= styles
    for lane in s.lanes:
        assert lane.shape[1] == 3 and np.allclose(lane[:, 2], 0.0)
    # painted lines are in the ground texture: a hit on a lane line reads paint, beside it asphalt
    gid = s.atlas.id("ground")
    faces = np.flatnonzero(s.face_material == gid)
    on = np.column_stack([s.lanes[0][5:8, :2], np.zeros(3)])
    assert np.all(s.reflectance(np.full(3, faces[0]), on) > 0.4)
    assert s.n_faces < 60_000


def test_street_lane_counts_and_curves():
    straight = scene("street_1lane_straight")
    curved = scene("street_4lane_curved")
    assert {"solid"} <= set(straight.lane_styles)
    def turn(p):
        d = np.diff(p[:, :2], axis=0)
        a = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
        return abs(a[-1] - a[0])
    assert turn(straight.lanes[0]) < 1e-6
    assert turn(curved.lanes[0]) > 0.5


def test_agents_move_and_are_seen():
    s = scene("street_4lane_curved")
    assert s.agents
    a = s.agents[0]
    p0, p1 = a.at(0.0)[:3, 3], a.at(1.0)[:3, 3]
    assert np.linalg.norm(p1 - p0) == pytest.approx(a.speed, rel=0.05)
    sim = LidarSimulator(s, seed=0)
    # stand beside the agent's path and look: dynamic returns appear
    T = np.eye(4)
    t = 5.0
    T[:3, 3] = a.at(t)[:3, 3] + a.at(t)[:3, :3] @ np.array([0.0, 3.0, 0.5])
    scan = sim.sweep(T, t)
    assert scan.extra["dynamic"].sum() > 100


def test_requires_embree():
    sim = LidarSimulator(wall_scene())
    from trimesh.ray.ray_pyembree import RayMeshIntersector
    assert isinstance(sim._static.intersector, RayMeshIntersector)
