"""ORB features on a 360 deg intensity panorama (Shan et al. 2021, Sec. III-B, on our dense images).

The panorama is turned into an 8-bit image by a robust contrast stretch (the 1st..99th percentile
of the pixels with a return mapped to 0..255, as Shan et al. "normalise to 0-255"), reduced by
``downsample`` (area average; 2 by default: a 690 x 120 image, about the OS1-128's 1024 x 128 of
the paper), padded circularly by ``pad`` columns on both sides so that corners and descriptors near
the seam see their true neighbours, and ORB runs on it (OpenCV, ``nfeatures``, ``scale_factor``
1.2, 8 levels, as in the paper).

Why ``downsample`` 2 and no CLAHE: on 5-sweep fused, densified MID-360 panoramas the finest scale
is fill texture (the blobs between the sparse returns), not the scene, so full-resolution corners
repeat poorly between two passes of a place, and CLAHE amplifies that texture.

Keypoints in the padding are dropped (each one also appears unpadded), and so are those
whose pixel has no depth return (the paper: "keypoints without a depth return dropped"), because
PnP needs a 3D point or a bearing for each. The result carries, per keypoint, its pixel, its unit
bearing in the sensor frame and its 3D point back-projected from the (dense) depth image.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numba import njit

from superlidar.projection import PanoramicProjection


@dataclass
class OrbConfig:
    """ORB parameters (documented defaults; Shan et al. use 1.2 / 8 levels, 500-2500 features)."""

    nfeatures: int = 1000
    scale_factor: float = 1.2
    nlevels: int = 8
    edge_threshold: int = 19
    patch_size: int = 19
    fast_threshold: int = 10
    pad: int = 48                # circular padding (columns) on each side of the panorama
    min_depth: float = 0.3       # keypoints with less depth than this have "no return"
    max_depth: float = 80.0
    clahe: bool = False          # local contrast equalisation before ORB (amplifies fill texture)
    downsample: int = 2          # ORB on the panorama reduced by this factor (area average)


@dataclass
class Features:
    """ORB features of one panorama: ``uv`` (N,2) float pixel (col, row), ``desc`` (N,32) uint8,
    ``bearings`` (N,3) unit sensor-frame rays, ``points`` (N,3) sensor-frame 3D points (bearing x
    depth), ``response`` (N,) corner scores, ``octave`` (N,) pyramid levels; ``level`` (3,3), when
    the panorama was projected levelled, the rotation from the sensor frame to that frame
    (:func:`apps.loop_closure.keyframes.level_rotation`; None: the sensor frame itself)."""

    uv: np.ndarray
    desc: np.ndarray
    bearings: np.ndarray
    points: np.ndarray
    response: np.ndarray
    octave: np.ndarray
    level: np.ndarray | None = None

    def __len__(self) -> int:
        return len(self.desc)

    def subset(self, idx: np.ndarray) -> "Features":
        return Features(self.uv[idx], self.desc[idx], self.bearings[idx], self.points[idx],
                        self.response[idx], self.octave[idx], self.level)

    def levelled_bearings(self) -> np.ndarray:
        """The bearings in the levelled frame (the sensor frame's where there is none)."""
        return self.bearings if self.level is None else self.bearings @ np.asarray(self.level).T


@njit(cache=True, nogil=True)
def _order_statistics(img, valid, ranks):
    """The values of ``ranks`` (0-based, ascending order) among ``img[valid]`` (flat float32,
    non-negative) and their count, in two passes: a histogram of the floats' high 16 bits (for
    non-negative floats the bit patterns sort as the values do), then only the bins that hold
    the ranks are collected and sorted. Count -1: a negative or NaN value (not handled here)."""
    bits = img.view(np.uint32)
    hist = np.zeros(65536, np.int64)
    n = 0
    for i in range(bits.size):
        if valid[i]:
            b = bits[i]
            if b >> 31 or b > 0x7F800000:      # negative, -0.0 or NaN
                return np.zeros(len(ranks), np.float32), -1
            hist[b >> 16] += 1
            n += 1
    out = np.zeros(len(ranks), np.float32)
    if n == 0:
        return out, 0
    cum = np.cumsum(hist)
    binof = np.empty(len(ranks), np.int64)
    for r in range(len(ranks)):
        binof[r] = np.searchsorted(cum, min(ranks[r], n - 1), side="right")
    bins = np.unique(binof)
    slot = np.full(65536, -1, np.int64)
    off = np.zeros(len(bins) + 1, np.int64)
    for s in range(len(bins)):
        slot[bins[s]] = s
        off[s + 1] = off[s] + hist[bins[s]]
    vals = np.empty(off[-1], np.uint32)
    fill = off[:-1].copy()
    for i in range(bits.size):
        if valid[i]:
            s = slot[bits[i] >> 16]
            if s >= 0:
                vals[fill[s]] = bits[i]
                fill[s] += 1
    for s in range(len(bins)):
        vals[off[s]:off[s + 1]].sort()
    fv = vals.view(np.float32)
    for r in range(len(ranks)):
        k = binof[r]
        out[r] = fv[off[slot[k]] + min(ranks[r], n - 1) - (cum[k] - hist[k])]
    return out, n


def percentiles(img: np.ndarray, valid: np.ndarray, q=(1.0, 99.0)) -> np.ndarray:
    """``np.percentile(img[valid], q)`` bit for bit (its default linear interpolation), without
    copying and partitioning the pixels: 1.2 against 7.1 ms on a 1380 x 240 panorama (ad hoc,
    2-core EPYC). Falls back to numpy for negative or NaN values."""
    img = np.ascontiguousarray(img, np.float32).ravel()
    valid = np.ascontiguousarray(valid, np.bool_).ravel()
    qs = np.asarray(q, np.float64) / 100
    n = int(np.count_nonzero(valid))
    if n == 0:
        raise ValueError("percentiles of no valid pixel")
    vi = (n - 1) * qs                      # numpy's "linear" (Hyndman & Fan type 7) positions
    prev = np.floor(vi)
    ranks = np.concatenate([prev, prev + 1]).astype(np.int64)
    vals, count = _order_statistics(img, valid, ranks)
    if count < 0:
        return np.percentile(img[valid], q)
    a, b = vals[:len(qs)], vals[len(qs):]
    t = vi - prev
    diff = b - a                           # as numpy's _lerp: float32 difference, float64 result
    return np.where(t >= 0.5, b - diff * (1 - t), a + diff * t)


@njit(cache=True, nogil=True)
def _stretch(img, valid, lo, hi):
    """uint8 of ((img - lo) / (hi - lo)).clip(0, 1) * 255 in float64 where valid, else 0."""
    out = np.zeros(img.shape, np.uint8)
    span = hi - lo
    for i in range(img.size):
        if valid[i]:
            v = (np.float64(img[i]) - lo) / span
            v = 0.0 if v < 0.0 else (1.0 if v > 1.0 else v)
            out[i] = np.uint8(v * 255.0)
    return out


def to_uint8(intensity: np.ndarray, valid: np.ndarray | None = None, clahe: bool = True) -> np.ndarray:
    """Contrast-stretch a [0,1] intensity image to uint8 (1st..99th percentile of valid pixels)."""
    import cv2

    img = np.ascontiguousarray(intensity, dtype=np.float32)
    valid = img > 0 if valid is None else np.ascontiguousarray(valid, dtype=np.bool_)
    if np.count_nonzero(valid) < 16:
        return np.zeros(img.shape, np.uint8)
    lo, hi = percentiles(img, valid, (1.0, 99.0))
    hi = max(hi, lo + 1e-6)
    out = _stretch(img.ravel(), valid.ravel(), float(lo), float(hi)).reshape(img.shape)
    if clahe:
        out = cv2.createCLAHE(clipLimit=2.0, tileGridSize=(4, 16)).apply(out)
        out[~valid] = 0
    return out


class OrbExtractor:
    """ORB on a wrapped panorama; ``extract(intensity, depth) -> Features``."""

    def __init__(self, config: OrbConfig | None = None, projection: PanoramicProjection | None = None):
        import cv2

        self.config = config or OrbConfig()
        self.projection = projection or PanoramicProjection()
        c = self.config
        w = self.projection.width // max(1, int(c.downsample))
        self._orb = cv2.ORB.create(nfeatures=int(c.nfeatures * (1 + 2 * c.pad / w)),
                                   scaleFactor=c.scale_factor, nlevels=c.nlevels,
                                   edgeThreshold=c.edge_threshold, patchSize=c.patch_size,
                                   fastThreshold=c.fast_threshold)
        to_uint8(np.linspace(0, 1, 64, dtype=np.float32).reshape(4, 16), clahe=False)   # compiled
        # now (or loaded from Numba's cache), so that no keyframe's ORB time includes it

    def extract(self, intensity: np.ndarray, depth: np.ndarray) -> Features:
        """ORB features of a panorama (intensity [0,1], depth metres, both (H, W))."""
        import cv2

        c = self.config
        depth = np.asarray(depth, dtype=np.float32)
        valid = (depth > c.min_depth) & (depth < c.max_depth)
        img = to_uint8(intensity, valid | (np.asarray(intensity) > 0), c.clahe)
        H, W = img.shape
        s = max(1, int(c.downsample))
        if s > 1:
            img = cv2.resize(img, (W // s, H // s), interpolation=cv2.INTER_AREA)
        h, w = img.shape
        p = c.pad
        padded = np.concatenate([img[:, w - p:], img, img[:, :p]], axis=1)
        kps, desc = self._orb.detectAndCompute(padded, None)
        if desc is None or not kps:
            return _empty()
        pt = cv2.KeyPoint_convert(kps).astype(np.float64)      # the float32 positions
        resp = np.array([k.response for k in kps], dtype=np.float32)
        octv = np.array([k.octave for k in kps], dtype=np.int32)
        u = pt[:, 0] - p
        keep = (u >= 0) & (u < w)
        # continuous full-resolution coordinates (OpenCV puts a pixel's centre at its integer index;
        # reduced pixel i covers full-resolution [i s, (i + 1) s))
        U, V = (u[keep] + 0.5) * s, (pt[keep, 1] + 0.5) * s
        desc, resp, octv = desc[keep], resp[keep], octv[keep]
        r = np.clip(np.floor(V).astype(np.int64), 0, H - 1)
        cc = np.clip(np.floor(U).astype(np.int64), 0, W - 1)
        d = depth[r, cc]
        has = (d > c.min_depth) & (d < c.max_depth)
        order = np.flatnonzero(has)[np.argsort(-resp[has], kind="stable")][: c.nfeatures]
        U, V, d = U[order], V[order], d[order].astype(np.float64)
        bear = self.projection.bearings(V, U)
        return Features(np.stack([U - 0.5, V - 0.5], 1).astype(np.float32),
                        np.ascontiguousarray(desc[order]), bear, bear * d[:, None], resp[order],
                        octv[order])


def _empty() -> Features:
    return Features(np.zeros((0, 2), np.float32), np.zeros((0, 32), np.uint8), np.zeros((0, 3)),
                    np.zeros((0, 3)), np.zeros(0, np.float32), np.zeros(0, np.int32))
