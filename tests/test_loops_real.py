"""Loop closure on real data: the BALM revisit (a 64-beam Ouster OS0, handheld) verified by ours with
its pose within 0.3 m and 3 deg of BALM's poses, the two other pairs rejected
(``evaluation.loops_real``; EVALUATION.md, loop closure on real data). Levelling a tilted keyframe
(``keyframes.level_rotation``) against a rotation worked out by hand."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from apps.loop_closure.keyframes import level_rotation

SHARED_DATA = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def _rot(axis: str, deg: float) -> np.ndarray:
    a = np.radians(deg)
    c, s = np.cos(a), np.sin(a)
    i, j = {"x": (1, 2), "y": (2, 0), "z": (0, 1)}[axis]
    R = np.eye(3)
    R[i, i], R[i, j], R[j, i], R[j, j] = c, -s, s, c
    return R


def test_level_rotation_removes_roll_and_pitch_keeps_yaw():
    T = np.eye(4)
    T[:3, :3] = _rot("z", 30.0) @ _rot("x", 20.0)      # heading 30 deg, rolled 20 deg
    L, tilt = level_rotation(T)
    assert tilt == pytest.approx(20.0, abs=1e-9)
    assert np.allclose(L, _rot("x", 20.0), atol=1e-12)  # the levelled frame is Rz(30 deg)
    T[:3, :3] = _rot("z", -120.0) @ _rot("y", 89.0)     # x axis nearly vertical: heading of y
    L, tilt = level_rotation(T)
    assert tilt == pytest.approx(89.0, abs=1e-9)
    assert np.allclose(T[:3, :3] @ L.T @ [0, 0, 1.0], [0, 0, 1.0], atol=1e-12)
    assert np.allclose(L, _rot("y", 89.0), atol=1e-9)


@pytest.fixture(scope="module")
def balm_rows():
    if not (SHARED_DATA / "balm_ouster_os0_realworld").is_dir():
        pytest.skip(f"the real BALM scans are not at {SHARED_DATA} (../shared/data/real)")
    import cv2

    from evaluation.loops_real import run

    cv2.setNumThreads(1)
    return {(r["query"], r["candidate"]): r for r in run(SHARED_DATA, g3reg=False)}


def test_balm_revisit_is_verified_with_balms_relative_pose(balm_rows):
    r = balm_rows[("174-176", "113-115")]
    assert (r["gt_distance_m"], r["gt_rotation_deg"]) == pytest.approx((2.42, 104.7), abs=0.05)
    assert r["verified"] and r["registered"] and r["loop"], r["reason"]
    assert r["icp_error_m"] <= 0.3 and r["icp_error_deg"] <= 3.0
    assert r["pnp_error_m"] <= 1.0 and r["pnp_error_deg"] <= 5.0   # the check's PnP/ICP agreement


def test_balm_other_places_are_rejected(balm_rows):
    for pair in (("174-176", "0-2"), ("113-115", "0-2")):
        r = balm_rows[pair]
        assert r["gt_distance_m"] > 7.0                           # not revisits (3 m radius)
        assert not r["loop"], r


def test_a_tilted_keyframe_is_levelled_and_its_pose_stays_in_the_sensor_frame():
    """A textured room seen upright and then rolled 20 deg (a handheld sensor), 0.6 m and 50 deg
    of yaw away: the levelled keyframe's features are back in the sensor frame (their bearings
    point where the rays went), and the verification recovers the constructed relative pose."""
    import cv2

    from apps.loop_closure.keyframes import KeyframeConfig, build_keyframes
    from apps.loop_closure.synthetic import BoxRoom, pose
    from apps.loop_closure.verify import verify

    cv2.setNumThreads(1)
    room = BoxRoom(lo=(-6.0, -4.5, -0.45), hi=(6.0, 4.5, 2.6), seed=9)
    poses = [pose(0.0, 0.0, 0.0, 0.0), pose(0.5, 0.3, 0.1, 50.0, roll_deg=20.0)]
    scans = [room.sweep(T, float(i), 60000, seed=i) for i, T in enumerate(poses)]
    kcfg = KeyframeConfig(sweeps=1, densifier="ip_basic", distance=0.1)
    ks = build_keyframes([scans], kcfg, odometry_poses=[np.asarray(poses)], progress=False)
    upright, tilted = ks.keyframes
    assert upright.features.level is None                      # under level_deg: as before
    L, tilt = level_rotation(poses[1])
    assert tilt == pytest.approx(20.0) and np.allclose(tilted.features.level, L)
    # every keypoint's bearing, carried into the world by the true pose, meets the room there
    f = tilted.features
    ray = f.bearings @ poses[1][:3, :3].T
    t, _ = room.cast(poses[1][:3, 3], ray)
    assert np.median(np.abs(t - np.linalg.norm(f.points, axis=1))) < 0.05
    v = verify(tilted.features, upright.features)
    assert v.ok, v.reason
    E = np.linalg.inv(np.linalg.inv(poses[0]) @ poses[1]) @ v.candidate_T_query
    assert np.linalg.norm(E[:3, 3]) < 0.1
    assert np.degrees(np.arccos(np.clip((np.trace(E[:3, :3]) - 1) / 2, -1, 1))) < 1.0
