"""Run a loop detector over keyframes in time order, online (each keyframe queries the earlier ones).

* ``ours``: ORB bag-of-words query (:class:`BowDatabase`, exclusion window, score threshold,
  ``top_k`` candidates, ranked (``sequence``) by the query's and its predecessor's scores:
  :func:`~apps.loop_closure.database.sequence_scores`), then :func:`verify.verify` on the best ``verify_k`` of them in score
  order until one passes it and the geometric check; that one (else the one with most PnP
  inliers) is the query's answer. Its score (for the PR sweep) is the inlier count, a loop
  when it reaches the threshold of its image source (``thresholds["ours_<source>"]``). The
  candidates are verified ``verify_threads`` (2) at a time, on threads, and still taken in score
  order: the same answers as one by one. After a loop, the next keyframe also tries the place
  that loop predicts (``continuation``: :func:`continuation`, :func:`verify.verify_at_pose`):
  within a session before its BoW candidates (the odometry test of the check is absolute),
  between sessions only where they fail, and such a chain of loops between sessions stands or
  falls with its first loop (:func:`finish_cross_session`), which retrieval found. Candidates of the query's own session that
  the geometric check could never accept (too far apart by odometry:
  :func:`~apps.loop_closure.check.odometry_allows`) are not verified.
* ``isc`` / ``iris`` / ``sc``: brute-force similarity against every earlier keyframe outside the
  exclusion window (other sessions are always allowed); the best one is the answer, a loop when its
  similarity passes the method's threshold and the geometric check; with ``continuation``, each
  also tries the place the previous keyframe's loop predicts, as ours does.

The geometric check (:mod:`apps.loop_closure.check`) is the same for every method: ICP of the
fused clouds from the method's relative pose (PnP for ours, the descriptor's yaw for the others,
as iscloam does), then consistency with odometry (same session) or with the other loops
(between sessions). A detection keeps ``checked`` (it passed the check) apart from ``accepted``
(it also reached the method's own threshold, ``score >= thresholds[key]``: :func:`threshold_key`;
chosen on val drives, the same rule for every method: ``evaluation.loop_thresholds``), so the PR
sweep runs over checked candidates only.

Time per query (``ms_per_query``) counts what the method runs for each keyframe after
densification: ORB (or the descriptor), retrieval and, for ours, the PnP verification: the
paper's speed column. The geometric check, the same ICP for every method and none of the
paper's, is timed apart (``ms_check``: per query, where the method's threshold would run it).
"""

from __future__ import annotations

import time
from contextlib import contextmanager
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from .check import CheckConfig, check_candidate, cross_session_consistent, odometry_allows, path_length
from superlidar.config import knob
from .database import BowDatabase, Candidate
from .verify import VerifyConfig, verify, verify_at_pose


THRESHOLDS_FILE = Path(__file__).resolve().parents[2] / "configs" / "loop_thresholds.yaml"
"""The acceptance thresholds chosen on val drives, written by ``python -m
evaluation.loop_thresholds`` (the command and the drives are in its header)."""


def chosen_thresholds(path: Path = THRESHOLDS_FILE) -> dict:
    """``{key: threshold}`` of :data:`THRESHOLDS_FILE` (keys: :func:`threshold_key`)."""
    import yaml

    with open(path) as f:
        return {str(k): float(v) for k, v in yaml.safe_load(f)["thresholds"].items()}


def threshold_key(method: str, densifier: str = "") -> str:
    """The key of ``DetectConfig.thresholds`` for ``method``: ours per image source
    (``ours_<source>``, the first word of :attr:`KeyframeSet.densifier`: model, ip_basic,
    pncnn, none), a descriptor by its name."""
    return f"ours_{densifier.split()[0] if densifier else 'model'}" if method == "ours" else method


def _threshold(cfg: "DetectConfig", key: str) -> float:
    from superlidar.errors import InputError

    if key not in cfg.thresholds:
        raise InputError(f"detect.thresholds has no {key!r} (set it, or choose it on val drives: "
                         f"python -m evaluation.loop_thresholds)")
    return float(cfg.thresholds[key])


