"""Point-to-point ICP (Besl and McKay 1992) for the relative pose of a descriptor-only loop.

ISC / IRIS / Scan Context give a place and a yaw (their best column shift), not a 6-DoF pose;
iscloam verifies and measures its loops by registering the clouds. We do the same with a plain
point-to-point ICP (closed-form Kabsch step per iteration, nearest neighbours by a k-d tree),
started at the descriptor's yaw, so every method's loops can enter the same pose graph.
"""

from __future__ import annotations

import numpy as np


def voxel_downsample(xyz: np.ndarray, voxel: float = 0.25) -> np.ndarray:
    """One point (the first) per occupied voxel."""
    xyz = np.asarray(xyz, dtype=np.float64)
    if len(xyz) == 0:
        return xyz
    key = np.floor(xyz / voxel).astype(np.int64)
    _, first = np.unique(key, axis=0, return_index=True)
    return xyz[np.sort(first)]


def kabsch(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rigid T minimising |dst - T src|^2: 4x4 for point sets (n, 3), (K, 4, 4) for batches
    (K, n, 3) (the P3P solutions of a RANSAC batch)."""
    ms, md = src.mean(-2, keepdims=True), dst.mean(-2, keepdims=True)
    U, _, Vt = np.linalg.svd(np.swapaxes(dst - md, -1, -2) @ (src - ms))
    U[..., :, 2] *= np.sign(np.linalg.det(U @ Vt))[..., None]      # R = U diag(1, 1, det) Vt
    R = U @ Vt
    T = np.zeros(src.shape[:-2] + (4, 4))
    T[..., 3, 3] = 1.0
    T[..., :3, :3] = R
    T[..., :3, 3] = md[..., 0, :] - (R @ ms[..., 0, :, None])[..., 0]
    return T


def yaw_pose(yaw_rad: float) -> np.ndarray:
    c, s = np.cos(yaw_rad), np.sin(yaw_rad)
    T = np.eye(4)
    T[:2, :2] = [[c, -s], [s, c]]
    return T


def icp(src: np.ndarray, dst: np.ndarray, T0: np.ndarray | None = None, iterations: int = 30,
        max_dist: tuple = (2.0, 1.0, 0.5, 0.3), workers: int = -1) -> tuple[np.ndarray, float, float]:
    """``dst_T_src`` by point-to-point ICP; returns (T, inlier RMSE m, inlier fraction).

    ``max_dist``: the correspondence gate, tightened in stages over the iterations. ``workers``:
    threads of the nearest-neighbour search (-1: every core; the result does not depend on it),
    which is most of the time.
    """
    from scipy.spatial import cKDTree

    src = np.asarray(src, float)
    dst = np.asarray(dst, float)
    T = np.eye(4) if T0 is None else np.asarray(T0, float).copy()
    if len(src) < 10 or len(dst) < 10:
        return T, float("inf"), 0.0
    tree = cKDTree(dst)
    per = max(1, iterations // len(max_dist))
    rmse, frac = float("inf"), 0.0
    for gate in max_dist:
        for _ in range(per):
            p = src @ T[:3, :3].T + T[:3, 3]
            d, j = tree.query(p, distance_upper_bound=gate, workers=workers)
            ok = np.isfinite(d)
            if ok.sum() < 10:
                return T, float("inf"), float(ok.mean())
            dT = kabsch(p[ok], dst[j[ok]])
            T = dT @ T
            rmse, frac = float(np.sqrt(np.mean(d[ok] ** 2))), float(ok.mean())
            if np.linalg.norm(dT[:3, 3]) < 1e-4 and abs(np.trace(dT[:3, :3]) - 3) < 1e-8:
                break
    return T, rmse, frac
