"""One loop-closure experiment: detections -> metrics -> pose graph -> ATE (shared by CLI and bench)."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from .detect import DetectConfig, DetectionRun, detect_descriptor, detect_ours
from .evaluate import ate_rmse, loop_metrics, rpe, umeyama_se3
from .pose_graph import PoseGraphConfig

BASELINES = ("isc", "iris", "sc")
RPE_DELTA = 10.0                     # m of path over which the rows' RPE is taken (evo's --delta)
METHODS = ("ours",) + BASELINES      # what `loops --method` and `bench loops` compare


def make_baselines(mount_height: float | None = None, max_range: float | None = None) -> dict:
    """ISC, IRIS and Scan Context for a sensor ``mount_height`` m above the ground reaching
    ``max_range`` m (:func:`sensor.baseline_configs`; defaults: the simulated MID-360 on the robot
    mount of ``bench loops``)."""
    from superlidar.sim.drives import ROBOT

    from .iris import Iris
    from .isc import ISC
    from .scan_context import ScanContext
    from .sensor import baseline_configs, sensor_max_range

    cfg = baseline_configs(ROBOT.mount_height if mount_height is None else mount_height,
                           sensor_max_range() if max_range is None else max_range)
    return {"isc": ISC(cfg["isc"]), "iris": Iris(cfg["iris"]), "sc": ScanContext(cfg["sc"])}


@dataclass
class Result:
    method: str
    row: dict
    run: DetectionRun
    pr_curve: np.ndarray
    odometry: np.ndarray          # (K,4,4) keyframe odometry poses (sessions in their own frames)
    optimized: np.ndarray         # (K,4,4) after the pose graph (one frame for all sessions)
    gt: np.ndarray | None         # (K,4,4) ground truth at the keyframes
    extra: dict = field(default_factory=dict)   # "graph": sessions.SessionGraph; "loops": its
                                                # loops' detections, in the graph's order


def gt_at_keyframes(kfset, gts) -> np.ndarray | None:
    """Ground-truth poses at the keyframe stamps; ``gts``: per session (stamps, poses) or None."""
    from superlidar.odometry import interpolate_poses

    if gts is None:
        return None
    out = np.zeros((len(kfset.keyframes), 4, 4))
    st, ses = kfset.stamps(), kfset.sessions()
    for si, (gs, gp) in enumerate(gts):
        m = ses == si
        if m.any():
            out[m] = interpolate_poses(np.asarray(gs), np.asarray(gp), st[m])
    return out


def optimize_sessions(kfset, loops, config: PoseGraphConfig | None = None, sessions_config=None,
                      check=None):
    """The pose graph over all keyframes (:func:`apps.loop_closure.sessions.solve_sessions`);
    ``loops`` = [(cand, query, cand_T_query, cov)]. Session 0 keeps its odometry frame; a later
    session has no prior, its initial place is the one its loops between sessions vote for, and
    one that no loop joins stays in its own frame."""
    from .sessions import solve_sessions

    return solve_sessions(kfset.sessions(), kfset.poses(), loops, config, sessions_config, check)


def session_alignments(est: np.ndarray, gt: np.ndarray, sessions: np.ndarray):
    """Per session of at least 3 keyframes: (mask, R, t), the Umeyama SE(3) fit taking the
    estimate's positions onto the ground truth's (``gt ~ R est + t``), the ATE's alignment."""
    for s in np.unique(sessions):
        m = sessions == s
        if m.sum() >= 3:
            R, t = umeyama_se3(est[m, :3, 3], gt[m, :3, 3])
            yield m, R, t


def session_ate(est: np.ndarray, gt: np.ndarray, sessions: np.ndarray) -> float:
    """ATE RMSE with one SE(3) alignment per session (odometry frames differ between bags)."""
    sq, n = 0.0, 0
    for m, R, t in session_alignments(est, gt, sessions):
        sq += float(np.sum((est[m, :3, 3] @ R.T + t - gt[m, :3, 3]) ** 2))
        n += int(m.sum())
    return float(np.sqrt(sq / n)) if n else float("nan")