@dataclass
class DetectConfig:
    exclusion_s: float = knob(30.0, "time-exclusion window (s)")   # Shan et al. / LIO-SAM: 30 s
    min_bow_score: float = 0.015     # Shan et al.: lambda_bow = 0.015
    top_k: int = 10                  # Shan et al.: 4 results; 10 finds 0-3 more revisits per drive than 6
                                     # (day-night, true places ranked 6th-9th: EVALUATION.md)
    verify_k: int = knob(10, "BoW candidates verified per query (best scores first, until one "
                             "passes)")  # more than top_k retrieves that many
    verify_threads: int = knob(2, "candidates verified at once, one per thread (the same loops; "
                                  "1: one by one)")  # the kernels release the GIL
    sequence: bool = knob(True, "rank the BoW candidates by the query's and its predecessor's "
                                "scores (database.sequence_scores)")
                                     # rank by database.sequence_scores (the query and its
                                     # predecessor): recall@1 of the lookup 74.9 -> 81.4 % (0.73 m/s)
                                     # and 65.8 -> 75.1 % (1.52); loops 315 -> 315 and 337 -> 342
    thresholds: dict = knob(factory=lambda: chosen_thresholds(),
                            help="acceptance: score >= threshold, per method (ours per image "
                                 "source: ours_<densifier>); defaults chosen on val drives by "
                                 "`python -m evaluation.loop_thresholds` (configs/loop_thresholds.yaml)")
    cross_session_only: bool = knob(False, "with several bags: a keyframe queries only the other "
                                           "sessions")
    continuation: bool = knob(True, "after a loop, first verify the place it and the odometry "
                                    "predict for the next keyframe (detect.continuation)")
                                     # after a loop, verify the place it predicts for the next keyframe
                                     # (:func:`continuation`): within a session before the BoW
                                     # candidates, between sessions where they fail
    check: CheckConfig = field(default_factory=CheckConfig)
    check_all: bool = True           # descriptors: check every query's best candidate (PR sweep)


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
    checked: bool = True             # passed the geometric check (accepted implies checked)
    seed: int | None = None          # a loop's continuation: the query of its chain's first loop,
                                     # the one that retrieval found (None: found by retrieval)


@dataclass
class DetectionRun:
    method: str
    detections: list
    ms_per_query: list
    ms_check: list = field(default_factory=list)   # the geometric check's time per query

    def accepted(self) -> list:
        return [d for d in self.detections if d.accepted]


def _allowed(stamps, sessions, q, exclusion_s, cross_only=False):
    prev = np.arange(q)
    other = sessions[prev] != sessions[q]
    ok = other if cross_only else other | (np.abs(stamps[prev] - stamps[q]) >= exclusion_s)
    return prev[ok]


def _lengths(kfset) -> np.ndarray:
    """Odometry path length at each keyframe, per session."""
    ses = kfset.sessions()
    out = np.zeros(len(ses))
    poses = kfset.poses()
    for s in np.unique(ses):
        m = np.flatnonzero(ses == s)
        out[m] = path_length(poses[m])
    return out


def finish_cross_session(kfset, dets: list, cfg: "DetectConfig", lengths) -> None:
    """Test 2 of the check for loops between sessions: each loop that retrieval found needs the
    support of another such loop; a continuation (predicted by its chain, so consistent with it
    by construction: no independent support) keeps the verdict of its chain's first loop."""
    kfs = kfset.keyframes
    cross = [d for d in dets if d.checked and d.cand_T_query is not None
             and kfs[d.query].session != kfs[d.match].session]
    if not cross or not cfg.check.enabled:
        return
    found = [d for d in cross if d.seed is None]
    ok = cross_session_consistent(kfset, [(d.match, d.query, d.cand_T_query) for d in found],
                                  cfg.check, lengths)
    for d, good in zip(found, ok):
        if not good:
            d.checked = d.accepted = False
            d.info += "; no consistent loop between the sessions"
    kept = {d.query for d in found if d.checked}
    for d in cross:
        if d.seed is not None and d.seed not in kept:
            d.checked = d.accepted = False
            d.info += "; the first loop of its chain has no support between the sessions"


