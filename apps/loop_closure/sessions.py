"""Several sessions of one place (a day bag and a night bag) in one pose graph and one frame.

Each session is a chain of odometry factors in its own odometry frame (KISS-ICP starts every bag
at identity, wherever the sensor stood). Only the loops between sessions join them:

* **Gauge.** The first session's first keyframe has the graph's one (tight) prior: the map's
  frame is the first session's odometry frame. A later session has no prior at all.
* **Initial values.** A later session's odometry is carried into the map's frame by the
  alignment its loops to the sessions already placed vote for: loop ``c -> q`` (``c`` placed)
  implies ``map_T_session = P_c cand_T_query odo_q^-1``; the loop that most of the others agree
  with (within the geometric check's drift bound, :func:`apps.loop_closure.check
  .cross_session_consistent`'s test) wins, the earliest among equals, so on clean loops it is
  the session's first loop between sessions and one wrong first loop does not start the
  solver in the wrong place.
* **Not joined.** A session no loop joins to the first stays in its own frame, in a graph of its
  own (its first keyframe holding that graph's prior), and is reported as not joined.
* **Robust, staged solve.** Levenberg-Marquardt with the loops under the robust kernel
  (:class:`PoseGraphConfig`: Cauchy); then every loop's chi-square at that solution under its
  Gaussian noise (no kernel): loops above ``outlier_chi2`` (a loop the rest of the graph
  contradicts) are dropped and the whole graph, the placement included, is built and solved
  again without them (at most ``rounds`` times). A wrong loop between sessions is then not
  merely down-weighted (a Cauchy kernel still lets it pull) but gone.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field

import numpy as np

from superlidar.config import knob

from .pose_graph import PoseGraph, PoseGraphConfig, _pose3


@dataclass
class SessionsConfig:
    """How several bags become one map (``superlidar loops A.bag B.bag``)."""

    outlier_chi2: float = knob(22.46, "a loop whose chi-square (6 DoF) at the robust solution "
                                      "exceeds this is dropped and the graph solved again "
                                      "(22.46: the 99.9 % quantile; <= 0: no second stage)")
    rounds: int = knob(3, "solves at most (each after dropping the loops it contradicts)", low=1)
    map_voxel: float = knob(0.2, "voxel (m) of the merged map, per session")
    show_loop: int = knob(-1, "the loop shown in the recording: its 'loop' number in "
                              "loops_sessions.csv (-1: the best-scored loop between sessions)")


@dataclass
class SessionGraph:
    """The solved multi-session graph."""

    poses: np.ndarray             # (K, 4, 4): joined sessions in the map's frame, others in their own
    sessions: np.ndarray          # (K,) session of each keyframe
    joined: dict                  # session -> True when placed in the first session's frame
    map_T_session: dict           # session -> 4x4 initial alignment (joined sessions)
    placed_by: dict               # session -> index into the loops of the loop that placed it
    dropped: list = field(default_factory=list)    # indices of the loops the staged solve dropped
    chi2: list = field(default_factory=list)       # per loop, its chi-square at the last solve


def _lengths(poses: np.ndarray, sessions: np.ndarray) -> np.ndarray:
    from .check import path_length

    out = np.zeros(len(sessions))
    for s in np.unique(sessions):
        m = np.flatnonzero(sessions == s)
        out[m] = path_length(poses[m])
    return out


def _vote(cands, init, odo, lengths, check) -> tuple[int, np.ndarray]:
    """The alignment most loops of ``cands`` [(loop index, c, q, T, placed key, new key)] agree
    on: (loop index, ``map_T_session``)."""
    from .check import rotation_deg

    A = []
    for li, c, q, T, placed, new in cands:
        # the loop says P_c^-1 P_q = T: P_new from P_placed, then the session's alignment
        P_new = init[placed] @ T if placed == c else init[placed] @ np.linalg.inv(T)
        A.append(P_new @ np.linalg.inv(odo[new]))
    best = (-1, 0)
    for i, (li, *_, pi, ni) in enumerate(cands):
        support = 0
        for j, (_, *_, pj, nj) in enumerate(cands):
            if j == i:
                continue
            L = abs(lengths[pi] - lengths[pj]) + abs(lengths[ni] - lengths[nj])
            p = odo[ni][:3, 3]
            et = float(np.linalg.norm(A[i][:3, :3] @ p + A[i][:3, 3] - A[j][:3, :3] @ p - A[j][:3, 3]))
            er = rotation_deg(np.linalg.inv(A[i]) @ A[j])
            if et <= check.drift_t0 + check.drift_rate * L and er <= check.drift_r0 + check.drift_rate_deg * L:
                support += 1
        if support > best[0]:
            best = (support, i)
    i = best[1]
    return cands[i][0], A[i]


def _place(sessions, odo, loops, keep, check):
    """Initial poses of every keyframe and the components: (init, root of each session,
    map_T_session, placed_by)."""
    order = list(dict.fromkeys(int(s) for s in sessions))
    first = {s: int(np.flatnonzero(sessions == s)[0]) for s in order}
    lengths = _lengths(odo, sessions)
    init = np.array(odo, dtype=np.float64)
    root, align, placed_by = {}, {}, {}
    todo = list(order)
    while todo:
        r = todo.pop(0)                    # a new component, in its own frame
        root[r] = r
        align[r] = np.eye(4)
        grown = True
        while grown:
            grown = False
            for s in list(todo):
                cands = []
                for li, (c, q, T, _) in enumerate(loops):
                    if li not in keep:
                        continue
                    sc, sq = int(sessions[c]), int(sessions[q])
                    if sq == s and root.get(sc) == r:
                        cands.append((li, c, q, T, c, q))
                    elif sc == s and root.get(sq) == r:
                        cands.append((li, c, q, T, q, c))
                if not cands:
                    continue
                li, A = _vote(cands, init, odo, lengths, check)
                m = sessions == s
                init[m] = A @ odo[m]
                root[s], align[s], placed_by[s] = r, A, li
                todo.remove(s)
                grown = True
    return init, root, align, placed_by, first


def _loop_chi2(values, loops, graph_config) -> list[float]:
    """Each loop's chi-square at ``values`` under its Gaussian noise (the kernel left out)."""
    import gtsam

    g = PoseGraph(dataclasses.replace(graph_config, robust="none"))
    out = []
    for c, q, T, cov in loops:
        f = gtsam.BetweenFactorPose3(int(c), int(q), _pose3(T), g.loop_noise(cov))
        out.append(2.0 * float(f.error(values)))
    return out


