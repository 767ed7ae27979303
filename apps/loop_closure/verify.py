"""Geometric verification of a loop candidate (Shan et al. 2021, Sec. III-C), correct on 360 deg.

1. Hamming matching of ORB descriptors, query -> candidate, with Lowe's ratio test and a mutual
   (cross) check.
2. A yaw-consistency gate: a revisit by an upright sensor shifts the matches' azimuths by about one
   angle (its yaw, spread by the translation's parallax), look-alikes scatter them (a keyframe
   projected levelled, :func:`apps.loop_closure.keyframes.level_rotation`, is upright in its
   levelled frame, where the azimuths are then taken). The largest
   cluster of azimuth shifts (:func:`yaw_consistent`) must hold ``min_yaw_support`` matches, else
   the candidate is rejected before RANSAC (the 4-DoF assumption of Scan Context, ISC and IRIS,
   here only a gate: RANSAC still samples and scores every match, and the pose stays 6-DoF).
3. PnP-RANSAC between the query's 3D points (back-projected from its dense depth) and the
   candidate's keypoints **as unit bearing vectors**, never as pinhole pixels: a panorama sees
   behind the sensor, where a pinhole model folds the rays onto their antipodes. Each RANSAC sample
   of three matches (skipped if one bearing is more than ``max_sample_angle`` from their mean) is
   solved by P3P directly on the bearings, Grunert's quartic solved by Ferrari's method
   (:func:`p3p_batch`); every solution is scored on all matches by the angle between the
   measured bearing ``b`` and the predicted one ``(R X + t) / |R X + t|``.
4. The best hypothesis is refined by Gauss-Newton on the inliers' tangent-plane bearing residuals
   ``r = B_b^T (R X + t) / |R X + t|`` (``B_b`` an orthonormal basis of the plane normal to ``b``),
   and the inlier set recomputed. The covariance of the relative pose is
   ``sigma^2 (J^T J)^{-1}`` with ``sigma^2`` the residual variance, in GTSAM's tangent order
   (rotation, translation) for a right perturbation ``T exp(xi)``, so it goes straight into a
   ``BetweenFactorPose3``.

The result, ``candidate_T_query``, maps query-frame points into the candidate's frame.

The inner loops (the matching's nearest neighbours in :mod:`~apps.loop_closure.hamming`, P3P,
RANSAC's scoring, the refinement, the guided matching) are compiled by Numba (``cache=True``:
compiled once per machine, loaded in about a second per process; :func:`warm_up`), with
numpy's rules for a division by zero. Each is checked against a plain implementation or known
values in ``tests/test_loop_closure.py``; the whole chain finds the same loops as the numpy one
it replaced (EVALUATION.md, loop closure, "Compiled matching and RANSAC").
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numba import njit

from .hamming import as_words64, distance64, nearest_two
from .orb import Features
from superlidar.config import knob


@dataclass
class VerifyConfig:
    """Thresholds of matching and PnP-RANSAC (angles in radians)."""

    query_features: int = 0          # >0: match only the query's strongest N (Shan et al. N_s = 500)
    ratio: float = 0.85              # Lowe ratio on Hamming distances (best / second best); 0.8
                                     # kept too few right matches of a revisit (median 4 of ~46)
    cross_check: bool = True
    max_hamming: int = 64            # of 256 bits
    inlier_angle: float = 0.025      # 1.4 deg: 5.5 pixels of a 1380-wide panorama, under 3 of the
                                     # ORB image (downsample 2); fused keyframes are this loose
    yaw_window: float = knob(float(np.deg2rad(15.0)), "verify only candidates whose matches agree "
                             "on one yaw within this many radians (an upright or levelled "
                             "keyframe); 0 for a sensor carried tilted, unlevelled")   # half-width of the azimuth-shift cluster
    min_yaw_support: int = 20        # matches the cluster needs: on the nine 0.73 m/s benchmark
                                     # runs it rejects 68 % of the wrong candidates before RANSAC
                                     # and 1 of 315 accepted loops (EVALUATION.md)
    max_sample_angle: float = np.deg2rad(75.0)
    iterations: int = 1536           # at most; a revisit's matches can be 90 % wrong (256 before)
    hopeless_after: int = 320        # give up after this many samples (0: never) if the best pose
    hopeless_inliers: int = 5        # has fewer inliers: a third less time, the same loops found
                                     # (7 halves the samples again but loses 1-2 loops a run without the
                                     # continuation, and saves nothing once the odometry bound
                                     # skips the far candidates: EVALUATION.md)
    confidence: float = 0.999
    min_matches: int = 15            # Shan et al.: N_m = 15
    min_inliers: int = knob(25, "PnP inliers to accept a loop")
                                     # Shan et al.: N_p = 15; a panorama yields more: every loop
                                     # accepted in 33 benchmark rows had >= 31, and 30 % of the
                                     # PnP passes that ICP rejects have 20-24 (EVALUATION.md)
    min_inlier_ratio: float = 0.15   # of the ratio/cross-checked matches
    refine_iterations: int = 8
    guided: bool = True              # after RANSAC, match again along the estimated pose
    guided_min_seed: int = 6         # RANSAC inliers needed to start guided matching
    guided_window: float = 0.05      # rad (2.9 deg): a keypoint's candidates around its predicted bearing
    guided_rounds: int = 2
    min_sigma_angle: float = 0.002   # floor of the bearing noise used in the covariance (rad)
    seed: int = 0


@dataclass
class Matches:
    """Index pairs (query, candidate) and their Hamming distances."""

    query: np.ndarray
    candidate: np.ndarray
    distance: np.ndarray

    def __len__(self) -> int:
        return len(self.query)


@dataclass
class Verification:
    """Outcome of :func:`verify`; ``candidate_T_query`` and ``covariance`` are set when ``ok``."""

    ok: bool
    matches: Matches
    inliers: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    candidate_T_query: np.ndarray | None = None
    covariance: np.ndarray | None = None
    rms_angle: float = float("nan")
    reason: str = ""

    @property
    def n_inliers(self) -> int:
        return int(len(self.inliers))


def match_descriptors(desc_q: np.ndarray, desc_c: np.ndarray, cfg: VerifyConfig | None = None) -> Matches:
    """Hamming nearest neighbours query -> candidate with ratio test and cross (mutual) check.

    One pass over the pairs (:func:`~apps.loop_closure.hamming.nearest_two`) gives both
    directions: the two nearest per query, the nearest per candidate (ties: the lower index)."""
    cfg = cfg or VerifyConfig()
    if len(desc_q) < 2 or len(desc_c) < 2:
        return Matches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32))
    nn = nearest_two(desc_q, desc_c)
    rows = np.arange(len(desc_q))
    d1 = nn.d1.astype(np.float32)
    keep = (d1 <= cfg.ratio * nn.d2.astype(np.float32)) & (d1 <= cfg.max_hamming)
    if cfg.cross_check:
        keep &= nn.col_best[nn.best] == rows
    return Matches(rows[keep], nn.best[keep], d1[keep])


def yaw_consistent(bearings_q: np.ndarray, bearings_c: np.ndarray, window: float) -> np.ndarray:
    """Indices of the matches whose azimuth shift (candidate minus query, about the sensor's z)
    lies within ``window`` of the shift shared by the most matches (circular; ties: the smaller
    shift). A sorted sweep, O(m log m)."""
    if len(bearings_q) == 0:
        return np.zeros(0, np.int64)
    shift = np.mod(np.arctan2(bearings_c[:, 1], bearings_c[:, 0])
                   - np.arctan2(bearings_q[:, 1], bearings_q[:, 0]), 2 * np.pi)
    s = np.sort(shift)
    ring = np.concatenate([s - 2 * np.pi, s, s + 2 * np.pi])
    support = np.searchsorted(ring, s + window, "right") - np.searchsorted(ring, s - window, "left")
    centre = s[int(np.argmax(support))]
    off = np.abs(np.mod(shift - centre + np.pi, 2 * np.pi) - np.pi)
    return np.flatnonzero(off <= window)


@njit(cache=True, nogil=True, error_model="numpy")
def _quartic_roots(c0, c1, c2, c3, c4, re, im):
    """The four complex roots of c4 x^4 + ... + c0 (Ferrari), into re, im (4,)."""
    a, b, c, d = c3 / c4, c2 / c4, c1 / c4, c0 / c4
    p = b - 3.0 * a * a / 8.0
    q = c - a * b / 2.0 + a * a * a / 8.0
    r = d - a * c / 4.0 + a * a * b / 16.0 - 3.0 * a ** 4 / 256.0
    shift = -a / 4.0
    scale = 1.0 + abs(p) + np.sqrt(abs(r)) + abs(q) ** (2.0 / 3.0)
    if abs(q) <= 1e-14 * scale ** 1.5:          # biquadratic: y^2 = (-p +- sqrt(p^2 - 4 r)) / 2
        disc = p * p - 4.0 * r
        for k in range(2):
            sgn = 1.0 if k == 0 else -1.0
            if disc >= 0:
                zr, zi = (-p + sgn * np.sqrt(disc)) / 2.0, 0.0
            else:
                zr, zi = -p / 2.0, sgn * np.sqrt(-disc) / 2.0
            mod = np.sqrt(zr * zr + zi * zi)              # w = sqrt(z), the principal root
            wr = np.sqrt(max((mod + zr) / 2.0, 0.0))
            wi = np.sqrt(max((mod - zr) / 2.0, 0.0)) * (1.0 if zi >= 0 else -1.0)
            re[2 * k], im[2 * k] = wr + shift, wi
            re[2 * k + 1], im[2 * k + 1] = -wr + shift, -wi
        return
    # the resolvent cubic 8 m^3 + 8 p m^2 + (2 p^2 - 8 r) m - q^2 has a root m > 0 (it is -q^2 < 0
    # at 0): bisection on a bracket, then Newton
    k2, k1, k0 = p, (p * p / 4.0 - r), -q * q / 8.0    # divided by 8
    hi = 1.0 + max(abs(k2), max(abs(k1), abs(k0)))
    lo = 0.0
    for _ in range(200):
        mid = 0.5 * (lo + hi)
        f = ((mid + k2) * mid + k1) * mid + k0
        if f > 0:
            hi = mid
        else:
            lo = mid
        if hi - lo <= 1e-15 * hi:
            break
    m = 0.5 * (lo + hi)
    for _ in range(2):
        f = ((m + k2) * m + k1) * m + k0
        df = (3.0 * m + 2.0 * k2) * m + k1
        if df != 0.0:
            m2 = m - f / df
            if m2 > 0:
                m = m2
    s = np.sqrt(2.0 * m)
    for k in range(2):
        sg = 1.0 if k == 0 else -1.0
        # y^2 + sg s y + (p/2 + m - sg q / (2 s)) = 0
        cc = p / 2.0 + m - sg * q / (2.0 * s)
        disc = s * s - 4.0 * cc
        if disc >= 0:
            sq = np.sqrt(disc)
            re[2 * k], im[2 * k] = (-sg * s + sq) / 2.0 + shift, 0.0
            re[2 * k + 1], im[2 * k + 1] = (-sg * s - sq) / 2.0 + shift, 0.0
        else:
            sq = np.sqrt(-disc)
            re[2 * k], im[2 * k] = -sg * s / 2.0 + shift, sq / 2.0
            re[2 * k + 1], im[2 * k + 1] = -sg * s / 2.0 + shift, -sq / 2.0


@njit(cache=True, nogil=True, error_model="numpy")
def _frame(p0, p1, p2, F):
    """Orthonormal frame (columns of F) of a triangle: along p1 - p0, in its plane, its normal
    (scalar arithmetic: numba's small-array products go through BLAS calls)."""
    e = p1 - p0
    w = p2 - p0
    ne = np.sqrt(e[0] * e[0] + e[1] * e[1] + e[2] * e[2])
    e0, e1, e2 = e[0] / ne, e[1] / ne, e[2] / ne
    n0, n1, n2 = e1 * w[2] - e2 * w[1], e2 * w[0] - e0 * w[2], e0 * w[1] - e1 * w[0]
    nn = np.sqrt(n0 * n0 + n1 * n1 + n2 * n2)
    n0, n1, n2 = n0 / nn, n1 / nn, n2 / nn
    F[0, 0], F[1, 0], F[2, 0] = e0, e1, e2
    F[0, 1], F[1, 1], F[2, 1] = n1 * e2 - n2 * e1, n2 * e0 - n0 * e2, n0 * e1 - n1 * e0
    F[0, 2], F[1, 2], F[2, 2] = n0, n1, n2


@njit(cache=True, nogil=True, error_model="numpy")
def _p3p_kernel(X, b):
    B = X.shape[0]
    T = np.zeros((4 * B, 4, 4))
    sample = np.zeros(4 * B, np.int64)
    re, im = np.empty(4), np.empty(4)
    Fp, Fx = np.empty((3, 3)), np.empty((3, 3))
    n = 0
    for k in range(B):
        ca = b[k, 1, 0] * b[k, 2, 0] + b[k, 1, 1] * b[k, 2, 1] + b[k, 1, 2] * b[k, 2, 2]
        cb = b[k, 0, 0] * b[k, 2, 0] + b[k, 0, 1] * b[k, 2, 1] + b[k, 0, 2] * b[k, 2, 2]
        cg = b[k, 0, 0] * b[k, 1, 0] + b[k, 0, 1] * b[k, 1, 1] + b[k, 0, 2] * b[k, 1, 2]
        a2 = np.sum((X[k, 1] - X[k, 2]) ** 2)
        b2 = np.sum((X[k, 0] - X[k, 2]) ** 2)
        c2 = np.sum((X[k, 0] - X[k, 1]) ** 2)
        if not b2 > 1e-12:
            continue
        A, C = a2 / b2, c2 / b2                                  # sides relative to b
        # u Dn(v) = N(v) and W(v) Dn^2 - 2 cos(gamma) N Dn + N^2 = 0, coefficients ascending
        n0, n1, n2 = C - A - 1.0, -2.0 * cb * (C - A), 1.0 + C - A
        d0, d1 = -2.0 * cg, 2.0 * ca
        w0, w1, w2 = 1.0 - C, 2.0 * C * cb, -C
        e0, e1, e2 = d0 * d0, 2.0 * d0 * d1, d1 * d1
        q0 = n0 * n0 - 2 * cg * (n0 * d0) + w0 * e0
        q1 = 2 * n0 * n1 - 2 * cg * (n0 * d1 + n1 * d0) + w0 * e1 + w1 * e0
        q2 = 2 * n0 * n2 + n1 * n1 - 2 * cg * (n1 * d1 + n2 * d0) + w0 * e2 + w1 * e1 + w2 * e0
        q3 = 2 * n1 * n2 - 2 * cg * (n2 * d1) + w1 * e2 + w2 * e1
        q4 = n2 * n2 + w2 * e2
        big = max(max(abs(q0), abs(q1)), max(max(abs(q2), abs(q3)), abs(q4)))
        if not abs(q4) > 1e-12 * big:
            continue
        _quartic_roots(q0, q1, q2, q3, q4, re, im)
        for r in range(4):
            v = re[r]
            if abs(im[r]) > 1e-6 * (1.0 + abs(v)):
                continue
            f = (((q4 * v + q3) * v + q2) * v + q1) * v + q0         # one Newton step
            df = ((4.0 * q4 * v + 3.0 * q3) * v + 2.0 * q2) * v + q1
            if abs(df) > 1e-12:
                v -= f / df
            dn = d0 + d1 * v
            if not abs(dn) > 1e-12:
                continue
            u = (n0 + n1 * v + n2 * v * v) / dn
            q = 1.0 + v * v - 2.0 * v * cb
            if not (v > 0 and u > 0 and q > 1e-12):
                continue
            s1 = np.sqrt(b2 / q)
            P0, P1, P2 = b[k, 0] * s1, b[k, 1] * (u * s1), b[k, 2] * (v * s1)
            # the pose that carries the triangle X onto P exactly: their frames (a triad)
            _frame(P0, P1, P2, Fp)
            _frame(X[k, 0], X[k, 1], X[k, 2], Fx)
            finite = True
            for i in range(3):
                for j in range(3):
                    T[n, i, j] = Fp[i, 0] * Fx[j, 0] + Fp[i, 1] * Fx[j, 1] + Fp[i, 2] * Fx[j, 2]
            for i in range(3):
                mp = (P0[i] + P1[i] + P2[i]) / 3.0
                rx = 0.0
                for j in range(3):
                    rx += T[n, i, j] * (X[k, 0, j] + X[k, 1, j] + X[k, 2, j]) / 3.0
                T[n, i, 3] = mp - rx
                for j in range(4):
                    finite = finite and np.isfinite(T[n, i, j])
            if not finite:
                T[n] = 0.0
                continue
            T[n, 3, 3] = 1.0
            sample[n] = k
            n += 1
    return T[:n], sample[:n]


def p3p_batch(X: np.ndarray, b: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """P3P for a batch of samples on unit bearings, Grunert's formulation (Haralick et al., IJCV
    1994, Sec. 2), compiled: ``X`` (B,3,3) points of the query frame, ``b`` (B,3,3) their unit
    bearings in the candidate's. Returns (K,4,4) ``c_T_q`` and (K,) the sample of each.

    With the distances ``s_i`` along the bearings and ``s2 = u s1``, ``s3 = v s1``, the law of
    cosines on the three sides gives a quartic in ``v`` (its roots by Ferrari's method,
    :func:`_quartic_roots`, one Newton step each); ``u`` follows linearly, then ``s1``, and the
    pose carries the points ``X_i`` onto ``s_i b_i`` (the two triangles' orthonormal frames). Any
    directions on the sphere, no image plane."""
    return _p3p_kernel(np.ascontiguousarray(X, np.float64), np.ascontiguousarray(b, np.float64))


def p3p_bearings(X: np.ndarray, b: np.ndarray, max_angle: float = np.pi) -> list[np.ndarray]:
    """P3P on three 3D points ``X`` (3,3) and unit bearings ``b`` (3,3): list of 4x4 ``c_T_q``
    (:func:`p3p_batch` on one sample; none when a bearing is over ``max_angle`` from their mean)."""
    m = b.sum(0)
    if np.linalg.norm(m) < 1e-9 or np.min(b @ m) < np.cos(max_angle) * np.linalg.norm(m):
        return []
    T, _ = p3p_batch(np.asarray(X, np.float64)[None], np.asarray(b, np.float64)[None])
    return list(T)


@njit(cache=True, nogil=True, error_model="numpy")
def _guided_kernel(u, bc, dq, dc, cos_w, max_hamming):
    """Each predicted bearing ``u[i]`` against the candidate bearings ``bc`` within the window
    (dot >= ``cos_w``), scanning only the candidates whose azimuth can be that close: the
    candidates sorted by azimuth once, and a bearing within angle w of ``u`` differs from it in
    azimuth by at most asin(2 sin(w/2) / cos(elevation of u)) (the horizontal parts are at most
    the chord 2 sin(w/2) apart); near the poles every candidate is scanned. The same pairs as
    testing them all, the same choices (ties: the lower index, on both sides)."""
    nq, nc = u.shape[0], bc.shape[0]
    row_j = np.full(nq, -1, np.int64)
    row_d = np.full(nq, 1 << 30, np.int32)
    col_i = np.full(nc, -1, np.int64)
    col_d = np.full(nc, 1 << 30, np.int32)
    az = np.arctan2(bc[:, 1], bc[:, 0])
    order = np.argsort(az)
    az_sorted = az[order]
    chord = 2.0 * np.sin(0.5 * np.arccos(min(max(cos_w, -1.0), 1.0)))
    for i in range(nq):
        rho = np.sqrt(u[i, 0] * u[i, 0] + u[i, 1] * u[i, 1])
        if rho <= chord * 1.001 + 1e-9:
            start, count = 0, nc                       # near a pole: every candidate
        else:
            half = np.arcsin(min(chord / rho, 1.0)) * 1.001 + 1e-9
            a0 = np.arctan2(u[i, 1], u[i, 0]) - half
            if a0 < -np.pi:
                a0 += 2 * np.pi
            start = np.searchsorted(az_sorted, a0)
            stop_az = a0 + 2 * half                    # may pass +pi: wrap around below
            count = 0
            while count < nc:
                k = start + count
                a = az_sorted[k] if k < nc else az_sorted[k - nc] + 2 * np.pi
                if a > stop_az:
                    break
                count += 1
        for c in range(count):
            k = start + c
            j = order[k if k < nc else k - nc]
            if u[i, 0] * bc[j, 0] + u[i, 1] * bc[j, 1] + u[i, 2] * bc[j, 2] >= cos_w:
                d = distance64(dq, i, dc, j)
                if d < row_d[i] or (d == row_d[i] and j < row_j[i]):   # ties: the lower index
                    row_d[i], row_j[i] = d, j
                if d < col_d[j]:               # queries in index order: ties keep the lower
                    col_d[j], col_i[j] = d, i
    keep = np.zeros(nq, np.bool_)
    for i in range(nq):
        j = row_j[i]
        keep[i] = j >= 0 and row_d[i] <= max_hamming and col_i[j] == i
    idx = np.flatnonzero(keep)
    return idx, row_j[idx], row_d[idx]


def guided_matches(T: np.ndarray, query: Features, candidate: Features,
                   cfg: VerifyConfig | None = None) -> Matches:
    """Matches along a pose (ORB-SLAM's search by projection, on bearings): each query keypoint's
    3D point is carried into the candidate by ``T`` (``candidate_T_query``), and its match is the
    nearest descriptor (Hamming, at most ``max_hamming``; ties: the lower candidate index) among
    the candidate keypoints whose bearings lie within ``guided_window`` of it, kept when that
    choice is mutual: no other query whose window holds that candidate is nearer to it (ties:
    the lower query). No ratio test: the window has already removed the look-alikes elsewhere
    in the panorama. Compiled, scanning by azimuth (:func:`_guided_kernel`)."""
    cfg = cfg or VerifyConfig()
    if len(query) == 0 or len(candidate) == 0:
        return Matches(np.zeros(0, np.int64), np.zeros(0, np.int64), np.zeros(0, np.float32))
    p = query.points @ T[:3, :3].T + T[:3, 3]
    u = p / np.maximum(np.linalg.norm(p, axis=1, keepdims=True), 1e-12)
    i, j, d = _guided_kernel(np.ascontiguousarray(u, np.float64),
                             np.ascontiguousarray(candidate.bearings, np.float64),
                             as_words64(query.desc), as_words64(candidate.desc),
                             float(np.cos(cfg.guided_window)), int(cfg.max_hamming))
    return Matches(i, j, d.astype(np.float32))


def bearing_angles(T: np.ndarray, X: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle (rad) between bearings ``b`` (M,3) and the directions of ``T`` (K,4,4 or 4,4) @ X."""
    T = np.asarray(T)
    p = np.einsum("...ij,mj->...mi", T[..., :3, :3], X) + T[..., None, :3, 3]
    cosang = np.einsum("...mi,mi->...m", p, b) / np.maximum(np.linalg.norm(p, axis=-1), 1e-12)
    return np.arccos(np.clip(cosang, -1.0, 1.0))


@njit(cache=True, nogil=True, error_model="numpy")
def _inlier_counts(T, X, b, cos_limit):
    """Per pose of ``T`` (K,4,4): how many ``X`` (M,3) land within the angle whose cosine is
    ``cos_limit`` of their bearings ``b`` (M,3); the test of :func:`bearing_angles`, compiled
    (RANSAC scores every hypothesis on every match)."""
    out = np.zeros(T.shape[0], np.int64)
    for k in range(T.shape[0]):
        R, t = T[k, :3, :3], T[k, :3, 3]
        n = 0
        for i in range(X.shape[0]):
            p0 = R[0, 0] * X[i, 0] + R[0, 1] * X[i, 1] + R[0, 2] * X[i, 2] + t[0]
            p1 = R[1, 0] * X[i, 0] + R[1, 1] * X[i, 1] + R[1, 2] * X[i, 2] + t[1]
            p2 = R[2, 0] * X[i, 0] + R[2, 1] * X[i, 1] + R[2, 2] * X[i, 2] + t[2]
            dot = p0 * b[i, 0] + p1 * b[i, 1] + p2 * b[i, 2]
            if dot > cos_limit * max(np.sqrt(p0 * p0 + p1 * p1 + p2 * p2), 1e-12):
                n += 1
        out[k] = n
    return out


def warm_up() -> None:
    """Compile (or load from Numba's cache) the matching and RANSAC kernels now, so that no
    query's time includes it (about a second, once per process)."""
    nearest_two(np.zeros((2, 32), np.uint8), np.zeros((2, 32), np.uint8))
    refine_bearings(np.eye(4), np.eye(3) + 1.0, np.eye(3), 1)
    _guided_kernel(np.eye(3), np.eye(3), np.zeros((3, 4), np.uint64), np.zeros((3, 4), np.uint64), 0.5, 64)
    pnp_ransac_bearings(np.eye(4, 3) + 1.0, np.eye(4, 3), VerifyConfig(iterations=1))  # with P3P


def _tangent_basis(b: np.ndarray) -> np.ndarray:
    """(M,2,3) orthonormal basis rows of the plane normal to each unit vector of ``b``."""
    a = np.where(np.abs(b[:, :1]) < 0.9, [[1.0, 0, 0]], [[0, 1.0, 0]])
    e1 = np.cross(a, b)
    e1 /= np.linalg.norm(e1, axis=1, keepdims=True)
    e2 = np.cross(b, e1)
    return np.stack([e1, e2], 1)


@njit(cache=True, nogil=True, error_model="numpy")
def _gauss_newton_terms(T, X, B):
    """Residuals ``r`` (M,2), ``J^T J`` (6,6) and ``J^T r`` (6,) of the tangent-plane bearing
    residuals at ``T`` (see :func:`refine_bearings`), one pass over the points."""
    M = X.shape[0]
    r = np.empty((M, 2))
    H = np.zeros((6, 6))
    g = np.zeros(6)
    J = np.empty(6)
    u = np.empty(3)
    v = np.empty(3)
    for m in range(M):
        for i in range(3):
            u[i] = T[i, 0] * X[m, 0] + T[i, 1] * X[m, 1] + T[i, 2] * X[m, 2] + T[i, 3]
        n = np.sqrt(u[0] * u[0] + u[1] * u[1] + u[2] * u[2])
        u /= n
        for k in range(2):
            rk = B[m, k, 0] * u[0] + B[m, k, 1] * u[1] + B[m, k, 2] * u[2]
            r[m, k] = rk
            for i in range(3):
                v[i] = (B[m, k, i] - rk * u[i]) / n
            for j in range(3):                     # G = v R, the translation part of J
                J[3 + j] = v[0] * T[0, j] + v[1] * T[1, j] + v[2] * T[2, j]
            J[0] = X[m, 1] * J[5] - X[m, 2] * J[4]  # X x G, the rotation part
            J[1] = X[m, 2] * J[3] - X[m, 0] * J[5]
            J[2] = X[m, 0] * J[4] - X[m, 1] * J[3]
            for i in range(6):
                g[i] += J[i] * rk
                for j in range(6):
                    H[i, j] += J[i] * J[j]
    return r, H, g


@njit(cache=True, nogil=True, error_model="numpy")
def _solve6(H, g):
    """``H x = g`` for a 6x6 ``H`` by Gaussian elimination with partial pivoting (as LAPACK's
    gesv); ``ok`` False when a pivot vanishes."""
    A = H.copy()
    x = g.copy()
    for c in range(6):
        piv = c
        for i in range(c + 1, 6):
            if abs(A[i, c]) > abs(A[piv, c]):
                piv = i
        if not abs(A[piv, c]) > 0.0:
            return x, False
        if piv != c:
            for j in range(6):
                A[c, j], A[piv, j] = A[piv, j], A[c, j]
            x[c], x[piv] = x[piv], x[c]
        for i in range(c + 1, 6):
            f = A[i, c] / A[c, c]
            for j in range(c, 6):
                A[i, j] -= f * A[c, j]
            x[i] -= f * x[c]
    for c in range(5, -1, -1):
        for j in range(c + 1, 6):
            x[c] -= A[c, j] * x[j]
        x[c] /= A[c, c]
    return x, True


@njit(cache=True, nogil=True, error_model="numpy")
def _exp_se3_right(T, dx):
    """``T @ [exp([w]x), v; 0, 1]`` for ``dx = (w, v)`` (Rodrigues), in scalar arithmetic."""
    w0, w1, w2 = dx[0], dx[1], dx[2]
    th2 = w0 * w0 + w1 * w1 + w2 * w2
    th = np.sqrt(th2)
    if th < 1e-12:
        a, c = 1.0, 0.0
    else:
        a, c = np.sin(th) / th, (1.0 - np.cos(th)) / th2
    # exp([w]x) = I + a [w]x + c [w]x^2, with [w]x^2 = w w^T - |w|^2 I
    D = np.empty((3, 4))
    D[0, 0], D[0, 1], D[0, 2] = 1.0 + c * (w0 * w0 - th2), -a * w2 + c * w0 * w1, a * w1 + c * w0 * w2
    D[1, 0], D[1, 1], D[1, 2] = a * w2 + c * w0 * w1, 1.0 + c * (w1 * w1 - th2), -a * w0 + c * w1 * w2
    D[2, 0], D[2, 1], D[2, 2] = -a * w1 + c * w0 * w2, a * w0 + c * w1 * w2, 1.0 + c * (w2 * w2 - th2)
    D[0, 3], D[1, 3], D[2, 3] = dx[3], dx[4], dx[5]
    out = np.zeros((4, 4))
    out[3, 3] = 1.0
    for i in range(3):
        for j in range(4):
            out[i, j] = T[i, 0] * D[0, j] + T[i, 1] * D[1, j] + T[i, 2] * D[2, j] + (T[i, 3] if j == 3 else 0.0)
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _refine_kernel(T, X, B, iterations):
    T = T.copy()
    it = 0
    while True:
        r, H, g = _gauss_newton_terms(T, X, B)
        if it == iterations:
            return T, r, H
        Hr = H.copy()
        for k in range(6):
            Hr[k, k] += 1e-9
        dx, ok = _solve6(Hr, g)
        if not ok:
            return T, r, H
        dx = -dx
        T = _exp_se3_right(T, dx)
        if np.sqrt((dx * dx).sum()) < 1e-10:
            iterations = it + 1
        it += 1


def refine_bearings(T: np.ndarray, X: np.ndarray, b: np.ndarray, iterations: int = 8
                    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Gauss-Newton on tangent-plane bearing residuals; returns (T, residuals (M,2), J^T J (6,6)).

    ``r = B_b^T (R X + t) / |R X + t|``. Right perturbation ``T exp(xi)``, ``xi = (omega, v)``:
    d(RX+t)/dxi = R [-[X]x, I], so with ``G = B (I - u u^T) / n R`` (the derivative by the
    translation part) the rotation part is ``-G [X]x``, whose rows are ``X x g``
    (:func:`_gauss_newton_terms`). At most ``iterations`` steps, one more after a step under
    1e-10; compiled (:func:`_refine_kernel`).
    """
    return _refine_kernel(np.asarray(T, np.float64), np.ascontiguousarray(X, np.float64),
                          np.ascontiguousarray(_tangent_basis(b)), int(iterations))


@njit(cache=True, nogil=True)
def _three_smallest(rng, batch, m):
    """(batch, 3) samples of 3 distinct indices of ``m``: per row, the positions of the 3
    smallest of m uniforms from ``rng`` (a numpy Generator, advanced as ``rng.random((batch,
    m))`` would be), in increasing value, as the first three of each row's argsort."""
    out = np.empty((batch, 3), np.int64)
    for bi in range(batch):
        v0 = v1 = v2 = 2.0
        i0 = i1 = i2 = 0
        for j in range(m):
            r = rng.random()
            if r < v2:
                if r < v1:
                    if r < v0:
                        v2, i2, v1, i1, v0, i0 = v1, i1, v0, i0, r, j
                    else:
                        v2, i2, v1, i1 = v1, i1, r, j
                else:
                    v2, i2 = r, j
        out[bi, 0], out[bi, 1], out[bi, 2] = i0, i1, i2
    return out


@njit(cache=True, nogil=True, error_model="numpy")
def _ransac_batches(rng, X, b, done, needed, best_len, hopeless_after, hopeless_inliers,
                    cos_sample, cos_inlier):
    """RANSAC batches from sample ``done`` on, until ``needed`` samples, the hopeless stop, or a
    hypothesis with more than ``best_len`` inliers (returned, with the samples done so far, for
    the caller to take as the new best and to shorten ``needed``); an empty pose otherwise. 64
    samples first (a clean set stops there), then 256 at a time."""
    m = X.shape[0]
    none = np.zeros((0, 4, 4))
    Xs, bs = np.empty((256, 3, 3)), np.empty((256, 3, 3))
    while done < needed:
        if hopeless_after > 0 and done >= hopeless_after and best_len < hopeless_inliers:
            return done, none
        batch = min(64 if done == 0 else 256, needed - done)
        S = _three_smallest(rng, batch, m)
        done += batch
        ng = 0
        for k in range(batch):          # skip samples spread over the angle from their mean
            m0 = b[S[k, 0], 0] + b[S[k, 1], 0] + b[S[k, 2], 0]
            m1 = b[S[k, 0], 1] + b[S[k, 1], 1] + b[S[k, 2], 1]
            m2 = b[S[k, 0], 2] + b[S[k, 1], 2] + b[S[k, 2], 2]
            nrm = max(np.sqrt(m0 * m0 + m1 * m1 + m2 * m2), 1e-12)
            m0, m1, m2 = m0 / nrm, m1 / nrm, m2 / nrm
            ok = True
            for r in range(3):
                s_ = S[k, r]
                ok = ok and b[s_, 0] * m0 + b[s_, 1] * m1 + b[s_, 2] * m2 >= cos_sample
            if ok:
                for r in range(3):
                    for c in range(3):
                        Xs[ng, r, c] = X[S[k, r], c]
                        bs[ng, r, c] = b[S[k, r], c]
                ng += 1
        if ng == 0:
            continue
        hyps, _ = _p3p_kernel(Xs[:ng], bs[:ng])
        if hyps.shape[0] == 0:
            continue
        counts = _inlier_counts(hyps, X, b, cos_inlier)
        k = np.argmax(counts)
        if counts[k] > best_len:
            return done, hyps[k:k + 1].copy()
    return done, none


def pnp_ransac_bearings(X: np.ndarray, b: np.ndarray, cfg: VerifyConfig | None = None
                        ) -> tuple[np.ndarray | None, np.ndarray]:
    """RANSAC over P3P samples on bearings; returns (best 4x4 ``c_T_q`` or None, inlier indices).

    Samples are drawn and solved in batches (:func:`p3p_batch`), every solution scored on
    all matches; a sample whose bearings spread over ``max_sample_angle`` from their mean is
    skipped. Stops when the inlier ratio so far makes ``confidence`` of having drawn one clean
    sample, at most ``iterations`` samples, or after ``hopeless_after`` samples whose best pose
    has fewer than ``hopeless_inliers`` inliers (a wrong candidate's random best is 3-5). The
    batches run compiled (:func:`_ransac_batches`), handing back each new best pose."""
    cfg = cfg or VerifyConfig()
    m = len(X)
    if m < 4:
        return None, np.zeros(0, np.int64)
    X = np.ascontiguousarray(X, np.float64)
    b = np.ascontiguousarray(b, np.float64)
    rng = np.random.default_rng(cfg.seed)
    best_T, best_in = None, np.zeros(0, np.int64)
    needed, done = cfg.iterations, 0
    while True:
        done, T = _ransac_batches(rng, X, b, done, needed, len(best_in), cfg.hopeless_after,
                                  cfg.hopeless_inliers, float(np.cos(cfg.max_sample_angle)),
                                  float(np.cos(cfg.inlier_angle)))
        if not len(T):
            return best_T, best_in
        best_T, best_in = T[0], np.flatnonzero(bearing_angles(T[0], X, b) < cfg.inlier_angle)
        w = len(best_in) / m
        needed = min(cfg.iterations, int(np.ceil(np.log(1 - cfg.confidence)
                                                / np.log(max(1 - w ** 3, 1e-12)))))


def verify(query: Features, candidate: Features, cfg: VerifyConfig | None = None) -> Verification:
    """Match ``query`` against ``candidate`` and estimate ``candidate_T_query`` by PnP-RANSAC.

    With ``guided`` (default), a RANSAC pose with at least ``guided_min_seed`` inliers is used to
    match again along it (:func:`guided_matches`) and refined on those matches,
    ``guided_rounds`` times; the inlier counts and ratios then refer to the guided matches."""
    cfg = cfg or VerifyConfig()
    if cfg.query_features and len(query) > cfg.query_features:   # features come sorted by response
        query = query.subset(np.arange(cfg.query_features))
    mt = match_descriptors(query.desc, candidate.desc, cfg)
    if len(mt) < cfg.min_matches:
        return Verification(False, mt, reason=f"{len(mt)} matches < {cfg.min_matches}")
    X = query.points[mt.query].astype(np.float64)
    b = candidate.bearings[mt.candidate].astype(np.float64)
    if cfg.yaw_window > 0:       # azimuths about the vertical: in the levelled frames
        agreeing = len(yaw_consistent(query.levelled_bearings()[mt.query],
                                      candidate.levelled_bearings()[mt.candidate], cfg.yaw_window))
        if agreeing < cfg.min_yaw_support:
            return Verification(False, mt, reason=f"{agreeing} matches agree on a yaw < {cfg.min_yaw_support}")
    T, inl = pnp_ransac_bearings(X, b, cfg)
    if T is None or len(inl) < 4:
        return Verification(False, mt, inl, reason="no PnP hypothesis")
    for _ in range(2):
        T, _, _ = refine_bearings(T, X[inl], b[inl], cfg.refine_iterations)
        inl = np.flatnonzero(bearing_angles(T, X, b) < cfg.inlier_angle)
        if len(inl) < 4:
            return Verification(False, mt, inl, reason="refinement lost the inliers")
    if cfg.guided and len(inl) >= cfg.guided_min_seed:
        T, mt, X, b, inl = _guided_rounds(T, query, candidate, mt, X, b, inl, cfg)
    return _finish(T, mt, X, b, inl, cfg)


def verify_at_pose(query: Features, candidate: Features, T: np.ndarray,
                   cfg: VerifyConfig | None = None) -> Verification:
    """Verify ``candidate`` at a predicted ``candidate_T_query`` ``T``, without RANSAC: match along
    it (:func:`guided_matches`), refine on the inliers, then as :func:`verify` after RANSAC (the
    guided rounds, the same ``min_inliers`` and inlier ratio). Used for a loop's continuation:
    the previous keyframe's accepted loop and the odometry predict this one's pose
    (:func:`apps.loop_closure.detect.continuation`)."""
    cfg = cfg or VerifyConfig()
    T = np.asarray(T, np.float64)
    mt, X, b, inl = _matched_along(T, query, candidate, cfg)
    if len(inl) < max(cfg.guided_min_seed, 4):
        return Verification(False, mt, inl, reason=f"{len(inl)} matches along the predicted pose")
    T, _, _ = refine_bearings(T, X[inl], b[inl], cfg.refine_iterations)
    inl = np.flatnonzero(bearing_angles(T, X, b) < cfg.inlier_angle)
    T, mt, X, b, inl = _guided_rounds(T, query, candidate, mt, X, b, inl, cfg)
    return _finish(T, mt, X, b, inl, cfg)


def _matched_along(T, query, candidate, cfg):
    """:func:`guided_matches` along ``T``, their query points and candidate bearings, and the
    inliers at ``T``."""
    mt = guided_matches(T, query, candidate, cfg)
    X = query.points[mt.query].astype(np.float64)
    b = candidate.bearings[mt.candidate].astype(np.float64)
    return mt, X, b, np.flatnonzero(bearing_angles(T, X, b) < cfg.inlier_angle)


def _guided_rounds(T, query, candidate, mt, X, b, inl, cfg):
    """``guided_rounds`` of matching along ``T`` and refining on the inliers, kept while the
    inliers do not fall; returns (T, matches, X, b, inliers)."""
    for _ in range(cfg.guided_rounds):
        gm, Xg, bg, ig = _matched_along(T, query, candidate, cfg)
        if len(ig) < len(inl):
            break
        T, _, _ = refine_bearings(T, Xg[ig], bg[ig], cfg.refine_iterations)
        mt, X, b = gm, Xg, bg
        inl = np.flatnonzero(bearing_angles(T, X, b) < cfg.inlier_angle)
    return T, mt, X, b, inl


def _finish(T, mt, X, b, inl, cfg) -> Verification:
    """The final refinement, the covariance of the pose and the acceptance test."""
    if len(inl) < 4:
        return Verification(False, mt, inl, reason=f"{len(inl)} inliers of {len(mt)} matches")
    T, r, H = refine_bearings(T, X[inl], b[inl], cfg.refine_iterations)
    dof = max(2 * len(inl) - 6, 1)
    sigma2 = max(float((r ** 2).sum()) / dof, cfg.min_sigma_angle ** 2)
    try:
        cov = sigma2 * np.linalg.inv(H)
    except np.linalg.LinAlgError:
        cov = None
    rms = float(np.sqrt((r ** 2).sum(1).mean()))
    ok = len(inl) >= cfg.min_inliers and len(inl) >= cfg.min_inlier_ratio * len(mt) and cov is not None
    reason = "" if ok else f"{len(inl)} inliers of {len(mt)} matches"
    return Verification(ok, mt, inl, T, cov, rms, reason)