def detect_ours(kfset, vocab, cfg: DetectConfig | None = None, vcfg: VerifyConfig | None = None,
                progress: bool = False) -> DetectionRun:
    from .verify import warm_up

    cfg = cfg or DetectConfig()
    vcfg = vcfg or VerifyConfig()
    thr = _threshold(cfg, threshold_key("ours", kfset.densifier))
    warm_up()                                    # the compiled kernels' loading is no query's time
    vocab.quantize(np.zeros((1, 32), np.uint8))
    kfs = kfset.keyframes
    lengths = _lengths(kfset)
    db = BowDatabase(vocab.size)
    dets, times, check_times = [], [], []
    it = range(len(kfs))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc="loops (ours)", unit="kf")
    poses, stamps, sessions = kfset.poses(), kfset.stamps(), kfset.sessions()
    last = None                                  # the last loop: (query, match, match_T_query, seed)
    with _verifier_pool(cfg.verify_threads) as pool:
        for q in it:
            kf = kfs[q]
            t0 = time.perf_counter()
            words, weights = vocab.bow(kf.features.desc)
            ranked = db.ranking_scores(words, weights, kf.session, cfg.sequence)
            best, t_check = None, 0.0

            def consider(c, v, seed=None):
                """Check a verified candidate (``seed``: a continuation's); keep the best so far;
                True when it is a loop (checked, and its inliers reach the threshold)."""
                nonlocal best, t_check
                T, why = v.candidate_T_query, v.reason
                passed = bool(v.ok)
                if passed and cfg.check.enabled:
                    t1 = time.perf_counter()
                    T, why = check_candidate(kfset, q, c.index, v.candidate_T_query, cfg.check, lengths,
                                             pnp=True)
                    t_check += time.perf_counter() - t1
                    passed = T is not None
                over = passed and v.n_inliers >= thr
                key = (over, passed, v.n_inliers)
                if best is None or key > best[0]:
                    best = (key, c, v, T, why if seed is None else _continues(last) + why, seed)
                return over

            predicted = continuation(poses, stamps, sessions, last, q, cfg) if cfg.continuation else None

            def continued():
                """Verify the predicted place; True when it is a loop."""
                k, T_pred = predicted
                v = verify_at_pose(kf.features, kfs[k].features, T_pred, vcfg)
                return consider(Candidate(k, float(ranked[k])), v, seed=last[3])

            # within a session the odometry test is absolute: the prediction first (cheaper);
            # between sessions retrieval first, so that its loops support each other independently
            between = predicted is not None and sessions[predicted[0]] != kf.session
            found = predicted is not None and not between and continued()
            if not found:
                cands = db.query(words, weights, kf.stamp, exclusion_s=cfg.exclusion_s,
                                 min_score=cfg.min_bow_score, top_k=max(cfg.top_k, cfg.verify_k),
                                 session=kf.session, other_sessions_only=cfg.cross_session_only,
                                 scores=ranked)
                # other sessions are never excluded; same-session ones inside the window were skipped
                cands = cands[: cfg.verify_k]
                if cfg.check.enabled:            # those the check could never accept: not verified
                    cands = [c for c in cands if kfs[c.index].session != kf.session
                             or odometry_allows(kfs[c.index].odom_pose, kf.odom_pose,
                                                abs(lengths[q] - lengths[c.index]), cfg.check)]
                verified = _verified(pool, cfg.verify_threads, kf.features,
                                     [kfs[c.index].features for c in cands], vcfg)
                for c, v in zip(cands, verified):    # in BoW score order; stop at the first success
                    if consider(c, v):
                        found = True
                        break
            if not found and between:
                continued()
            db.add(words, weights, kf.stamp, session=kf.session)
            times.append(1e3 * (time.perf_counter() - t0 - t_check) + kf.timings.get("orb", 0.0))
            check_times.append(1e3 * t_check)
            if best is None:
                continue
            (over, passed, _), c, v, T, why, seed = best
            uv = None
            if v.ok:
                mq, mc = v.matches.query[v.inliers], v.matches.candidate[v.inliers]
                uv = (kf.features.uv[mq], kfs[c.index].features.uv[mc])
            seed = seed if over else None
            if over:
                last = (q, c.index, T, q if seed is None else seed)
            dets.append(Detection(q, c.index, float(v.n_inliers), over, T if passed else None,
                                  v.covariance, uv, f"bow {c.score:.3f}; {why}", checked=passed,
                                  seed=seed))
    finish_cross_session(kfset, dets, cfg, lengths)
    return DetectionRun("ours", dets, times, check_times)


