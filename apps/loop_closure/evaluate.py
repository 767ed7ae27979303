"""Loop-closure and trajectory metrics.

* A detected pair (query i, match j) is a **true positive** when the ground-truth positions of the
  two keyframes are closer than ``radius`` (default 3 m); pairs closer in time than
  ``exclusion_s`` (same session) are never queried. A query **has a revisit** when some keyframe
  outside its exclusion window lies within ``radius`` of it; recall = TP / queries with a revisit
  (Scan Context / Shan et al. convention, top-1).
* The threshold sweep ranks every query's best candidate by its score; precision / recall /
  F1 at every cut give the PR curve and max F1.
* ATE: RMSE of the translational error after the least-squares SE(3) alignment of Umeyama (1991)
  (rotation + translation, no scale), the same as ``evo_ape -a`` (evo's APE, translation part).
* RPE (:func:`rpe`): evo's relative pose error over a travelled distance ``delta`` (``evo_rpe
  --delta 10 --delta_unit m``): for pose pairs (i, j) ``delta`` m apart along the reference's
  path, ``E = (Q_i^-1 Q_j)^-1 (P_i^-1 P_j)`` (Q reference, P estimate); the RMSE of E's
  translation (m) and of its rotation angle (deg). No alignment: E does not change when the
  estimate is moved as a whole.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


def umeyama_se3(src: np.ndarray, dst: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """R, t minimising sum |dst - (R src + t)|^2 (Umeyama 1991, Eq. 40-41 with c = 1)."""
    mu_s, mu_d = src.mean(0), dst.mean(0)
    S = (dst - mu_d).T @ (src - mu_s) / len(src)
    U, _, Vt = np.linalg.svd(S)
    D = np.eye(3)
    if np.linalg.det(U) * np.linalg.det(Vt) < 0:
        D[2, 2] = -1
    R = U @ D @ Vt
    return R, mu_d - R @ mu_s


def ate_rmse(estimate: np.ndarray, reference: np.ndarray, align: bool = True) -> float:
    """ATE RMSE (m) of (N,4,4) or (N,3) ``estimate`` against ``reference``, same timestamps."""
    est = np.asarray(estimate, float)
    ref = np.asarray(reference, float)
    pe = est[:, :3, 3] if est.ndim == 3 else est
    pr = ref[:, :3, 3] if ref.ndim == 3 else ref
    if align:
        R, t = umeyama_se3(pe, pr)
        pe = pe @ R.T + t
    return float(np.sqrt(np.mean(np.sum((pe - pr) ** 2, axis=1))))


def distance_pairs(reference: np.ndarray, delta: float, all_pairs: bool = False,
                   rel_tol: float = 0.1) -> list[tuple[int, int]]:
    """Index pairs ``delta`` m apart along the path of ``reference`` ((N,4,4) or (N,3)), as evo
    picks them (``filters.filter_pairs_by_path``): by default consecutive pairs of the indices
    where the path since the previous such index first reaches ``delta`` (the first one is not
    index 0 but the first to lie ``delta`` m on); ``all_pairs``: from every i the j whose path
    length from i is nearest ``delta``, kept when within ``rel_tol * delta`` of it (evo's
    ``--all_pairs`` with its default relative tolerance 0.1)."""
    ref = np.asarray(reference, float)
    p = ref[:, :3, 3] if ref.ndim == 3 else ref
    d = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    if all_pairs:
        out = []
        for i in range(len(d) - 1):
            rest = d[i + 1:] - d[i]
            j = int(np.argmin(np.abs(rest - delta)))
            if abs(rest[j] - delta) <= rel_tol * delta:
                out.append((i, i + 1 + j))
        return out
    ids, run = [], 0.0
    for i in range(1, len(d)):
        run += d[i] - d[i - 1]
        if run >= delta:
            ids.append(i)
            run = 0.0
    return list(zip(ids, ids[1:]))


def rpe(estimate: np.ndarray, reference: np.ndarray, delta: float = 10.0, all_pairs: bool = True,
        sessions: np.ndarray | None = None) -> dict:
    """evo's RPE over ``delta`` m of the reference's path (module doc) of (N,4,4) poses at the
    same stamps: ``{"rpe_t": RMSE of the translation error (m), "rpe_r": of the rotation angle
    (deg), "pairs": how many}``, NaN without a pair. ``sessions``: pairs only within a session
    (each its own path). ``all_pairs`` (default) uses every pose as a start: many more pairs on a
    keyframe trajectory than evo's consecutive default."""
    from scipy.spatial.transform import Rotation

    est, ref = np.asarray(estimate, float), np.asarray(reference, float)
    ses = np.zeros(len(ref), int) if sessions is None else np.asarray(sessions)
    pairs = []
    for s in np.unique(ses):
        idx = np.flatnonzero(ses == s)
        pairs += [(idx[i], idx[j]) for i, j in distance_pairs(ref[idx], delta, all_pairs)]
    if not pairs:
        return {"rpe_t": float("nan"), "rpe_r": float("nan"), "pairs": 0}
    i, j = np.array(pairs).T
    Q = np.linalg.inv(ref[i]) @ ref[j]
    P = np.linalg.inv(est[i]) @ est[j]
    E = np.linalg.inv(Q) @ P
    t = np.linalg.norm(E[:, :3, 3], axis=1)
    r = np.degrees(np.linalg.norm(Rotation.from_matrix(E[:, :3, :3]).as_rotvec(), axis=1))
    return {"rpe_t": float(np.sqrt(np.mean(t ** 2))), "rpe_r": float(np.sqrt(np.mean(r ** 2))),
            "pairs": len(pairs)}


