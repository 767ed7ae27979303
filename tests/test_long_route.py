"""Long drives with drift to fix: the long world's lap (fresh per world seed), a route of laps in
both directions, the ramp's height change and the mount's vibration."""

import numpy as np
import pytest

from superlidar.errors import InputError
from superlidar.sim.drives import make_drive
from superlidar.sim.long_world import make_long_world
from superlidar.sim.loop_drive import LongRouteConfig, long_drive, long_route


@pytest.fixture(scope="module")
def world():
    return make_long_world(1, seed=1001)


def _headings(T):
    return np.arctan2(T[:, 1, 0], T[:, 0, 0])


def _passes(T, point, radius=2.0):
    """(times index, heading) of each separate pass of the positions T within ``radius`` of ``point``."""
    near = np.linalg.norm(T[:, :2, 3] - point, axis=1) < radius
    starts = np.flatnonzero(near & ~np.r_[False, near[:-1]])
    return [(i, _headings(T[i:i + 1])[0]) for i in starts]


def test_a_world_seed_draws_a_new_lap_and_the_same_seed_the_same(world):
    a, b, again = world, make_long_world(2, 1001), make_long_world(1, 1001)
    assert np.allclose(a.drive_path, again.drive_path)
    assert np.array_equal(np.asarray(a.mesh.vertices), np.asarray(again.mesh.vertices))
    assert not np.allclose(np.ptp(np.asarray(a.drive_path), 0), np.ptp(np.asarray(b.drive_path), 0))
    lap = np.asarray(a.drive_path)
    assert np.allclose(lap[0], lap[-1])                       # a closed lap from the hub


def test_a_ten_minute_route_revisits_in_both_directions(world):
    lap = np.asarray(world.drive_path)
    corridor = np.array([0.5 * lap[1, 0], 0.0])               # the corridor's middle (first leg)
    for speed, laps in ((0.73, 2), (1.52, 4)):
        drive = long_drive(world, 1, speed, 600.0)
        assert drive.duration >= 600.0
        T = drive.pose_at(np.arange(0.0, 600.0, 0.1))
        passes = _passes(T, corridor)
        assert len(passes) >= laps
        # east (0 rad) and west (pi) alternate, each on its own side of the centre line
        east = [abs(np.angle(np.exp(1j * h))) < 0.3 for _, h in passes]
        assert east[0] and any(not e for e in east) and sum(east) >= laps // 2
        for (i, _), e in zip(passes, east):
            y = T[i + 5, 1, 3]                                # a little further on, off the corner
            assert (y < -0.3) if e else (y > 0.3)             # keep right: 0.6 m off the centre


def test_the_route_turns_round_at_the_hub_and_refuses_an_open_lap():
    square = np.array([[0, 0], [20, 0], [20, 20], [0, 20], [0, 0]], float)
    wp = long_route(square, 200.0, offset=0.5, turn_radius=2.0)
    lap_len = 80.0
    assert np.linalg.norm(np.diff(wp, axis=0), axis=1).sum() >= 200.0 - 1e-6
    # three passes (forward, back, forward) and two balloons of 2 m around a centre 3 m from the hub
    assert len(wp) == 3 * 5 + 2 * 21
    with pytest.raises(InputError):
        long_route(square[:-1], 200.0)
    assert lap_len < 200.0


def test_the_ramp_lifts_the_drive_onto_the_mesh(world):
    drive = long_drive(world, 1, 0.73, 600.0)
    T = drive.pose_at(np.arange(0.0, 400.0, 0.1))
    top = int(np.argmax(T[:, 2, 3]))
    assert T[top, 2, 3] - 0.45 > 0.7                          # at least 0.8 m up, less the sway
    # the ramp's surface under the highest pose, by a ray cast down onto the mesh
    o = np.array([[T[top, 0, 3], T[top, 1, 3], 20.0]])
    loc, _, _ = world.mesh.ray.intersects_location(o, np.array([[0.0, 0.0, -1.0]]), multiple_hits=False)
    assert T[top, 2, 3] - loc[0, 2] == pytest.approx(0.45, abs=0.06)
    # climbing, the nose points up: pitch (about y, REP-103, positive nose down) below -4 deg
    ground = world.ground_height(T[:, 0, 3], T[:, 1, 3])
    climb = np.flatnonzero(np.diff(ground) > 0.06 * 0.073)      # on the slope (>= 6 %) going up
    assert len(climb) > 50
    pitch = np.degrees(np.arcsin(-T[climb, 2, 0]))              # R = Rz Ry(pitch) Rx: R20 = -sin
    assert np.median(pitch) < -4.0


def test_vibration_adds_jitter_of_the_stated_rms_at_high_frequency(world):
    wp = np.asarray(world.drive_path)
    kw = dict(speed=1.0, seed=3, waypoints=wp, n_stops=0, roughness=0.0)
    still = make_drive(world, "robot", **kw)
    shaky = make_drive(world, "robot", vibration_m=0.003, vibration_deg=0.3, **kw)
    t = np.arange(10.0, 40.0, 0.002)                            # the corridor, mostly
    cruise = t[np.isclose(still.speed_at(t), 1.0)]
    A, B = still.pose_at(cruise), shaky.pose_at(cruise)
    d = np.einsum("nji,nj->ni", A[:, :3, :3], B[:, :3, 3] - A[:, :3, 3])     # in the sensor frame
    assert np.sqrt(np.mean(d ** 2, 0)) == pytest.approx([0.003] * 3, rel=0.15)
    R = np.einsum("nji,njk->nik", A[:, :3, :3], B[:, :3, :3])
    ang = np.degrees(np.arccos(np.clip((np.trace(R, axis1=1, axis2=2) - 1) / 2, -1, 1)))
    assert np.sqrt(np.mean(ang ** 2)) == pytest.approx(0.3 * np.sqrt(3), rel=0.15)
    # the jitter lies in the 8-30 Hz band: below 5 Hz there is almost none of it
    n = 8192
    spec = np.abs(np.fft.rfft(d[:n, 2])) ** 2
    f = np.fft.rfftfreq(n, 0.002)
    assert spec[f < 5].sum() < 0.05 * spec.sum()
    assert np.allclose(still.pose_at(0.0), shaky.pose_at(0.0))   # standing still: no jitter
    with pytest.raises(InputError):
        make_drive(world, "robot", vibration_m=-1.0, **kw)
    assert LongRouteConfig().vibration_deg > 0
