"""One geometric check for every method's loop candidates, before a loop may enter the pose graph.

A candidate (query ``q``, older keyframe ``c``) with an initial relative pose ``cand_T_query`` (ours:
the PnP-RANSAC pose; ISC / IRIS / Scan Context: the yaw of their best column shift) is accepted only
when both tests pass:

1. **Registration**: point-to-point ICP of the query's fused cloud onto the candidate's
   (:func:`apps.loop_closure.icp.icp`, started at the candidate pose) converges with an inlier RMSE
   of at most ``icp_max_rmse`` and at least ``icp_min_fraction`` of the query's points within the
   last gate (the LIO-SAM / iscloam practice: they verify every loop by registration). The ICP
   pose replaces the initial one; for ours, between sessions, it must also agree with the PnP
   pose within ``pnp_icp_max_t`` / ``pnp_icp_max_deg`` (two independent estimators of one
   relative pose). Within a session test 2 is that second opinion: there a PnP pose 1-3 m off
   (bearings of far points hardly constrain the translation) that ICP corrects is a revisit,
   not a look-alike (EVALUATION.md, loop closure on an AVX2 CPU).
2. **Consistency with odometry** (same session): the loop says ``odo_c^-1 odo_q`` should be
   ``cand_T_query``; the disagreement ``E = (odo_c^-1 odo_q)^-1 cand_T_query`` is the drift the
   odometry accumulated between the two keyframes, so its translation must stay within
   ``drift_t0 + drift_rate * L`` (``L`` the odometry path length between them) and its rotation
   within ``drift_r0 + drift_rate_deg * L`` (ISC's odometry gate, ``0.03 L``, is the same idea).
   A place that merely looks the same (a symmetric room, a repeated facade) is rejected unless the
   odometry could have drifted that far. Loops between sessions (a day bag and a night bag) have no
   common odometry frame; they are checked against each other instead: the session alignment
   each implies, ``odo_c cand_T_query odo_q^-1``, must agree with that of at least
   ``min_cross_support`` other registered loops within the same drift bound (``L`` the path lengths
   between the loops' keyframes in both sessions); see :func:`cross_session_consistent`.

A registered loop whose estimated relative translation exceeds ``max_translation`` (3 m, the
revisit radius of the evaluation and of Shan et al.) is not a revisit by that definition and is
dropped: the two scans overlap (a room seen from its two ends) but the places are not the same.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from superlidar.config import knob

@dataclass
class CheckConfig:
    icp_max_rmse: float = 0.20       # m, inlier RMSE after the last gate (0.3 m)
    icp_min_fraction: float = 0.5    # of the query's points within the last gate
    icp_gates: tuple = (2.0, 1.0, 0.5, 0.3)
    icp_points: int = 3000           # query points used by ICP (an even subsample; speed)
    pnp_icp_max_t: float = 1.0       # m: PnP and ICP must agree (ours)
    pnp_icp_max_deg: float = 5.0
    pnp_icp_same_session: bool = False  # within a session test 2 (odometry) is the second opinion
    drift_t0: float = 1.0            # m allowed at zero path length
    drift_rate: float = 0.05         # m of drift per m travelled (measured KISS-ICP drift: EVALUATION.md)
    drift_r0: float = 5.0            # deg
    drift_rate_deg: float = 0.5      # deg per m travelled
    max_translation: float = knob(3.0, "revisit radius (m): loops estimated farther apart are "
                                       "rejected, and a detection is true within it of the ground "
                                       "truth")
    min_cross_support: int = 1       # other consistent cross-session loops a cross-session loop needs
    enabled: bool = True


def rotation_deg(T: np.ndarray) -> float:
    c = (np.trace(np.asarray(T)[:3, :3]) - 1.0) / 2.0
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def path_length(poses: np.ndarray) -> np.ndarray:
    """Cumulative odometry path length at each pose (m)."""
    p = np.asarray(poses)[:, :3, 3]
    return np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))]


def register(cloud_q, cloud_c, T0, cfg: CheckConfig) -> tuple[np.ndarray | None, str]:
    """ICP ``cand_T_query`` from ``T0``; (pose or None, reason)."""
    from .icp import icp

    if cloud_q is None or cloud_c is None:
        return None, "no cloud"
    src = np.asarray(cloud_q)
    if len(src) > cfg.icp_points:
        src = src[np.linspace(0, len(src) - 1, cfg.icp_points).astype(np.int64)]
    T, rmse, frac = icp(src, cloud_c, T0, max_dist=cfg.icp_gates)
    info = f"icp rmse {rmse:.3f} m, overlap {frac:.2f}"
    if not (rmse <= cfg.icp_max_rmse and frac >= cfg.icp_min_fraction):
        return None, info + " (rejected)"
    return T, info


def odometry_consistent(odo_c, odo_q, cand_T_query, length: float, cfg: CheckConfig) -> tuple[bool, str]:
    """Test 2 for a same-session loop; (ok, reason)."""
    E = np.linalg.inv(np.linalg.inv(odo_c) @ odo_q) @ cand_T_query
    et, er = float(np.linalg.norm(E[:3, 3])), rotation_deg(E)
    lim_t = cfg.drift_t0 + cfg.drift_rate * length
    lim_r = cfg.drift_r0 + cfg.drift_rate_deg * length
    ok = et <= lim_t and er <= lim_r
    return ok, f"odometry disagrees by {et:.2f} m / {er:.1f} deg (allowed {lim_t:.2f} m / {lim_r:.1f} deg)"


def odometry_allows(odo_c, odo_q, length: float, cfg: CheckConfig) -> bool:
    """Whether any loop pose between keyframes at odometry poses ``odo_c`` and ``odo_q`` of one
    session (``length`` m of path apart) could pass test 2 and ``max_translation``: the loop
    ``T = O E`` (``O = odo_c^-1 odo_q``, ``E`` the drift) has ``|t_O| <= |t_T| + |t_E|``, so
    none can when ``|t_O| > max_translation + drift_t0 + drift_rate * length``. A candidate that
    fails this needs no verification: skipping it changes no accepted loop."""
    t = (np.linalg.inv(odo_c) @ odo_q)[:3, 3]
    return float(np.linalg.norm(t)) <= cfg.max_translation + cfg.drift_t0 + cfg.drift_rate * length


def check_candidate(kfset, q: int, c: int, T0: np.ndarray, cfg: CheckConfig, lengths: np.ndarray,
                    pnp: bool = False) -> tuple[np.ndarray | None, str]:
    """Tests 1 and (same session) 2 for one candidate; (refined cand_T_query or None, reason).

    Cross-session candidates that register are returned with their pose; test 2 for them runs
    over all of them at the end (:func:`cross_session_consistent`).
    """
    kq, kc = kfset.keyframes[q], kfset.keyframes[c]
    T, info = register(kq.cloud, kc.cloud, T0, cfg)
    if T is None:
        return None, info
    dist = float(np.linalg.norm(T[:3, 3]))
    if dist > cfg.max_translation:
        return None, info + f"; places {dist:.2f} m apart (over {cfg.max_translation:.1f} m)"
    if pnp and (cfg.pnp_icp_same_session or kq.session != kc.session):
        D = np.linalg.inv(T0) @ T
        if np.linalg.norm(D[:3, 3]) > cfg.pnp_icp_max_t or rotation_deg(D) > cfg.pnp_icp_max_deg:
            return None, info + f"; PnP and ICP disagree by {np.linalg.norm(D[:3, 3]):.2f} m / {rotation_deg(D):.1f} deg"
    if kq.session == kc.session:
        ok, why = odometry_consistent(kc.odom_pose, kq.odom_pose, T, abs(lengths[q] - lengths[c]), cfg)
        if not ok:
            return None, info + "; " + why
    return T, info


def cross_session_consistent(kfset, loops: list[tuple[int, int, np.ndarray]], cfg: CheckConfig,
                             lengths: np.ndarray) -> np.ndarray:
    """Mask over ``loops`` [(cand, query, cand_T_query)] between sessions: True for a loop whose
    implied session alignment agrees with at least ``min_cross_support`` other loops (of the same
    pair of sessions) within the drift bound. Same-session loops are returned True."""
    kfs = kfset.keyframes
    n = len(loops)
    ok = np.ones(n, bool)
    cross = [i for i, (c, q, _) in enumerate(loops) if kfs[c].session != kfs[q].session]
    if not cross:
        return ok
    A = {i: kfs[loops[i][0]].odom_pose @ loops[i][2] @ np.linalg.inv(kfs[loops[i][1]].odom_pose)
         for i in cross}
    for i in cross:
        ci, qi, _ = loops[i]
        pair = (kfs[ci].session, kfs[qi].session)
        support = 0
        for j in cross:
            cj, qj, _ = loops[j]
            if j == i or (kfs[cj].session, kfs[qj].session) != pair:
                continue
            L = abs(lengths[ci] - lengths[cj]) + abs(lengths[qi] - lengths[qj])
            # the two alignments act on the query's position: compare where they put it
            pq = kfs[qi].odom_pose[:3, 3]
            et = float(np.linalg.norm((A[i][:3, :3] @ pq + A[i][:3, 3]) - (A[j][:3, :3] @ pq + A[j][:3, 3])))
            er = rotation_deg(np.linalg.inv(A[i]) @ A[j])
            if et <= cfg.drift_t0 + cfg.drift_rate * L and er <= cfg.drift_r0 + cfg.drift_rate_deg * L:
                support += 1
        ok[i] = support >= cfg.min_cross_support
    return ok