def gt_in_estimate_frame(est: np.ndarray, gt: np.ndarray, sessions: np.ndarray) -> np.ndarray:
    """(K, 3) ground-truth positions moved into the estimate's frame by the inverse of the ATE's
    alignment (:func:`session_alignments`), so the two can be compared by eye; a session too
    short to align stays where it is."""
    out = np.array(gt[:, :3, 3], dtype=np.float64)
    for m, R, t in session_alignments(est, gt, sessions):
        out[m] = (out[m] - t) @ R           # R^T (g - t), row by row
    return out


def run_method(kfset, method: str, gts=None, vocab=None, cfg: DetectConfig | None = None,
               radius: float = 3.0, baselines: dict | None = None,
               graph_config: PoseGraphConfig | None = None, progress: bool = False,
               queries: np.ndarray | None = None, verify_config=None, sessions_config=None) -> Result:
    """Detect loops with ``method``, score them against ``gts`` and optimise the pose graph.

    ``queries``: a mask of the keyframes whose detections count (multi-session: the second
    session's keyframes, which query the first).
    """
    cfg = cfg or DetectConfig()
    if method == "ours":
        run = detect_ours(kfset, vocab, cfg, verify_config, progress=progress)
    else:
        baselines = baselines or make_baselines()
        run = detect_descriptor(kfset, baselines[method], cfg, progress=progress)
    # the PR sweep ranks the candidates that passed the geometric check by the method's score
    dets = [d for d in run.detections if (queries is None or queries[d.query]) and d.checked]
    gt = gt_at_keyframes(kfset, gts)
    in_graph = [d for d in run.detections if d.accepted and d.cand_T_query is not None]
    loops = [(d.match, d.query, d.cand_T_query, d.covariance) for d in in_graph]
    odo = kfset.poses()
    graph = optimize_sessions(kfset, loops, graph_config, sessions_config, cfg.check)
    opt = graph.poses
    ms = float(np.mean(run.ms_per_query)) if run.ms_per_query else float("nan")
    ms_check = float(np.mean(run.ms_check)) if run.ms_check else float("nan")
    row = {"method": method, "detected": int(sum(d.accepted for d in dets)), "tp": None, "fp": None,
           "precision": None, "recall": None, "max_f1": None, "ms_per_query": ms,
           "ms_check_per_query": ms_check,
           "ate_odometry": None, "ate_optimized": None, "rpe_t_odometry": None,
           "rpe_r_odometry": None, "rpe_t_optimized": None, "rpe_r_optimized": None,
           "keyframes": len(kfset.keyframes),
           "geometric_check": bool(cfg.check.enabled),
           "continuation": bool(cfg.continuation),
           "continued": int(sum(d.accepted and d.seed is not None for d in dets)),   # of detected
           "loops_in_graph": len(loops) - len(graph.dropped), "loops_dropped": len(graph.dropped),
           "radius_m": radius, "exclusion_s": cfg.exclusion_s,
           "densifier": kfset.densifier if method == "ours" else "n/a"}
    curve = np.zeros((0, 3))
    extra = {"graph": graph, "loops": in_graph}   # + "candidates": the sweep's [score, true]
    if gt is not None:
        pos = gt[:, :3, 3]
        m = loop_metrics([(d.query, d.match, d.score) for d in dets], pos, kfset.stamps(),
                         kfset.sessions(), radius, cfg.exclusion_s, queries,
                         accepted=np.array([d.accepted for d in dets], bool),
                         cross_session_only=cfg.cross_session_only)
        row.update(m.as_dict())
        ses = kfset.sessions()
        row["ate_odometry"] = session_ate(odo, gt, ses)
        row["ate_optimized"] = session_ate(opt, gt, ses)
        for name, est in (("odometry", odo), ("optimized", opt)):      # per 10 m, in-session
            r = rpe(est, gt, RPE_DELTA, sessions=ses)
            row[f"rpe_t_{name}"], row[f"rpe_r_{name}"] = r["rpe_t"], r["rpe_r"]
        if len(np.unique(ses)) > 1:
            row["ate_optimized_joint"] = ate_rmse(opt, gt)
        curve = m.pr_curve
        extra["candidates"] = [[float(d.score), bool(t)] for d, t in zip(dets, m.good)]
    return Result(method, row, run, curve, odo, opt, gt, extra)