def ate_from_tum(estimate_path, reference_path, max_dt: float = 0.01) -> float:
    """ATE RMSE between two TUM files, associated by nearest stamp within ``max_dt`` seconds."""
    from superlidar.odometry import read_tum

    se, pe = read_tum(estimate_path)
    sr, pr = read_tum(reference_path)
    j = np.clip(np.searchsorted(sr, se), 1, len(sr) - 1)
    j = np.where(np.abs(sr[j - 1] - se) <= np.abs(sr[j] - se), j - 1, j)
    ok = np.abs(sr[j] - se) <= max_dt
    return ate_rmse(pe[ok], pr[j[ok]])


@dataclass
class LoopMetrics:
    detected: int
    tp: int
    fp: int
    precision: float
    recall: float
    max_f1: float
    n_revisits: int
    pr_curve: np.ndarray        # (M, 3): threshold, precision, recall
    good: np.ndarray | None = None   # (N,) bool: each detection true (in the order given)

    def as_dict(self) -> dict:
        return {"detected": self.detected, "tp": self.tp, "fp": self.fp,
                "precision": self.precision, "recall": self.recall, "max_f1": self.max_f1,
                "n_revisits": self.n_revisits}


def revisit_mask(positions: np.ndarray, stamps: np.ndarray, sessions: np.ndarray, radius: float,
                 exclusion_s: float, queries: np.ndarray | None = None,
                 cross_session_only: bool = False) -> np.ndarray:
    """For each keyframe, whether an *earlier-inserted* keyframe outside the exclusion window
    lies within ``radius`` (what an online query could find)."""
    p = np.asarray(positions, float)
    n = len(p)
    d = np.linalg.norm(p[:, None] - p[None], axis=2)
    same = sessions[:, None] == sessions[None]
    allowed = ~same if cross_session_only else ~(same & (np.abs(stamps[:, None] - stamps[None]) < exclusion_s))
    earlier = np.tril(np.ones((n, n), bool), -1)
    has = ((d < radius) & allowed & earlier).any(1)
    if queries is not None:
        has &= queries
    return has


def loop_metrics(detections: list[tuple[int, int, float]], positions: np.ndarray, stamps: np.ndarray,
                 sessions: np.ndarray | None = None, radius: float = 3.0, exclusion_s: float = 30.0,
                 queries: np.ndarray | None = None, threshold: float | None = None,
                 accepted: np.ndarray | None = None, cross_session_only: bool = False) -> LoopMetrics:
    """Metrics of ``detections`` = [(query, match, score)] (one best candidate per query at most).

    The operating point for detected/TP/FP: ``accepted`` (a mask over the detections) or
    ``score >= threshold``, else every detection. The PR sweep ranks all of them by score.
    """
    p = np.asarray(positions, float)
    stamps = np.asarray(stamps, float)
    sessions = np.zeros(len(p), int) if sessions is None else np.asarray(sessions)
    has = revisit_mask(p, stamps, sessions, radius, exclusion_s, queries, cross_session_only)
    n_rev = int(has.sum())
    if detections:
        q = np.array([d[0] for d in detections], int)
        m = np.array([d[1] for d in detections], int)
        s = np.array([d[2] for d in detections], float)
        good = np.linalg.norm(p[q] - p[m], axis=1) < radius
    else:
        q = m = np.zeros(0, int)
        s = np.zeros(0)
        good = np.zeros(0, bool)
    if accepted is not None:
        acc = np.asarray(accepted, bool).reshape(len(s))
    else:
        acc = np.ones(len(s), bool) if threshold is None else s >= threshold
    tp, fp = int((good & acc).sum()), int((~good & acc).sum())
    prec = tp / (tp + fp) if tp + fp else 1.0
    rec = tp / n_rev if n_rev else 0.0
    order = np.argsort(-s, kind="stable")
    ctp = np.cumsum(good[order])
    cfp = np.cumsum(~good[order])
    P = ctp / np.maximum(ctp + cfp, 1)
    R = ctp / max(n_rev, 1)
    F = np.where(P + R > 0, 2 * P * R / np.maximum(P + R, 1e-12), 0.0)
    curve = np.stack([s[order], P, R], 1) if len(s) else np.zeros((0, 3))
    return LoopMetrics(int(acc.sum()), tp, fp, float(prec), float(rec),
                       float(F.max()) if len(F) else 0.0, n_rev, curve, good)