def solve_sessions(sessions, odometry, loops, graph_config: PoseGraphConfig | None = None,
                   config: SessionsConfig | None = None, check=None) -> SessionGraph:
    """The multi-session graph of keyframes with ``sessions`` (K,) and odometry poses
    ``odometry`` (K, 4, 4; each session in its own frame, its keyframes contiguous and in time
    order), joined by ``loops`` [(cand, query, cand_T_query, covariance | None)]; see the module
    docstring. ``check``: the :class:`~apps.loop_closure.check.CheckConfig` whose drift bound
    the placement vote uses."""
    import gtsam

    from .check import CheckConfig

    gcfg = graph_config or PoseGraphConfig()
    cfg = config or SessionsConfig()
    check = check or CheckConfig()
    sessions = np.asarray(sessions)
    odo = np.asarray(odometry, dtype=np.float64)
    keep = set(range(len(loops)))
    dropped: list[int] = []
    for rnd in range(max(1, cfg.rounds)):
        init, root, align, placed_by, first = _place(sessions, odo, loops, keep, check)
        poses = init.copy()
        values = gtsam.Values()
        for r in sorted(set(root.values())):
            members = {s for s, rr in root.items() if rr == r}
            keys = np.flatnonzero(np.isin(sessions, list(members)))
            g = PoseGraph(gcfg)
            for k in keys:                 # the component's first key (its root's first) gets the prior
                g.add_node(int(k), init[k])
                if k > keys[0] and sessions[k - 1] == sessions[k]:
                    g.add_odometry(int(k - 1), int(k), np.linalg.inv(odo[k - 1]) @ odo[k])
            for li in sorted(keep):
                c, q, T, cov = loops[li]
                if root[int(sessions[c])] == r and root[int(sessions[q])] == r:
                    g.add_loop(int(c), int(q), T, cov)
            params = gtsam.LevenbergMarquardtParams()
            params.setMaxIterations(gcfg.lm_iterations)
            res = gtsam.LevenbergMarquardtOptimizer(g.graph, g.initial, params).optimize()
            for k in keys:
                poses[k] = np.asarray(res.atPose3(int(k)).matrix())
                values.insert(int(k), res.atPose3(int(k)))
        chi2 = _loop_chi2(values, loops, gcfg)
        bad = [li for li in sorted(keep) if cfg.outlier_chi2 > 0 and chi2[li] > cfg.outlier_chi2]
        if not bad or rnd == max(1, cfg.rounds) - 1:
            break
        dropped += bad
        keep -= set(bad)
    r0 = root[int(sessions[0])]
    joined = {s: root[s] == r0 for s in root}
    return SessionGraph(poses, sessions, joined, {s: align[s] for s in root if joined[s]},
                        {s: li for s, li in placed_by.items() if joined[s]}, sorted(dropped), chi2)