def continuation(poses, stamps, sessions, last, q: int, cfg: DetectConfig):
    """The place that the loop of the previous keyframe predicts for keyframe ``q``, as
    (candidate keyframe, predicted ``candidate_T_query``), or None.

    ``last`` = (q', c', ``c'_T_q'``, ...), the last accepted loop; it predicts only when q' = q - 1 (the
    same session). A revisit is a sequence of places (the idea of SeqSLAM and of ORB-SLAM's
    covisibility search after a loop): the odometry carries the loop's pose one keyframe on,
    ``c_T_q = odo_c^-1 odo_c' c'_T_q' odo_q'^-1 odo_q``, for each of c' - 2 ... c' + 2 of c''s
    session that ``q`` may match (the exclusion window, ``cross_session_only``), and the nearest
    of them is the candidate. The prediction is only a hypothesis: :func:`verify.verify_at_pose`
    must find ``min_inliers`` along it and the geometric check must pass, as for any candidate."""
    if last is None or last[0] != q - 1 or sessions[last[0]] != sessions[q] or last[2] is None:
        return None
    q_prev, c_prev, T_prev = last[:3]
    allowed = set(_allowed(stamps, sessions, q, cfg.exclusion_s, cfg.cross_session_only).tolist())
    step = np.linalg.inv(poses[q_prev]) @ poses[q]
    best = None
    for k in range(c_prev - 2, c_prev + 3):
        if k not in allowed or sessions[k] != sessions[c_prev]:
            continue
        T = np.linalg.inv(poses[k]) @ poses[c_prev] @ T_prev @ step
        d = float(np.linalg.norm(T[:3, 3]))
        if best is None or d < best[0]:
            best = (d, k, T)
    return None if best is None else (best[1], best[2])


def _continues(last) -> str:
    """The start of a continued loop's ``info``."""
    return f"continues the loop {last[0]}-{last[1]}; "


@contextmanager
def _verifier_pool(threads: int):
    """A pool of ``threads - 1`` workers beside this thread (None for one thread)."""
    if threads <= 1:
        yield None
        return
    from concurrent.futures import ThreadPoolExecutor

    with ThreadPoolExecutor(threads - 1, thread_name_prefix="verify") as pool:
        yield pool


def _verified(pool, group, query, candidates, vcfg):
    """The :func:`verify` of ``query`` against each of ``candidates``, in their order. With a
    ``pool``, ``group`` of them are verified at once (this thread takes the first of each
    group): a caller that stops at the first success gets the same answers as one by one,
    sooner when several are needed (the rest of the group's work is then wasted, on the other
    core, but done within the query's time)."""
    if pool is None:
        for f in candidates:
            yield verify(query, f, vcfg)
        return
    for s in range(0, len(candidates), group):
        futures = [pool.submit(verify, query, f, vcfg) for f in candidates[s + 1:s + group]]
        first = verify(query, candidates[s], vcfg)
        rest = [fu.result() for fu in futures]     # the whole group, before the caller goes on
        yield first
        yield from rest


