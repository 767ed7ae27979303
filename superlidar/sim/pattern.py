"""Scan patterns: the directions a Livox sensor fires, and when.

:meth:`ScanPattern.mid360` is a model of the Livox MID-360 built from the 100-row excerpt of the
official scan-mode table (``shared/data/real/livox_mid360_pattern_excerpt``) and the datasheet:

* 200,000 points/s: row ``i`` fires at ``t_i = i / 200000`` s; the four lasers fire in turn
  (laser ``b = i mod 4``), so one 0.1 s sweep has 20,000 points.
* A rotor turns the four-beam fan in azimuth at ``F_ROT`` rev/s: ``A(t) = A0 - 360 F_ROT t`` deg.
* The fan is a line of four beams with offsets ``O_B`` (deg) from its centre; an image-rotating
  optic turns that line at ``F_LINE`` rev/s, ``phi(t) = PHI0 + 2 pi F_LINE t``, so beam ``b`` sits at
  elevation ``E(t) - o_b cos(phi)`` and azimuth ``A(t) - o_b sin(phi) / cos(el) + AZ_B b``.
* The fan centre nods in elevation, ``E(t) = E_MID + E_AMP cos(2 pi F_NOD t)``, with ``E_MID`` and
  ``E_AMP`` set so that the beams span exactly -7 .. +52 deg.

``A0, F_ROT, PHI0, F_LINE, O_B, AZ_B, F_NOD`` were fitted (scipy least squares) to the excerpt's
100 rows: RMS residual 0.066 deg, max 0.22 deg (``tests/test_sim_pattern.py`` checks the first 100
rows against the file). The excerpt is 0.5 ms long, so the nod frequency (the only part that matters
beyond a few ms) is an extrapolation: it is set near the fitted 14.6 Hz, at an irrational
ratio with the rotor (``F_ROT / F_NOD = 12 + golden ratio``) so that the three motions never lock and
the pattern never repeats: the panorama fills up with integration time (docs/simulator.md, Fig. 2).

:meth:`ScanPattern.from_file` reads a recorded/official table instead: the Mid-40/Mid-70 ``.npy``
files (``(N, 2)`` azimuth, elevation in radians) or the Livox scan-mode CSV
(``Time/s,Azimuth/deg,Zenith/deg``; the time column may be a 1-based row index). A table repeats
after its last row (as the sensors' own simulators do).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from superlidar.errors import InputError

MID360_RATE = 200_000.0          # points per second
F_ROT = 175.10                   # rotor, rev/s (fit: 175.105)
F_LINE = 104.96                  # beam-line rotation, rev/s (fit: 104.96)
GOLDEN = (1.0 + 5 ** 0.5) / 2.0
F_NOD = F_ROT / (12.0 + GOLDEN)  # 12.86 Hz (fit: 14.6 Hz, poorly constrained by 0.5 ms of data)
A0_DEG = 268.246
PHI0 = 3.2473                    # rad
O_B_DEG = np.array([4.3802, 1.54542, -1.17778, -3.75834])
AZ_B_DEG = 0.78082               # azimuth step between consecutive lasers
FOV_UP, FOV_DOWN = 52.0, -7.0
_HALF = float(np.abs(O_B_DEG).max())
E_MID = (FOV_UP + FOV_DOWN) / 2.0
E_AMP = (FOV_UP - FOV_DOWN) / 2.0 - _HALF


def mid360_directions(index: np.ndarray, rate: float = MID360_RATE, time_offset: float = 0.0):
    """(azimuth_rad, elevation_rad) of MID-360 model rows ``index`` (0-based, int64)."""
    i = np.asarray(index, dtype=np.int64)
    t = i / rate + time_offset
    b = (i & 3).astype(np.intp)
    o = np.deg2rad(O_B_DEG).astype(np.float32)[b]
    # phases in float64 (t can be hours), trigonometry in float32 (0.1 urad is plenty)
    two_pi = np.float32(2 * np.pi)
    ph_line = np.mod(t * F_LINE, 1.0).astype(np.float32)
    ph_nod = np.mod(t * F_NOD, 1.0).astype(np.float32)
    phi = np.float32(PHI0) + two_pi * ph_line
    E = np.float32(np.deg2rad(E_MID)) + np.float32(np.deg2rad(E_AMP)) * np.cos(two_pi * ph_nod)
    el = E - o * np.cos(phi)
    base = np.mod(np.deg2rad(A0_DEG) / (2 * np.pi) - t * F_ROT, 1.0).astype(np.float32) * two_pi
    az = base - o * np.sin(phi) / np.cos(el) + np.float32(np.deg2rad(AZ_B_DEG)) * b.astype(np.float32)
    az = np.mod(az + np.float32(np.pi), two_pi) - np.float32(np.pi)
    return az, el


@dataclass
class ScanPattern:
    """A firing pattern: ``rays(t0, t1)`` gives the directions fired in ``[t0, t1)``.

    Either analytic (``kind == "mid360"``) or a table of directions (``azimuth``/``elevation``
    in radians, one row per firing at ``points_per_second``), repeated after its end.
    Directions are in the sensor frame (x forward, y left, z up): azimuth from +x toward +y,
    elevation up from the xy plane.
    """

    points_per_second: float = MID360_RATE
    kind: str = "mid360"
    name: str = "Livox MID-360 (model)"
    azimuth: np.ndarray | None = None
    elevation: np.ndarray | None = None
    time_offset: float = 0.0
    fov_deg: tuple = (FOV_DOWN, FOV_UP)
    _cache: dict = field(default_factory=dict, repr=False, compare=False)

    # --- constructors -------------------------------------------------------------------------
    @classmethod
    def mid360(cls, seed: int = 0) -> "ScanPattern":
        """The MID-360 model. ``seed=0`` starts at the official table's first row; other seeds start
        at another (seeded, random) instant of the never-repeating pattern."""
        off = 0.0 if seed == 0 else float(np.random.default_rng(seed).uniform(0.0, 3600.0))
        return cls(points_per_second=MID360_RATE, kind="mid360", time_offset=off)

    @classmethod
    def from_file(cls, path, points_per_second: float | None = None) -> "ScanPattern":
        """Load a Livox pattern table: ``.npy`` (N, 2) azimuth, elevation in radians (Mid-40/70
        files), or the scan-mode ``.csv`` (``Time/s,Azimuth/deg,Zenith/deg``).

        ``points_per_second`` defaults to 100,000 for ``.npy`` tables (the Mid-40/70 spec) and, for
        CSV, to the rate implied by a time column in seconds or 200,000 when it is a row index."""
        path = Path(path)
        if not path.is_file():
            raise InputError(f"pattern file not found: {path}")
        name = path.stem
        if path.suffix.lower() == ".npy":
            try:
                arr = np.load(path)
            except (ValueError, OSError) as exc:
                raise InputError(f"cannot read pattern {path}: {exc}") from None
            if arr.ndim != 2 or arr.shape[1] < 2 or len(arr) == 0:
                raise InputError(f"pattern {path}: expected (N, 2) azimuth/elevation, got {arr.shape}")
            az, el = arr[:, 0].astype(np.float64), arr[:, 1].astype(np.float64)
            pps = points_per_second or 100_000.0
        elif path.suffix.lower() in (".csv", ".txt"):
            try:
                with open(path) as f:
                    header = f.readline().strip().lower().replace(" ", "")
                arr = np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)
            except (ValueError, OSError) as exc:
                raise InputError(f"cannot read pattern {path}: {exc}") from None
            if "azimuth" not in header or "zenith" not in header or arr.shape[1] < 3:
                raise InputError(f"pattern {path}: expected header 'Time/s,Azimuth/deg,Zenith/deg'")
            tcol = arr[:, 0]
            az = np.deg2rad(arr[:, 1])
            el = np.deg2rad(90.0 - arr[:, 2])
            is_index = np.allclose(tcol, np.round(tcol)) and (len(tcol) < 2 or np.all(np.diff(tcol) == 1))
            if points_per_second:
                pps = float(points_per_second)
            elif not is_index and len(tcol) > 1 and np.all(np.diff(tcol) > 0):
                pps = float((len(tcol) - 1) / (tcol[-1] - tcol[0]))
            else:
                pps = MID360_RATE
        else:
            raise InputError(f"pattern {path}: unknown format (use .npy or a Livox scan-mode .csv)")
        az = np.mod(az + np.pi, 2 * np.pi) - np.pi
        fov = (float(np.degrees(el.min())), float(np.degrees(el.max())))
        return cls(points_per_second=float(pps), kind="table", name=name, azimuth=az,
                   elevation=el, fov_deg=fov)

    # --- queries --------------------------------------------------------------------------------
    def index_range(self, t0: float, t1: float) -> tuple[int, int]:
        """Row indices ``[i0, i1)`` fired in ``[t0, t1)``."""
        r = self.points_per_second
        i0 = int(np.ceil(t0 * r - 1e-6))
        i1 = int(np.ceil(t1 * r - 1e-6))
        return i0, max(i0, i1)

    def directions(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(azimuth, elevation) in radians of rows ``index``."""
        index = np.asarray(index, dtype=np.int64)
        if self.kind == "mid360":
            return mid360_directions(index, self.points_per_second, self.time_offset)
        n = len(self.azimuth)
        k = np.mod(index, n)
        return self.azimuth[k], self.elevation[k]

    def rays(self, t0: float, t1: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(azimuth_rad, elevation_rad, time_s)`` of the rays fired in ``[t0, t1)``."""
        i0, i1 = self.index_range(t0, t1)
        idx = np.arange(i0, i1, dtype=np.int64)
        az, el = self.directions(idx)
        return az, el, idx / self.points_per_second

    def unit_vectors(self, az: np.ndarray, el: np.ndarray) -> np.ndarray:
        """(N, 3) float32 unit sensor-frame directions."""
        az = np.asarray(az, np.float32)
        el = np.asarray(el, np.float32)
        out = np.empty((len(az), 3), np.float32)
        ce = np.cos(el)
        out[:, 0] = ce * np.cos(az)
        out[:, 1] = ce * np.sin(az)
        out[:, 2] = np.sin(el)
        return out

    def points_per_sweep(self, duration: float = 0.1) -> float:
        return self.points_per_second * duration