# -- evaluation ---------------------------------------------------------------------------------
def map_ate(poses: np.ndarray, gt: np.ndarray, sessions: np.ndarray, joined: dict) -> dict:
    """ATE RMSE (m) per session against ``gt`` (one world frame for all sessions): the first
    session Umeyama-aligned (SE(3)) to its ground truth, and every joined session moved by that
    same alignment, not its own, so a wrong offset between the sessions shows; a session not
    joined gets its own alignment (its frame is unrelated). ``{session: (ate, how)}``."""
    from .evaluate import umeyama_se3

    s0 = sessions[0]
    m0 = sessions == s0
    R, t = umeyama_se3(poses[m0, :3, 3], gt[m0, :3, 3])
    out = {}
    for s in np.unique(sessions):
        m = sessions == s
        if joined.get(int(s), False):
            Rs, ts, how = R, t, "the first session's alignment" if s != s0 else "own alignment"
        else:
            Rs, ts = umeyama_se3(poses[m, :3, 3], gt[m, :3, 3])
            how = "own alignment (not joined)"
        e = poses[m, :3, 3] @ Rs.T + ts - gt[m, :3, 3]
        out[int(s)] = (float(np.sqrt(np.mean(np.sum(e ** 2, axis=1)))), how)
    return out


# -- the merged map -------------------------------------------------------------------------------
def merged_map(kfset, poses: np.ndarray, voxel: float) -> tuple[np.ndarray, np.ndarray]:
    """(N, 3) float32 points and (N,) session of every keyframe's cloud at its pose in
    ``poses``, voxel-filtered per session (one point per ``voxel`` cube: :func:`icp.voxel_downsample`)."""
    from .icp import voxel_downsample

    xyz, ses = [], []
    for s in np.unique(kfset.sessions()):
        pts = [(kf.cloud.astype(np.float64) @ poses[k, :3, :3].T + poses[k, :3, 3])
               for k, kf in enumerate(kfset.keyframes) if kf.session == s and kf.cloud is not None]
        if not pts:
            continue
        p = np.concatenate(pts)
        p = voxel_downsample(p, voxel) if voxel > 0 else p
        xyz.append(p.astype(np.float32))
        ses.append(np.full(len(p), s, np.uint8))
    if not xyz:
        return np.zeros((0, 3), np.float32), np.zeros(0, np.uint8)
    return np.concatenate(xyz), np.concatenate(ses)


SESSION_COLOURS = ((255, 170, 40), (60, 160, 255), (90, 220, 110), (230, 80, 200))
"""RGB of session 0 (day: amber), 1 (night: blue), 2, 3 ... in the map and the recording."""


def session_colour(s: int) -> tuple[int, int, int]:
    return SESSION_COLOURS[int(s) % len(SESSION_COLOURS)]


def ply_bytes(xyz: np.ndarray, session: np.ndarray) -> bytes:
    """A binary little-endian PLY: x, y, z (float32), red, green, blue (the session's colour)
    and session (uchar) per vertex."""
    rgb = np.array([session_colour(s) for s in range(256)], np.uint8)[session]
    rec = np.zeros(len(xyz), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"),
                                    ("green", "u1"), ("blue", "u1"), ("session", "u1")])
    rec["x"], rec["y"], rec["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
    rec["red"], rec["green"], rec["blue"] = rgb[:, 0], rgb[:, 1], rgb[:, 2]
    rec["session"] = session
    header = ("ply\nformat binary_little_endian 1.0\ncomment superlidar merged multi-session map\n"
              f"element vertex {len(xyz)}\nproperty float x\nproperty float y\nproperty float z\n"
              "property uchar red\nproperty uchar green\nproperty uchar blue\n"
              "property uchar session\nend_header\n")
    return header.encode("ascii") + rec.tobytes()


def read_ply(path) -> np.ndarray:
    """The vertices of a PLY written by :func:`ply_bytes` (a structured array)."""
    data = open(path, "rb").read()
    end = data.index(b"end_header\n") + len(b"end_header\n")
    n = int(next(ln.split()[2] for ln in data[:end].decode().splitlines()
                 if ln.startswith("element vertex")))
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"),
                   ("blue", "u1"), ("session", "u1")])
    return np.frombuffer(data[end:end + n * dt.itemsize], dtype=dt)
