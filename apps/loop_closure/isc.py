"""Intensity Scan Context (ISC; Wang et al., ICRA 2020), reimplemented from the paper's description.

Descriptor: the points (ground-filtered to ``z_min <= z <= z_max``) binned in polar cells,
``ring = floor(rho / ring_step)``, ``sector = floor((pi + atan2(y, x)) / sector_step)``, each cell
holding the **maximum** raw intensity (0..255) of its points; 20 rings x 60 sectors over 40 m (the
values iscloam actually runs with).

Similarity, two stages:
1. geometric: for every column shift, the share of cells whose occupancy agrees (both occupied or
   both empty; iscloam compares uint8 cells against ``true``/``false``, which only counts cells equal
   to exactly 1; we use occupancy ``> 0``, the paper's intent); best shift; gate ``> 0.67``;
2. intensity: for shifts within +-10 sectors of the geometric one,
   ``1 - sum |a - b| / (rings * sectors * 255)``, maximised; gate ``> 0.91`` (iscloam's;
the loop detector's acceptance threshold is chosen on val drives instead:
``evaluation.loop_thresholds``). The score used for ranking and the threshold sweep is the
intensity similarity (0 when the geometric gate fails).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class ISCConfig:
    """Defaults: iscloam's on KITTI (HDL-64E 1.73 m above the road, 120 m reach): ``z_min = -0.9``
    drops the ground and everything lower than 0.83 m above it; the 40 m radius is a third of the
    sensor's reach. :func:`~apps.loop_closure.sensor.baseline_configs` keeps both for another
    mount and sensor: on the MID-360 robot mount of ``bench loops`` (0.45 m, 70 m) the band is
    ``0.38 <= z <= 31.28`` m (0.83 m above the ground and up) and the radius 23.3 m; KITTI's
    -0.9 m there would keep the ground (at -0.45 m) in every cell near the robot."""

    rings: int = 20
    sectors: int = 60
    max_dist: float = 40.0
    z_min: float = -0.9
    z_max: float = 30.0
    geometry_threshold: float = 0.67
    search_width: int = 10


class ISC:
    """``describe(xyz, intensity) -> (rings, sectors) float32``; ``similarity(a, b) -> (score, shift)``."""

    name = "isc"

    def __init__(self, config: ISCConfig | None = None):
        self.config = config or ISCConfig()

    def describe(self, xyz: np.ndarray, intensity: np.ndarray) -> np.ndarray:
        c = self.config
        xyz = np.asarray(xyz, float)
        inten = np.asarray(intensity, float)
        rho = np.hypot(xyz[:, 0], xyz[:, 1])
        keep = (rho < c.max_dist) & (xyz[:, 2] >= c.z_min) & (xyz[:, 2] <= c.z_max) & (rho > 0)
        ring = np.floor(rho[keep] / (c.max_dist / c.rings)).astype(np.int64)
        theta = np.pi + np.arctan2(xyz[keep, 1], xyz[keep, 0])
        sector = np.minimum(np.floor(theta / (2 * np.pi / c.sectors)).astype(np.int64), c.sectors - 1)
        out = np.zeros(c.rings * c.sectors, np.float32)
        # max intensity per cell; +1 so that a zero-intensity return still marks the cell occupied
        np.maximum.at(out, ring * c.sectors + sector, np.clip(inten[keep], 0, 255).astype(np.float32) + 1.0)
        return out.reshape(c.rings, c.sectors)

    def similarity(self, a: np.ndarray, b: np.ndarray) -> tuple[float, int]:
        c = self.config
        S = a.shape[1]
        shifts = np.arange(S)
        idx = (np.arange(S)[None, :] - shifts[:, None]) % S          # b rolled by k
        br = b[:, idx].transpose(1, 0, 2)                              # (S, R, S)
        occ_a = a > 0
        geo = ((br > 0) == occ_a[None]).mean(axis=(1, 2))
        k0 = int(np.argmax(geo))
        if geo[k0] <= c.geometry_threshold:
            return 0.0, k0
        near = (k0 + np.arange(-c.search_width, c.search_width)) % S
        ia = np.maximum(a - 1, 0)[None]
        ib = np.maximum(br[near] - 1, 0)
        inten = 1.0 - np.abs(ia - ib).sum(axis=(1, 2)) / (a.size * 255.0)
        j = int(np.argmax(inten))
        return float(inten[j]), int(near[j])

