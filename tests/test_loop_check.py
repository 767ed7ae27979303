"""The geometric check's PnP/ICP agreement gate: between sessions always, within a session only
with ``pnp_icp_same_session`` (by default the odometry test is the second opinion there)."""

import numpy as np

from apps.loop_closure.check import CheckConfig, check_candidate, path_length
from apps.loop_closure.keyframes import Keyframe, KeyframeSet


def _room(rng, n=6000):
    """Points on the walls, floor and two pillars of a 12 x 8 x 3 m room (ICP-friendly)."""
    u = rng.random((n, 3))
    faces = rng.integers(0, 6, n)
    p = np.empty((n, 3))
    p[:, 0] = u[:, 0] * 12 - 6
    p[:, 1] = u[:, 1] * 8 - 4
    p[:, 2] = u[:, 2] * 3 - 1
    p[faces == 0, 0] = -6
    p[faces == 1, 0] = 6
    p[faces == 2, 1] = -4
    p[faces == 3, 1] = 4
    p[faces == 4, 2] = -1
    pil = faces == 5                        # two pillars break the corridor symmetry
    a = u[pil, 0] * 2 * np.pi
    c = np.where((u[pil, 1] < 0.5)[:, None], [[2.0, 1.0]], [[-3.0, -1.5]])
    p[pil, 0] = c[:, 0] + 0.4 * np.cos(a)
    p[pil, 1] = c[:, 1] + 0.4 * np.sin(a)
    return p


def _pose(yaw_deg, t):
    c, s = np.cos(np.radians(yaw_deg)), np.sin(np.radians(yaw_deg))
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    T[:3, 3] = t
    return T


def _pair(session_q):
    rng = np.random.default_rng(0)
    world = _room(rng)
    odo_c, odo_q = _pose(0, [0, 0, 0]), _pose(8, [1.0, 0.5, 0])    # cand_T_query = odo_c^-1 odo_q
    cloud = lambda T: ((world - T[:3, 3]) @ T[:3, :3]).astype(np.float32)   # world -> sensor
    kc = Keyframe(0, 0, 0, 0.0, odo_c, cloud=cloud(odo_c))
    kq = Keyframe(1, session_q, 50, 60.0, odo_q, cloud=cloud(odo_q))
    ks = KeyframeSet([kc, kq], "test", [[odo_c, odo_q]], [np.array([0.0, 60.0])])
    return ks, np.linalg.inv(odo_c) @ odo_q


def test_a_poor_pnp_pose_that_icp_corrects_passes_where_odometry_vouches():
    ks, T_true = _pair(session_q=0)
    lengths = path_length(ks.poses())
    T0 = T_true @ _pose(4, [1.3, -0.4, 0])         # PnP 1.36 m / 4 deg off: ICP still finds it
    T, why = check_candidate(ks, 1, 0, T0, CheckConfig(pnp_icp_same_session=True), lengths, pnp=True)
    assert T is None and "PnP and ICP disagree" in why
    T, why = check_candidate(ks, 1, 0, T0, CheckConfig(), lengths, pnp=True)     # the default
    assert T is not None, why
    assert np.linalg.norm(T[:3, 3] - T_true[:3, 3]) < 0.05


def test_gate_always_holds_between_sessions():
    ks, T_true = _pair(session_q=1)
    T0 = T_true @ _pose(4, [1.3, -0.4, 0])
    T, why = check_candidate(ks, 1, 0, T0, CheckConfig(), path_length(ks.poses()), pnp=True)
    assert T is None and "PnP and ICP disagree" in why


