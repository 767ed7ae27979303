"""Loop-closure and trajectory metrics.

* A detected pair (query i, match j) is a **true positive** when the ground-truth positions of the
  two keyframes are closer than ``radius`` (default 3 m); pairs closer in time than
  ``exclusion_s`` (same session) are never queried. A query **has a revisit** when some keyframe
  outside its exclusion window lies within ``radius`` of it; recall = TP / queries with a revisit
  (Scan Context / Shan et al. convention, top-1).
* The threshold sweep ranks every query's best candidate by its score; precision / recall /
  F1 at every cut give the PR curve and max F1.
* ATE: RMSE of the translational error after the least-squares SE(3) alignment of Umeyama (1991)
  (rotation + translation, no scale), the same as ``evo_ape -a``.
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
