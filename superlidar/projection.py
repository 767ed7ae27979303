"""The paper's two projections (Sec. III-A, "Ground Truth Generation") and their inverses.

* :class:`PanoramicProjection`: spherical panorama, ``theta = atan2(y, x)``,
  ``phi = atan2(z, sqrt(x^2 + y^2))``, ``col = floor((-theta + 180 deg) / 360 deg * W)``,
  ``row = floor((phi_max - phi) / (phi_max - phi_min) * H)``; 1380 x 240 by default.
* :class:`VirtualCameraRig`: four virtual cameras (front, left, back, right) of 240 x 480 and
  90 deg horizontal field of view; in a view's frame ``col = floor(-f_x y / x + c_x)``,
  ``row = floor(H - 1 - (atan2(z, x) - phi_min) / (phi_max - phi_min) * H)`` (paper Eq. 1-2).

Both build images with a z-buffer: when several points fall in one pixel the nearest one wins,
for intensity and depth alike. Intensity comes in raw (0..255) and is stored divided by 255; depth
is the range (Euclidean distance to the sensor) in metres; 0 means "no return" in both.

Both can turn pixels back into sensor-frame bearings and a depth image back into 3D points, taking
each pixel's centre (``row + 0.5``, ``col + 0.5``) as the ray it stands for.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass
class Projection:
    """Images made by one projection: float32 (H, W) ``intensity`` in [0, 1], ``depth`` in metres
    and int64 ``index`` of the point that won each pixel (-1 where empty)."""

    intensity: np.ndarray
    depth: np.ndarray
    index: np.ndarray

    @property
    def mask(self) -> np.ndarray:
        """Pixels that hold a return."""
        return self.index >= 0

    @property
    def coverage(self) -> float:
        """Share of pixels that hold a return."""
        return float(self.mask.mean())


def zbuffer(rows: np.ndarray, cols: np.ndarray, depth: np.ndarray, intensity: np.ndarray,
            height: int, width: int, point_index: np.ndarray | None = None) -> Projection:
    """Rasterise points already mapped to in-image pixels; the nearest point wins each pixel.

    Ties in depth go to the lower point index, so the result never depends on sort details.
    """
    n_pix = height * width
    index_img = np.full(n_pix, -1, dtype=np.int64)
    depth_img = np.zeros(n_pix, dtype=np.float32)
    inten_img = np.zeros(n_pix, dtype=np.float32)
    if point_index is None:
        point_index = np.arange(len(depth), dtype=np.int64)
    n = len(depth)
    if n:
        pix = rows.astype(np.int64) * width + cols.astype(np.int64)
        depth = np.asarray(depth, dtype=np.float32)
        # pass 1: the largest inverse depth (= nearest point) of every pixel; pass 2: among the
        # points at that depth, the first one (ties go to the lower index). Two O(N) scatters
        # into zero-initialised buffers, no sort.
        inv_depth = np.float32(1.0) / depth
        nearest = np.zeros(n_pix, dtype=np.float32)
        np.maximum.at(nearest, pix, inv_depth)
        at_nearest = np.flatnonzero(inv_depth == nearest[pix])
        rank = np.zeros(n_pix, dtype=np.int32)          # n - local position of the winner
        np.maximum.at(rank, pix[at_nearest], (n - at_nearest).astype(np.int32))
        hit = np.flatnonzero(rank)
        win = n - rank[hit].astype(np.int64)
        index_img[hit] = point_index[win]
        depth_img[hit] = depth[win]
        inten_img[hit] = intensity[win] / np.float32(255.0)
    shape = (height, width)
    return Projection(inten_img.reshape(shape), depth_img.reshape(shape), index_img.reshape(shape))


MIN_RANGE = 0.1
"""Metres: nearer returns are no return (the MID-360's blind zone, datasheet range 0.1 m..)."""

_F32_MAX = float(np.finfo(np.float32).max)


def _as_points(xyz, intensity) -> tuple[np.ndarray, np.ndarray]:
    """``(xyz (N, 3) float64, intensity (N,) float32)``, or ValueError: xyz must be (N, 3) and
    finite, intensity (N,), finite and within the raw 0..255."""
    xyz = np.asarray(xyz)
    if xyz.ndim != 2 or xyz.shape[1] != 3:
        raise ValueError(f"xyz must be an (N, 3) array of points, not shape {xyz.shape}")
    if xyz.dtype.kind not in "fiub":
        raise ValueError(f"xyz must be numeric, not {xyz.dtype}")
    xyz = xyz.astype(np.float64, copy=False)
    if not np.isfinite(xyz).all():
        raise ValueError(f"xyz holds {int((~np.isfinite(xyz).all(axis=1)).sum())} non-finite "
                         "point(s) (NaN/inf); drop them first (Scan.cleaned)")
    if intensity is None:
        return xyz, np.zeros(len(xyz), dtype=np.float32)
    intensity = np.asarray(intensity)
    if intensity.shape != (len(xyz),):
        raise ValueError(f"intensity must have shape ({len(xyz)},) like xyz, not {intensity.shape}")
    if intensity.dtype.kind not in "fiub":
        raise ValueError(f"intensity must be numeric, not {intensity.dtype}")
    wide = intensity.astype(np.float64, copy=False)
    bad = ~(np.isfinite(wide) & (wide >= 0) & (wide <= 255))
    if bad.any():
        raise ValueError(f"intensity must be finite raw reflectivity in 0..255; "
                         f"{int(bad.sum())} value(s) are not (e.g. {float(wide[bad][0])!r})")
    return xyz, intensity.astype(np.float32)


def _returns(rng: np.ndarray, max_range: float | None = None) -> np.ndarray:
    """Points that count as returns: range at least :data:`MIN_RANGE` (and below ``max_range``),
    finite as float32 depth."""
    keep = (rng >= MIN_RANGE) & (rng <= _F32_MAX)
    if max_range is not None:
        keep &= rng < max_range
    return keep


def _check_fov(width, height, fov_up_deg, fov_down_deg) -> None:
    for name, v in (("width", width), ("height", height)):
        if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
            raise ValueError(f"{name} must be a positive integer, not {v!r}")
    if not (np.isfinite(fov_up_deg) and np.isfinite(fov_down_deg)
            and -90.0 <= fov_down_deg < fov_up_deg <= 90.0):
        raise ValueError(f"vertical field of view must satisfy -90 <= fov_down < fov_up <= 90 "
                         f"(deg), not {fov_down_deg!r}..{fov_up_deg!r}")


@dataclass
class PanoramicProjection:
    """Spherical panorama of the full 360 deg (paper Sec. III-A); defaults are the MID-360's."""

    width: int = 1380
    height: int = 240
    fov_up_deg: float = 52.0
    fov_down_deg: float = -7.0
    max_range: float | None = None
    clamp_rows: bool = False
    """Put points above/below the vertical field of view in the first/last row instead of
    dropping them (what OverlapNet and RangeNet++ do; off for the paper's projection)."""

    def __post_init__(self):
        _check_fov(self.width, self.height, self.fov_up_deg, self.fov_down_deg)
        if self.max_range is not None and not (np.isfinite(self.max_range) and self.max_range > 0):
            raise ValueError(f"max_range must be a positive finite number or None, "
                             f"not {self.max_range!r}")

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    @property
    def _phi(self) -> tuple[float, float]:
        return np.deg2rad(self.fov_down_deg), np.deg2rad(self.fov_up_deg)

    def pixel_coords(self, xyz: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Continuous (row, col) of each point; ``floor`` of them is the paper's pixel.

        Column is taken modulo W, so the azimuth wraps (theta = -180 deg is column 0, like +180).
        """
        xyz = np.asarray(xyz, dtype=np.float64).reshape(-1, 3)
        phi_min, phi_max = self._phi
        theta = np.arctan2(xyz[:, 1], xyz[:, 0])
        phi = np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1]))
        col = np.mod((np.pi - theta) / (2 * np.pi) * self.width, self.width)
        row = (phi_max - phi) / (phi_max - phi_min) * self.height
        return row, col

    def project(self, xyz: np.ndarray, intensity: np.ndarray | None = None) -> Projection:
        """Project sensor-frame points (intensity raw 0..255) to a panorama with a z-buffer.

        ValueError on non-finite or wrongly shaped input; points nearer than :data:`MIN_RANGE`
        are no return."""
        xyz, intensity = _as_points(xyz, intensity)
        rng = np.linalg.norm(xyz, axis=1)
        row, col = self.pixel_coords(xyz)
        r, c = np.floor(row).astype(np.int64), np.floor(col).astype(np.int64)
        if self.clamp_rows:
            r = np.clip(r, 0, self.height - 1)
        keep = _returns(rng, self.max_range) & (r >= 0) & (r < self.height) & (c >= 0) \
            & (c < self.width)
        idx = np.flatnonzero(keep)
        return zbuffer(r[idx], c[idx], rng[idx].astype(np.float32), intensity[idx],
                       self.height, self.width, idx)

    def bearings(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Unit sensor-frame directions of continuous pixel coordinates (row, col); a pixel's
        centre is (r + 0.5, c + 0.5)."""
        phi_min, phi_max = self._phi
        theta = np.pi - np.asarray(cols, dtype=np.float64) / self.width * 2 * np.pi
        phi = phi_max - np.asarray(rows, dtype=np.float64) / self.height * (phi_max - phi_min)
        return np.stack([np.cos(phi) * np.cos(theta), np.cos(phi) * np.sin(theta), np.sin(phi)], -1)

    def pixel_bearings(self) -> np.ndarray:
        """(H, W, 3) unit direction of every pixel centre."""
        r, c = np.meshgrid(np.arange(self.height) + 0.5, np.arange(self.width) + 0.5, indexing="ij")
        return self.bearings(r, c)

    def backproject(self, depth: np.ndarray) -> np.ndarray:
        """(H, W, 3) sensor-frame points of a depth image (zeros where depth is 0)."""
        depth = np.asarray(depth, dtype=np.float64)
        return (self.pixel_bearings() * depth[..., None]).astype(np.float32)


def _rot_z(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _rot_y(a: float) -> np.ndarray:
    c, s = np.cos(a), np.sin(a)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


VIEW_NAMES = {0: "front", 90: "left", 180: "back", 270: "right"}


@dataclass
class VirtualCameraRig:
    """Four pinhole-like virtual cameras around the sensor (paper Sec. III-A, Eq. 1-2).

    A view with yaw ``a`` sees the points rotated by ``-a`` about z. ``pitch_deg`` tilts every view
    down by that angle about its own y axis (a sensor mounted pitched forward sees the road close
    with ``pitch_deg > 0``). The vertical axis follows the paper: rows are linear in the elevation
    ``atan2(z, x)`` over ``[fov_down, fov_up]``, the horizontal axis is a pinhole of ``hfov_deg``.
    """

    width: int = 480
    height: int = 240
    hfov_deg: float = 90.0
    yaws_deg: tuple = (0, 90, 180, 270)
    fov_up_deg: float = 52.0
    fov_down_deg: float = -7.0
    pitch_deg: float = 0.0

    def __post_init__(self):
        _check_fov(self.width, self.height, self.fov_up_deg, self.fov_down_deg)
        if not (np.isfinite(self.hfov_deg) and 0 < self.hfov_deg < 180):
            raise ValueError(f"hfov_deg must lie in (0, 180), not {self.hfov_deg!r}")
        if not (np.isfinite(self.pitch_deg) and -90 < self.pitch_deg < 90):
            raise ValueError(f"pitch_deg must be finite and within (-90, 90), not {self.pitch_deg!r}")
        yaws = np.asarray(self.yaws_deg, dtype=np.float64)
        if yaws.ndim != 1 or not len(yaws) or not np.isfinite(yaws).all():
            raise ValueError(f"yaws_deg must be finite angles, not {self.yaws_deg!r}")

    @property
    def names(self) -> list[str]:
        return [VIEW_NAMES.get(int(round(y)) % 360, f"yaw{int(round(y))}") for y in self.yaws_deg]

    @property
    def shape(self) -> tuple[int, int]:
        return (self.height, self.width)

    @property
    def fx(self) -> float:
        return self.width / (2.0 * np.tan(np.deg2rad(self.hfov_deg) / 2.0))

    @property
    def cx(self) -> float:
        return self.width / 2.0

    def sensor_R_view(self, name: str) -> np.ndarray:
        """Rotation taking view-frame vectors to the sensor frame."""
        yaw = self.yaws_deg[self.names.index(name)]
        return _rot_z(np.deg2rad(yaw)) @ _rot_y(np.deg2rad(self.pitch_deg))

    def pixel_coords(self, xyz: np.ndarray, name: str) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Continuous (row, col) of sensor-frame points in one view, and the x > 0 mask."""
        p = np.asarray(xyz, dtype=np.float64).reshape(-1, 3) @ self.sensor_R_view(name)
        phi_min, phi_max = np.deg2rad(self.fov_down_deg), np.deg2rad(self.fov_up_deg)
        ahead = p[:, 0] > 0
        x = np.where(ahead, p[:, 0], 1.0)
        col = -self.fx * p[:, 1] / x + self.cx
        row = self.height - 1 - (np.arctan2(p[:, 2], x) - phi_min) / (phi_max - phi_min) * self.height
        return row, col, ahead

    def project_view(self, xyz: np.ndarray, intensity: np.ndarray | None, name: str) -> Projection:
        """Project sensor-frame points to view ``name`` (checks as :meth:`project`)."""
        xyz, intensity = _as_points(xyz, intensity)
        # cheap pre-selection: in front of the view and inside its horizontal field of view
        # (|y| < x tan(hfov / 2), with a margin); the exact pixel test follows on those only
        p = xyz @ self.sensor_R_view(name)
        half = np.tan(np.deg2rad(self.hfov_deg) / 2.0) * 1.01 + 1e-9
        idx = np.flatnonzero((p[:, 0] > 0) & (np.abs(p[:, 1]) < p[:, 0] * half))
        row, col, ahead = self.pixel_coords(xyz[idx], name)
        with np.errstate(invalid="ignore"):
            r, c = np.floor(row), np.floor(col)
        keep = ahead & (r >= 0) & (r < self.height) & (c >= 0) & (c < self.width)
        rng = np.linalg.norm(xyz[idx], axis=1)
        keep &= _returns(rng)
        idx, rng = idx[keep], rng[keep]
        return zbuffer(r[keep].astype(np.int64), c[keep].astype(np.int64), rng.astype(np.float32),
                       intensity[idx], self.height, self.width, idx)

    def project(self, xyz: np.ndarray, intensity: np.ndarray | None = None) -> dict[str, Projection]:
        """Project sensor-frame points to every view: ``{"front": Projection, ...}``.

        ValueError on non-finite or wrongly shaped input; points nearer than :data:`MIN_RANGE`
        are no return."""
        xyz, intensity = _as_points(xyz, intensity)
        return {name: self.project_view(xyz, intensity, name) for name in self.names}

    def bearings(self, rows: np.ndarray, cols: np.ndarray, name: str) -> np.ndarray:
        """Unit sensor-frame directions of continuous pixel coordinates in view ``name``."""
        phi_min, phi_max = np.deg2rad(self.fov_down_deg), np.deg2rad(self.fov_up_deg)
        rows = np.asarray(rows, dtype=np.float64)
        cols = np.asarray(cols, dtype=np.float64)
        phi = phi_min + (self.height - 1 - rows) / self.height * (phi_max - phi_min)
        d = np.stack([np.ones_like(rows), -(cols - self.cx) / self.fx, np.tan(phi)], -1)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        return d @ self.sensor_R_view(name).T

    def pixel_bearings(self, name: str) -> np.ndarray:
        r, c = np.meshgrid(np.arange(self.height) + 0.5, np.arange(self.width) + 0.5, indexing="ij")
        return self.bearings(r, c, name)

    def backproject(self, depth: np.ndarray, name: str) -> np.ndarray:
        """(H, W, 3) sensor-frame points of view ``name``'s depth image (zeros where empty)."""
        depth = np.asarray(depth, dtype=np.float64)
        return (self.pixel_bearings(name) * depth[..., None]).astype(np.float32)
