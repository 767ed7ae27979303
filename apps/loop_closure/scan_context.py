"""Scan Context (Kim and Kim, IROS 2018), the geometry-only reference, from the paper.

Descriptor: 20 rings x 60 sectors over ``max_radius`` (80 m), each cell the **maximum height**
``z + lidar_height`` of its points (0 when empty). Ring key = mean of each ring (rotation
invariant). Distance: for every column shift, ``1 - mean`` of the cosine similarities of the
columns non-empty in both; minimised over shifts. Similarity = 1 - distance.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class SCConfig:
    """Defaults: Scan Context's on KITTI (HDL-64E 1.73 m above the road, 120 m reach):
    ``lidar_height`` = 2 m puts a cell's value at its height above the ground plus 0.27 m (so a
    ground-only cell is not empty); 80 m, two thirds of the reach.
    :func:`~apps.loop_closure.sensor.baseline_configs` keeps both for another mount and sensor:
    on the MID-360 robot mount of ``bench loops`` (0.45 m, 70 m) ``lidar_height`` = 0.72 m (KITTI's
    2 m would lift every cell by 1.28 m, a constant that dilutes the cosine of the columns) and
    46.7 m."""

    rings: int = 20
    sectors: int = 60
    max_radius: float = 80.0
    lidar_height: float = 2.0


class ScanContext:
    """``describe(xyz, intensity=None) -> (rings, sectors)``; ``similarity(a, b) -> (score, shift)``."""

    name = "sc"

    def __init__(self, config: SCConfig | None = None):
        self.config = config or SCConfig()

    def describe(self, xyz: np.ndarray, intensity: np.ndarray | None = None) -> np.ndarray:
        c = self.config
        xyz = np.asarray(xyz, float)
        rho = np.hypot(xyz[:, 0], xyz[:, 1])
        keep = (rho < c.max_radius) & (rho > 0)
        ring = np.clip(np.ceil(rho[keep] / c.max_radius * c.rings), 1, c.rings).astype(np.int64) - 1
        theta = np.mod(np.degrees(np.arctan2(xyz[keep, 1], xyz[keep, 0])), 360.0)
        sector = np.clip(np.ceil(theta / 360.0 * c.sectors), 1, c.sectors).astype(np.int64) - 1
        out = np.zeros(c.rings * c.sectors, np.float32)
        np.maximum.at(out, ring * c.sectors + sector, np.maximum(xyz[keep, 2] + c.lidar_height, 0))
        return out.reshape(c.rings, c.sectors)

    def similarity(self, a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
        S = a.shape[1]
        idx = (np.arange(S)[None, :] - np.arange(S)[:, None]) % S
        br = b[:, idx].transpose(1, 0, 2)                 # (S, R, S): b rolled by each shift
        na = np.linalg.norm(a, axis=0)                    # (S,)
        nb = np.linalg.norm(br, axis=1)                   # (S, S)
        dot = (a[None] * br).sum(1)                       # (S, S)
        both = (na[None] > 0) & (nb > 0)
        cos = np.where(both, dot / np.maximum(na[None] * nb, 1e-12), 0.0)
        cnt = both.sum(1)
        dist = np.where(cnt > 0, 1.0 - cos.sum(1) / np.maximum(cnt, 1), 1.0)
        k = int(np.argmin(dist))
        return float(1.0 - dist[k]), k