def test_the_odometry_bound_skips_only_candidates_the_check_would_reject():
    """``odometry_allows`` is the triangle inequality of test 2: every loop that passes
    ``odometry_consistent`` and ``max_translation`` is allowed, and the bound is tight (a place
    just beyond it fails, one just inside passes)."""
    from scipy.spatial.transform import Rotation

    from apps.loop_closure.check import odometry_allows, odometry_consistent

    cfg = CheckConfig()
    rng = np.random.default_rng(5)
    n_pass = 0
    for _ in range(300):
        L = float(rng.uniform(0, 80))
        lim = cfg.drift_t0 + cfg.drift_rate * L
        O = np.eye(4)
        O[:3, :3] = Rotation.from_rotvec(rng.normal(0, 1.0, 3)).as_matrix()
        d = rng.normal(size=3)
        O[:3, 3] = d / np.linalg.norm(d) * rng.uniform(0, cfg.max_translation + lim)
        E = np.eye(4)
        E[:3, :3] = Rotation.from_rotvec(np.radians(rng.uniform(0, 4)) * rng.normal(size=3) / 1.8).as_matrix()
        E[:3, 3] = rng.normal(size=3) / np.sqrt(3) * rng.uniform(0, lim)
        T = O @ E                                # a loop pose that the odometry says is possible
        odo_c = _pose(rng.uniform(-180, 180), rng.normal(0, 10, 3))
        odo_q = odo_c @ O
        passes = (odometry_consistent(odo_c, odo_q, T, L, cfg)[0]
                  and np.linalg.norm(T[:3, 3]) <= cfg.max_translation)
        if passes:
            n_pass += 1
            assert odometry_allows(odo_c, odo_q, L, cfg)
    assert n_pass >= 30, n_pass                  # enough loops near the bound were drawn
    # tight: along x, 3 m + 1 m + 5 % of 20 m = 5 m
    odo_c = _pose(30.0, [2.0, -1.0, 0.0])
    assert odometry_allows(odo_c, odo_c @ _pose(0.0, [4.99, 0.0, 0.0]), 20.0, cfg)
    assert not odometry_allows(odo_c, odo_c @ _pose(0.0, [5.01, 0.0, 0.0]), 20.0, cfg)


def test_a_chain_of_continuations_gives_its_first_loop_no_support_between_sessions():
    """Between sessions a loop needs another loop that implies the same alignment. Continuations
    are predicted from their chain, so they agree with it by construction: a wrong first loop
    and its continuations must not vouch for each other, while a right chain keeps its loops."""
    from apps.loop_closure.detect import DetectConfig, Detection, finish_cross_session

    W = _pose(30.0, [5.0, -2.0, 0.0])             # session 1's odometry frame in session 0's
    world = [_pose(0.0, [float(i), 0.0, 0.0]) for i in range(20)]
    kfs = [Keyframe(i, 0, i, float(i), world[i]) for i in range(20)]
    kfs += [Keyframe(20 + i, 1, i, 100.0 + i, np.linalg.inv(W) @ world[i]) for i in range(20)]
    ks = KeyframeSet(kfs, "test", [[k.odom_pose for k in kfs[:20]], [k.odom_pose for k in kfs[20:]]],
                     [np.arange(20.0), 100.0 + np.arange(20.0)])
    lengths = np.r_[path_length(ks.poses()[:20]), path_length(ks.poses()[20:])]

    def loop(q, c, seed=None, wrong=0.0):
        T = np.linalg.inv(kfs[c].odom_pose) @ W @ kfs[q].odom_pose     # the true relative pose
        T = T @ _pose(0.0, [0.0, wrong, 0.0])
        return Detection(q, c, 50.0, True, T, seed=seed)

    dets = [loop(22, 2), loop(23, 3, seed=22), loop(24, 4, seed=22),    # a right chain
            loop(26, 6),                                                # right, found by retrieval
            loop(31, 11, wrong=2.5), loop(32, 12, seed=31, wrong=2.5),  # a wrong chain (2.5 m off)
            loop(33, 13, seed=31, wrong=2.5)]
    finish_cross_session(ks, dets, DetectConfig(), lengths)
    assert [d.accepted for d in dets] == [True, True, True, True, False, False, False]
    assert "first loop of its chain" in dets[5].info
    # without the seeds the wrong chain's three loops would support one another
    again = [Detection(d.query, d.match, d.score, True, d.cand_T_query) for d in dets]
    finish_cross_session(ks, again, DetectConfig(), lengths)
    assert all(d.accepted for d in again)
