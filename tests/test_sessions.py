"""Several sessions of one place in one pose graph (`apps.loop_closure.sessions`, `superlidar
loops A B`): the second session starts somewhere else, its odometry at identity, and must land
in the first session's frame. Expected poses come from the simulated drives' own poses: the
second session's truth in the first's odometry frame is ``first_pose_0^-1 world_T_sensor``."""

from __future__ import annotations

import json

import numpy as np
import pytest

from apps.loop_closure.sessions import SessionsConfig, map_ate, read_ply, solve_sessions
from apps.loop_closure.synthetic import BoxRoom, loop_drive, pose


def _arc(phase0: float, n: int, r: float = 6.0, step: float = 0.17) -> np.ndarray:
    """Keyframe poses along a circle, heading along it, from angle ``phase0``."""
    return np.array([pose(r * np.cos(phase0 + k * step), r * np.sin(phase0 + k * step), 0.0,
                          np.degrees(phase0 + k * step) + 90.0) for k in range(n)])


def _odometry(gt: np.ndarray, rng, sigma: float = 0.003) -> np.ndarray:
    """The truth's steps with a little noise each, chained from identity (as KISS-ICP starts)."""
    out = [np.eye(4)]
    for a, b in zip(gt[:-1], gt[1:]):
        step = np.linalg.inv(a) @ b @ pose(*rng.normal(0, sigma, 3), np.degrees(rng.normal(0, sigma / 3)))
        out.append(out[-1] @ step)
    return np.array(out)


@pytest.fixture(scope="module")
def two_arcs():
    rng = np.random.default_rng(0)
    g0, g1 = _arc(0.0, 40), _arc(1.2, 36)           # session 1 starts 6.8 m and 69 deg away
    gt = np.concatenate([g0, g1])
    odo = np.concatenate([_odometry(g0, rng), _odometry(g1, rng)])
    ses = np.r_[np.zeros(40, int), np.ones(36, int)]
    loops = []
    for q in range(40, 76, 3):                      # every third night keyframe: its nearest day one
        d = np.linalg.norm(gt[:40, :3, 3] - gt[q, :3, 3], axis=1)
        c = int(np.argmin(d))
        if d[c] < 1.0:
            loops.append((c, q, np.linalg.inv(gt[c]) @ gt[q] @ pose(*rng.normal(0, 0.02, 3)), None))
    truth = np.linalg.inv(g0[0]) @ gt                # both in session 0's odometry frame
    return ses, odo, gt, loops, truth


