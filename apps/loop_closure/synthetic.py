"""A textured box room rendered exactly into panoramas: test data with a known answer.

Every panorama pixel's ray (``PanoramicProjection.pixel_bearings``) is intersected analytically
with the inside of an axis-aligned box; the hit point's reflectance comes from a texture of random
grey tiles at two scales (a hash of the tile index), so the picture has corners everywhere and no
two places look alike. Used by the loop-closure tests (a known relative pose between two renders)
and by ``bench loops --synthetic`` when the simulator is not wanted.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from superlidar.projection import PanoramicProjection


def _hash01(ix: np.ndarray, iy: np.ndarray, seed: int) -> np.ndarray:
    """Deterministic pseudo-random value in [0, 1) per integer cell (vectorised integer hash)."""
    h = (ix.astype(np.int64) * 73856093) ^ (iy.astype(np.int64) * 19349663) ^ (seed * 83492791)
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & 0xFFFF).astype(np.float64) / 65536.0


@dataclass
class BoxRoom:
    """Room ``[xmin, xmax] x [ymin, ymax] x [zmin, zmax]`` (metres) with textured faces."""

    lo: tuple = (-6.0, -4.0, -0.8)
    hi: tuple = (6.0, 4.0, 2.4)
    seed: int = 0
    tile: float = 0.3

    def reflectance(self, p: np.ndarray, face: np.ndarray) -> np.ndarray:
        """Texture in [0.05, 0.95] at world points ``p`` (N,3) on face ids ``face`` (axis 0..2)."""
        # in-face coordinates: the two axes other than the face normal
        a = np.where(face == 0, p[:, 1], p[:, 0])
        b = np.where(face == 2, p[:, 1], p[:, 2])
        s = self.seed * 7 + face
        t1 = _hash01(np.floor(a / self.tile), np.floor(b / self.tile), s)
        t2 = _hash01(np.floor(a / (2.7 * self.tile)), np.floor(b / (2.7 * self.tile)), s + 101)
        return 0.05 + 0.9 * (0.55 * t1 + 0.45 * t2)

    def cast(self, origin: np.ndarray, dirs: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Range (M,) and reflectance (M,) of world rays ``origin + t dirs`` (unit dirs) from inside."""
        o = np.asarray(origin, dtype=np.float64)
        lo, hi = np.asarray(self.lo), np.asarray(self.hi)
        with np.errstate(divide="ignore", invalid="ignore"):
            t_axes = np.where(dirs > 0, (hi - o) / dirs, np.where(dirs < 0, (lo - o) / dirs, np.inf))
        face = np.argmin(t_axes, axis=1)
        t = t_axes[np.arange(len(dirs)), face]
        return t, self.reflectance(o + dirs * t[:, None], face)

    def render(self, world_T_sensor: np.ndarray, projection: PanoramicProjection | None = None,
               noise: float = 0.0, rng: np.random.Generator | None = None):
        """(intensity [0,1], depth m) panoramas seen from ``world_T_sensor`` (must be inside)."""
        proj = projection or PanoramicProjection()
        T = np.asarray(world_T_sensor, dtype=np.float64)
        t, refl = self.cast(T[:3, 3], proj.pixel_bearings().reshape(-1, 3) @ T[:3, :3].T)
        if noise > 0:
            rng = rng or np.random.default_rng(0)
            t = t + rng.normal(0, noise, len(t))
        return (refl.reshape(proj.shape).astype(np.float32), t.reshape(proj.shape).astype(np.float32))

    def sweep(self, world_T_sensor: np.ndarray, stamp: float, n: int = 20000, seed: int = 0,
              fov_deg: tuple = (-7.0, 52.0), range_noise: float = 0.01):
        """A :class:`~superlidar.scan.Scan` of ``n`` random rays in the MID-360's field of view
        (a stand-in for its non-repeating pattern), raw intensity = 255 x reflectance."""
        from superlidar.scan import Scan

        rng = np.random.default_rng(seed)
        az = rng.uniform(-np.pi, np.pi, n)
        s0, s1 = np.sin(np.radians(fov_deg[0])), np.sin(np.radians(fov_deg[1]))
        el = np.arcsin(rng.uniform(s0, s1, n))
        d = np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)
        T = np.asarray(world_T_sensor, dtype=np.float64)
        t, refl = self.cast(T[:3, 3], d @ T[:3, :3].T)
        t = t + rng.normal(0, range_noise, n)
        # all rays at one pose: no per-point time (odometry then does not deskew)
        return Scan((d * t[:, None]).astype(np.float32), (255.0 * refl).astype(np.float32), None, stamp)

    def points(self, world_T_sensor: np.ndarray, projection: PanoramicProjection | None = None,
               stride: int = 2) -> tuple[np.ndarray, np.ndarray]:
        """Sensor-frame points (M,3) and raw 0..255 intensity of a subsampled render (for ISC/IRIS)."""
        proj = projection or PanoramicProjection()
        inten, depth = self.render(world_T_sensor, proj)
        xyz = proj.backproject(depth)[::stride, ::stride].reshape(-1, 3)
        return xyz, inten[::stride, ::stride].reshape(-1) * 255.0


def pose(x: float, y: float, z: float = 0.0, yaw_deg: float = 0.0, roll_deg: float = 0.0,
         pitch_deg: float = 0.0) -> np.ndarray:
    """4x4 pose from a position and ZYX Euler angles in degrees."""
    from scipy.spatial.transform import Rotation

    T = np.eye(4)
    T[:3, :3] = Rotation.from_euler("ZYX", [yaw_deg, pitch_deg, roll_deg], degrees=True).as_matrix()
    T[:3, 3] = (x, y, z)
    return T


def loop_drive(half_x: float = 8.0, half_y: float = 4.0, speed: float = 0.73, laps: int = 2,
               rate: float = 10.0, corner: float = 1.5) -> tuple[np.ndarray, np.ndarray]:
    """(stamps, poses) of laps around a rounded rectangle centred at the origin, heading along it."""
    # waypoints on the rectangle with rounded corners (quarter circles of radius ``corner``)
    pts = []
    cx, cy = half_x - corner, half_y - corner
    for (px, py, a0) in [(cx, cy, 0), (-cx, cy, 90), (-cx, -cy, 180), (cx, -cy, 270)]:
        for a in np.radians(np.linspace(a0, a0 + 90, 10)):
            pts.append((px + corner * np.cos(a), py + corner * np.sin(a)))
    pts = np.array(pts + [pts[0]])
    seg = np.linalg.norm(np.diff(pts, axis=0), axis=1)
    s_knots = np.r_[0, np.cumsum(seg)]
    length = s_knots[-1] * laps
    t = np.arange(0, length / speed, 1.0 / rate)
    s = np.mod(t * speed, s_knots[-1])
    x = np.interp(s, s_knots, pts[:, 0])
    y = np.interp(s, s_knots, pts[:, 1])
    ds = 0.05
    s2 = np.mod(s + ds, s_knots[-1])
    yaw = np.degrees(np.arctan2(np.interp(s2, s_knots, pts[:, 1]) - y, np.interp(s2, s_knots, pts[:, 0]) - x))
    return t, np.array([pose(a, b, 0.0, c) for a, b, c in zip(x, y, yaw)])
