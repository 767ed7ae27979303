"""`Scan`: one 0.1 s sweep of the sensor (DESIGN.md, "Conventions")."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class Scan:
    """One sweep in the sensor frame (REP-103: x forward, y left, z up).

    xyz: (N, 3) float32 metres. intensity: (N,) float32 raw reflectivity 0..255.
    time: (N,) float64 absolute seconds per point. stamp: float64 sweep start (seconds).
    dropped: how many invalid points (NaN/inf or zero range) the reader removed.
    """

    xyz: np.ndarray
    intensity: np.ndarray
    time: np.ndarray
    stamp: float
    dropped: int = 0
    extra: dict = field(default_factory=dict)

    def __post_init__(self):
        self.xyz = np.ascontiguousarray(self.xyz, dtype=np.float32).reshape(-1, 3)
        n = len(self.xyz)
        self.intensity = np.ascontiguousarray(self.intensity, dtype=np.float32).reshape(n)
        if self.time is None:
            self.time = np.full(n, float(self.stamp), dtype=np.float64)
        self.time = np.ascontiguousarray(self.time, dtype=np.float64).reshape(n)
        self.stamp = float(self.stamp)

    def __len__(self) -> int:
        return len(self.xyz)

    @property
    def range(self) -> np.ndarray:
        """Euclidean distance of every point to the sensor (metres)."""
        return np.linalg.norm(self.xyz, axis=1)

    def valid_mask(self) -> np.ndarray:
        """Points that are finite and not at zero range."""
        finite = np.isfinite(self.xyz).all(axis=1) & np.isfinite(self.intensity)
        return finite & (np.einsum("ij,ij->i", self.xyz, self.xyz) > 0)

    def cleaned(self) -> "Scan":
        """A copy without NaN/inf or zero-range points; the count goes to ``dropped``."""
        keep = self.valid_mask()
        if keep.all():
            return self
        return Scan(self.xyz[keep], self.intensity[keep], self.time[keep], self.stamp,
                    dropped=self.dropped + int((~keep).sum()), extra=dict(self.extra))

    def transformed(self, T: np.ndarray) -> "Scan":
        """The same points expressed through the 4x4 rigid transform ``T`` (x' = R x + t)."""
        T = np.asarray(T, dtype=np.float64)
        xyz = self.xyz.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
        return Scan(xyz.astype(np.float32), self.intensity, self.time, self.stamp,
                    self.dropped, dict(self.extra))

    @staticmethod
    def concatenate(scans: "list[Scan]") -> "Scan":
        """All points of ``scans`` in one Scan; the stamp is the newest sweep's."""
        if not scans:
            raise ValueError("no scans to concatenate")
        return Scan(np.concatenate([s.xyz for s in scans]),
                    np.concatenate([s.intensity for s in scans]),
                    np.concatenate([s.time for s in scans]),
                    max(s.stamp for s in scans),
                    dropped=sum(s.dropped for s in scans))