def test_the_second_session_is_placed_by_its_loops_with_no_prior_of_its_own(two_arcs):
    ses, odo, gt, loops, truth = two_arcs
    assert len(loops) >= 8
    start = np.linalg.inv(truth[0]) @ truth[40]
    assert np.linalg.norm(start[:3, 3]) > 5 and np.degrees(np.arccos((np.trace(start[:3, :3]) - 1) / 2)) > 60
    g = solve_sessions(ses, odo, loops)
    assert g.joined == {0: True, 1: True} and g.dropped == [] and g.placed_by == {1: 0}
    err = np.linalg.norm(g.poses[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert err.max() < 0.1                              # odometry noise only (a few cm)
    ate = map_ate(g.poses, gt, ses, g.joined)
    assert ate[1][1] == "the first session's alignment" and ate[1][0] < 0.1
    # the map's ATE of session 1 uses session 0's alignment: a night moved by 1 m shows as 1 m
    moved = g.poses.copy()
    moved[ses == 1, 0, 3] += 1.0
    assert map_ate(moved, gt, ses, g.joined)[1][0] == pytest.approx(1.0, abs=0.1)
    assert map_ate(moved, gt, ses, g.joined)[0][0] == pytest.approx(ate[0][0])


def test_a_wrong_first_loop_between_sessions_neither_places_nor_bends_the_night(two_arcs):
    ses, odo, gt, loops, truth = two_arcs
    c, q, T, _ = loops[0]
    bad = [(c, q, T @ pose(3.0, 0.0, 0.0, 30.0), None)] + loops[1:]      # 3 m and 30 deg off
    g = solve_sessions(ses, odo, bad)
    assert g.placed_by[1] != 0 and g.dropped == [0]      # outvoted, then dropped by the second stage
    err = np.linalg.norm(g.poses[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert err.max() < 0.1
    # placed by that loop and solved once (no vote, no second stage), the night starts 3 m off:
    # the robust kernel alone leaves it bent
    first = solve_sessions(ses, odo, bad[:1] + [bad[k] for k in (3,)], config=SessionsConfig(outlier_chi2=0))
    err_first = np.linalg.norm(first.poses[40:, :3, 3] - truth[40:, :3, 3], axis=1)
    assert err_first.max() > 0.5


def test_sessions_no_loop_joins_stay_in_their_own_frames(two_arcs):
    ses, odo, gt, _, _ = two_arcs
    g = solve_sessions(ses, odo, [])
    assert g.joined == {0: True, 1: False} and g.map_T_session.keys() == {0}
    assert np.allclose(g.poses, odo, atol=1e-6)          # each chain as its odometry, own frame
    ate = map_ate(g.poses, gt, ses, g.joined)
    assert ate[1][1] == "own alignment (not joined)" and ate[1][0] < 0.1


def test_a_drive_can_start_part_way_along_its_closed_path():
    from superlidar.sim.loop_drive import start_at

    square = np.array([[0, 0], [4, 0], [4, 4], [0, 4], [0, 0]], float)
    assert np.allclose(start_at(square, 0.375), [[4, 2], [4, 4], [0, 4], [0, 0], [4, 0], [4, 2]])
    assert np.allclose(start_at(square, 0.0), square)


# -- the command on two simulated sessions -------------------------------------------------------------
ROOM = dict(lo=(-6.0, -4.5, -0.45), hi=(6.0, 4.5, 2.6), seed=9)
POINTS = 6000                     # rays per sweep
SMALL = ["--set", "keyframes.densifier=ip_basic", "--set", "keyframes.distance=2.0",
         "--set", "detect.verify_k=4", "--set", "detect.check.icp_points=1500"]


@pytest.fixture(scope="module")
def two_sessions(tmp_path_factory):
    """A day lap of a textured room and a night lap of it that starts a quarter lap on (over 4 m
    and 60 deg from the day's start), both simulated rays with their ground truth."""
    import cv2

    cv2.setNumThreads(1)
    from superlidar.io import write_scans
    from superlidar.odometry import write_tum

    d = tmp_path_factory.mktemp("sessions")
    room = BoxRoom(**ROOM)
    stamps, poses = loop_drive(4.0, 2.5, speed=3.0, laps=2)
    n = int(np.sum(stamps < stamps[-1] / 2))             # sweeps in one lap
    drives = {"day": (stamps[:n] + 1000.0, poses[:n]),
              "night": (stamps[:n] + 5000.0, poses[n // 4:n // 4 + n])}
    for k, (name, (st, P)) in enumerate(drives.items()):
        scans = [room.sweep(T, s, POINTS, seed=10_000 * k + i) for i, (s, T) in enumerate(zip(st, P))]
        write_scans(d / name, scans)
        write_tum(d / f"{name}.gt.tum", st, P)
    return d, drives


def test_loops_two_bags_recovers_the_second_session_offset(two_sessions):
    from superlidar.cli import main
    from superlidar.odometry import interpolate_poses, read_tum
    from superlidar.viz import describe, logged_path

    d, drives = two_sessions
    (st0, P0), (st1, P1) = drives["day"], drives["night"]
    offset = np.linalg.inv(P0[0]) @ P1[0]
    assert np.linalg.norm(offset[:3, 3]) > 4.0 and abs(np.degrees(np.arctan2(offset[1, 0], offset[0, 0]))) > 60
    out, rrd = d / "out", d / "sessions.rrd"
    assert main(["loops", str(d / "day"), str(d / "night"), "--out", str(out), "--rrd", str(rrd),
                 *SMALL]) == 0
    s = json.loads((out / "summary.json").read_text())["sessions"]
    assert s["joined"] == [True, True] and s["loops_between_sessions"] >= 3
    # the night in the day's frame, against the truth worked out from the simulator's poses
    stamps, est = read_tum(out / "session1_optimized.tum")
    truth = np.linalg.inv(P0[0]) @ interpolate_poses(st1, P1, stamps)
    err = np.linalg.norm(est[:, :3, 3] - truth[:, :3, 3], axis=1)
    assert np.sqrt(np.mean(err ** 2)) < 0.15 and err.max() < 0.3, err
    assert s["ate"]["1"]["optimized"] < 0.15 and s["ate"]["1"]["alignment"] == "the first session's alignment"
    st_odo, odo1 = read_tum(out / "session1_odometry.tum")  # the night's own frame: its first sweep
    own = np.linalg.inv(P1[0]) @ interpolate_poses(st1, P1, st_odo)
    assert np.abs(odo1[:, :3, 3] - own[:, :3, 3]).max() < 0.15
    st_day, est_day = read_tum(out / "session0_optimized.tum")
    err0 = est_day[:, :3, 3] - (np.linalg.inv(P0[0]) @ interpolate_poses(st0, P0, st_day))[:, :3, 3]
    assert np.sqrt(np.mean(np.sum(err0 ** 2, 1))) < 0.15
    # the merged map: both sessions, every point on the room's walls once carried into the world
    v = read_ply(out / "map.ply")
    assert set(np.unique(v["session"])) == {0, 1} and len(v) == s["map"]["points"]
    xyz = np.stack([v["x"], v["y"], v["z"]], 1).astype(np.float64) @ P0[0][:3, :3].T + P0[0][:3, 3]
    lo, hi = np.array(ROOM["lo"]), np.array(ROOM["hi"])
    wall = np.minimum(np.abs(xyz - lo), np.abs(xyz - hi)).min(1)
    assert np.percentile(wall, 95) < 0.15 and (v["session"] == 1).sum() > 1000
    # the loop list: between-session loops' relative poses are the truth's
    rows = [ln.split(",") for ln in (out / "loops_sessions.csv").read_text().splitlines()]
    head, rows = rows[0], rows[1:]
    col = {h: i for i, h in enumerate(head)}
    between = [r for r in rows if r[col["between_sessions"]] == "1"]
    assert len(between) == s["loops_between_sessions"]
    for r in between:
        q, c = int(r[col["query_keyframe"]]), int(r[col["match_keyframe"]])
        assert r[col["query_session"]] == "1" and r[col["match_session"]] == "0"
        assert int(r[col["inliers"]]) >= 10
        tq, tc = float(r[col["query_stamp"]]), float(r[col["match_stamp"]])
        Tq, Tc = interpolate_poses(st1, P1, [tq])[0], interpolate_poses(st0, P0, [tc])[0]
        t = np.array([float(r[col[k]]) for k in ("tx", "ty", "tz")])
        assert np.linalg.norm(t - (np.linalg.inv(Tc) @ Tq)[:3, 3]) < 0.3, r
        assert q >= 0 and c >= 0
    # the recording: before (own frames) and after (one frame), loop edges, the chosen loop
    rec = describe(rrd)
    W = "/loops/world/sessions"
    for e in (f"{W}/before/session0", f"{W}/before/session1", f"{W}/after/session0",
              f"{W}/after/session1", f"{W}/after/loops/between", f"{W}/after/map", f"{W}/after/chosen",
              "/loops/sessions/chosen/image", "/loops/sessions/chosen/inliers", "/loops/sessions/summary"):
        assert rec["static"][e], e
    before = logged_path(rrd, f"{W}/before/session1")
    after = logged_path(rrd, f"{W}/after/session1")
    assert np.linalg.norm(before[0] - own[0, :3, 3]) < 0.15 and np.linalg.norm(after[0] - truth[0, :3, 3]) < 0.3
    tabs = rec["layout"]
    assert tabs["kind"] == "tabs" and [c["name"] for c in tabs["children"]] == ["sessions", "loops"]
    assert tabs["active"] == tabs["children"][0]["key"]             # it opens on the sessions
    names = {v[1] for v in rec["views"]}
    assert {"before: each session's odometry in its own frame",
            "chosen loop: query panorama above, match below, PnP inliers"} <= names


def test_loops_two_bags_with_no_loop_between_them_say_so(two_sessions, capsys, tmp_path):
    """Two sessions of different rooms: nothing joins them; each is written in its own frame."""
    from superlidar.cli import main
    from superlidar.io import write_scans
    from superlidar.odometry import read_tum

    d, drives = two_sessions
    st, P = drives["day"]
    other = BoxRoom(lo=(-6.0, -4.5, -0.45), hi=(6.0, 4.5, 2.6), seed=31)
    k = len(st) // 3
    write_scans(tmp_path / "other", [other.sweep(T, s + 9000.0, POINTS, seed=i)
                                     for i, (s, T) in enumerate(zip(st[:k], P[:k]))])
    out = tmp_path / "out"
    assert main(["loops", str(d / "day"), str(tmp_path / "other"), "--out", str(out),
                 *SMALL, "--set", "detect.cross_session_only=true"]) == 0
    text = capsys.readouterr().out
    assert "NO loop joins it to session 0" in text
    s = json.loads((out / "summary.json").read_text())["sessions"]
    assert s["joined"] == [True, False] and s["loops_between_sessions"] == 0
    _, odo = read_tum(out / "session1_odometry.tum")
    _, opt = read_tum(out / "session1_optimized.tum")
    assert np.allclose(opt[:, :3, 3], odo[:, :3, 3], atol=1e-3)        # its own frame, unmoved
