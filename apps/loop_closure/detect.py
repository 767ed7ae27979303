"""Run a loop detector over keyframes in time order, online (each keyframe queries the earlier ones).

* ``ours``: ORB bag-of-words query (:class:`BowDatabase`, exclusion window, score threshold,
  ``top_k`` candidates), then :func:`verify.verify` on the best ``verify_k`` of them in score
  order until one passes; that one (else the one with most PnP inliers) is the query's answer; it
  is a loop when the verification passes. Its score (for
  the PR sweep) is the inlier count.
* ``isc`` / ``iris`` / ``sc``: brute-force similarity against every earlier keyframe outside the
  exclusion window (other sessions are always allowed); the best one is the answer, a loop when its
  similarity passes the method's threshold. Its relative pose comes from ICP on the fused clouds
  started at the descriptor's yaw (as iscloam does), so these loops can enter the pose graph too.

Time per query counts what runs for each keyframe after densification: ORB (or the descriptor),
retrieval and verification.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from .database import BowDatabase
from .verify import VerifyConfig, verify


@dataclass
class DetectConfig:
    exclusion_s: float = 30.0        # Shan et al. / LIO-SAM: 30 s
    min_bow_score: float = 0.015     # Shan et al.: lambda_bow = 0.015
    top_k: int = 4                   # Shan et al.: 4 results
    verify_k: int = 2                # candidates verified at most (best BoW scores first)
    thresholds: dict = field(default_factory=lambda: {
        "isc": 0.91,                 # iscloam INTENSITY_THRESHOLD
        "sc": 0.87,                  # Scan Context distance 0.13
        "iris": 0.62,                # LiDAR-Iris: Hamming distance < 0.38 (the code has none)
    })
    icp_max_rmse: float = 0.25       # relative pose of a descriptor loop only if ICP converged
    icp_min_fraction: float = 0.5
    cross_session_only: bool = False  # multi-session: query only the other sessions' keyframes


@dataclass
class Detection:
    query: int
    match: int
    score: float
    accepted: bool
    cand_T_query: np.ndarray | None = None
    covariance: np.ndarray | None = None
    matches: tuple | None = None     # (query uv (n,2), candidate uv (n,2)) of PnP inliers
    info: str = ""


@dataclass
class DetectionRun:
    method: str
    detections: list
    ms_per_query: list

    def accepted(self) -> list:
        return [d for d in self.detections if d.accepted]


def _allowed(stamps, sessions, q, exclusion_s, cross_only=False):
    prev = np.arange(q)
    other = sessions[prev] != sessions[q]
    ok = other if cross_only else other | (np.abs(stamps[prev] - stamps[q]) >= exclusion_s)
    return prev[ok]


def detect_ours(kfset, vocab, cfg: DetectConfig | None = None, vcfg: VerifyConfig | None = None,
                progress: bool = False) -> DetectionRun:
    cfg = cfg or DetectConfig()
    vcfg = vcfg or VerifyConfig()
    kfs = kfset.keyframes
    db = BowDatabase(vocab.size)
    dets, times = [], []
    it = range(len(kfs))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="loops (ours)", unit="kf")
    for q in it:
        kf = kfs[q]
        t0 = time.perf_counter()
        words, weights = vocab.bow(kf.features.desc)
        cands = db.query(words, weights, kf.stamp, exclusion_s=cfg.exclusion_s,
                         min_score=cfg.min_bow_score, top_k=cfg.top_k, session=kf.session,
                         other_sessions_only=cfg.cross_session_only)
        # other sessions are never excluded; same-session ones inside the window were skipped
        best = None
        for c in cands[: cfg.verify_k]:          # in BoW score order; stop at the first success
            v = verify(kf.features, kfs[c.index].features, vcfg)
            if best is None or v.n_inliers > best[1].n_inliers:
                best = (c, v)
            if v.ok:
                break
        db.add(words, weights, kf.stamp, session=kf.session)
        times.append(1e3 * (time.perf_counter() - t0) + kf.timings.get("orb", 0.0))
        if best is None:
            continue
        c, v = best
        uv = None
        if v.ok:
            mq, mc = v.matches.query[v.inliers], v.matches.candidate[v.inliers]
            uv = (kf.features.uv[mq], kfs[c.index].features.uv[mc])
        dets.append(Detection(q, c.index, float(v.n_inliers), bool(v.ok), v.candidate_T_query,
                              v.covariance, uv, f"bow {c.score:.3f}; {v.reason}"))
    return DetectionRun("ours", dets, times)


def detect_descriptor(kfset, method, cfg: DetectConfig | None = None, clouds=None,
                      progress: bool = False) -> DetectionRun:
    """Brute-force descriptor search (ISC / IRIS / SC); ``clouds`` (per keyframe (M,3)) for ICP."""
    from .icp import icp, yaw_pose

    cfg = cfg or DetectConfig()
    name = method.name
    kfs = kfset.keyframes
    stamps, sessions = kfset.stamps(), kfset.sessions()
    thr = cfg.thresholds[name]
    step = {"isc": 2 * np.pi / getattr(getattr(method, "config", None), "sectors", 60),
            "sc": 2 * np.pi / getattr(getattr(method, "config", None), "sectors", 60),
            "iris": 2 * np.pi / getattr(getattr(method, "config", None), "cols", 360)}[name]
    dets, times = [], []
    it = range(len(kfs))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"loops ({name})", unit="kf")
    for q in it:
        t0 = time.perf_counter()
        prev = _allowed(stamps, sessions, q, cfg.exclusion_s, cfg.cross_session_only)
        dq = kfs[q].descriptors[name]
        best = (-np.inf, -1, 0)
        for j in prev:
            s, shift = method.similarity(dq, kfs[j].descriptors[name])
            if s > best[0]:
                best = (s, int(j), shift)
        times.append(1e3 * (time.perf_counter() - t0) + kfs[q].timings.get(f"describe_{name}", 0.0))
        if best[1] < 0:
            continue
        s, j, shift = best
        acc = bool(s > thr)
        T = None
        info = ""
        if acc and clouds is not None:
            T0 = yaw_pose(-shift * step)
            T, rmse, frac = icp(clouds[q], clouds[j], T0)
            info = f"icp rmse {rmse:.3f} m, overlap {frac:.2f}"
            if not (rmse <= cfg.icp_max_rmse and frac >= cfg.icp_min_fraction):
                T = None
        dets.append(Detection(q, j, float(s), acc, T, None, None, info))
    return DetectionRun(name, dets, times)