def detect_descriptor(kfset, method, cfg: DetectConfig | None = None, clouds=None,
                      progress: bool = False) -> DetectionRun:
    """Brute-force descriptor search (ISC / IRIS / SC), then the geometric check. With
    ``cfg.continuation``, as for ours, a query also tries the place that the previous keyframe's
    loop predicts (:func:`continuation`; within a session first, between sessions where the
    search fails): a loop when the descriptors' similarity passes the method's threshold and the
    check, run from the predicted pose, passes."""
    from .icp import yaw_pose

    cfg = cfg or DetectConfig()
    name = method.name
    kfs = kfset.keyframes
    stamps, sessions = kfset.stamps(), kfset.sessions()
    lengths = _lengths(kfset)
    thr = _threshold(cfg, threshold_key(name))
    step = {"isc": 2 * np.pi / getattr(getattr(method, "config", None), "sectors", 60),
            "sc": 2 * np.pi / getattr(getattr(method, "config", None), "sectors", 60),
            "iris": 2 * np.pi / getattr(getattr(method, "config", None), "cols", 360)}[name]
    dets, times, check_times = [], [], []
    poses = kfset.poses()
    last = None                                  # the last loop: (query, match, match_T_query, seed)
    it = range(len(kfs))
    if progress:
        from tqdm import tqdm

        it = tqdm(it, desc=f"loops ({name})", unit="kf")
    for q in it:
        t0 = time.perf_counter()
        dq = kfs[q].descriptors[name]
        describe_ms = kfs[q].timings.get(f"describe_{name}", 0.0)
        predicted = continuation(poses, stamps, sessions, last, q, cfg) if cfg.continuation else None

        def continued():
            """As ours: the predicted place, a loop when its similarity passes the threshold and
            the check passes from the predicted pose; the Detection, or None."""
            k, T_pred = predicted
            s, _ = method.similarity(dq, kfs[k].descriptors[name])
            if s < thr:
                return None
            T, info = check_candidate(kfset, q, k, T_pred, cfg.check, lengths)
            if T is None:
                return None
            return Detection(q, k, float(s), True, T, None, None, _continues(last) + info,
                             seed=last[3])

        between = predicted is not None and sessions[predicted[0]] != sessions[q]
        det = None
        t1 = time.perf_counter()
        if predicted is not None and not between:       # within a session: the prediction first
            det = continued()
        if det is None:
            prev = _allowed(stamps, sessions, q, cfg.exclusion_s, cfg.cross_session_only)
            best = (-np.inf, -1, 0)
            for j in prev:
                s, shift = method.similarity(dq, kfs[j].descriptors[name])
                if s > best[0]:
                    best = (s, int(j), shift)
            t1 = time.perf_counter()
            if best[1] >= 0:
                s, j, shift = best
                over = bool(s >= thr)
                T, info, checked = yaw_pose(-shift * step), "", True
                if cfg.check.enabled and (over or cfg.check_all):
                    T, info = check_candidate(kfset, q, j, T, cfg.check, lengths)
                    checked = T is not None
                elif not cfg.check.enabled:
                    T = None                  # no 6-DoF pose without registration
                det = Detection(q, j, float(s), over and checked, T if checked else None, None, None,
                                info, checked=checked)
            if between and (det is None or not det.accepted):
                det = continued() or det              # between sessions: where retrieval fails
        # the check counts only where the method's threshold would run it (or the prediction's)
        times.append(1e3 * (t1 - t0) + describe_ms)
        counted = det is not None and det.score >= thr   # a continued loop passed it too
        check_times.append(1e3 * (time.perf_counter() - t1) if counted else 0.0)
        if det is None:
            continue
        dets.append(det)
        if det.accepted and det.cand_T_query is not None:
            last = (q, det.match, det.cand_T_query, q if det.seed is None else det.seed)
    finish_cross_session(kfset, dets, cfg, lengths)
    return DetectionRun(name, dets, times, check_times)
