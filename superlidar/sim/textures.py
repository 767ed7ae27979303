"""Surface materials for the simulator: reflectance textures sampled at the hit point.

A :class:`Material` is a float32 image of reflectance ``rho`` (at 905 nm; 1.0 = white Lambertian,
``> 1`` = retro-reflective) plus a transmission image (probability that the beam passes through:
leaves, glass) and a depth jitter (metres; leaves scatter returns through a crown's volume). A
texel is ``pixel`` metres on the surface; a texture either repeats (``wrap``: bricks, tiles,
grass) or covers one surface once (a facade, the ground map of a scene). The :class:`Atlas` packs
every material of a scene into flat arrays so that a batch of hits is shaded with a few gathers.

Reflectance values (905 nm, typical of published LiDAR/NIR tables; docs/simulator.md): asphalt
0.08-0.16, concrete 0.3-0.45, brick 0.3-0.42, white road paint 0.6-0.75, grass 0.35-0.5, leaves
0.4-0.6, bark 0.25, glass 0.05 (mostly transmitted), car paint 0.1-0.6, tyres 0.04, retro sheeting
2-5 (reported by the sensor in 151..255).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy import ndimage


@dataclass
class Material:
    name: str
    rho: np.ndarray                  # (h, w) float32 reflectance
    transmit: np.ndarray | None = None   # (h, w) float32 pass-through probability, None = 0
    pixel: float = 0.02              # metres per texel
    wrap: bool = True
    jitter: float = 0.0              # metres of extra range scatter (vegetation)
    label: str = "other"             # road | paint | wall | vegetation | ground | object | retro | ...

    def __post_init__(self):
        self.rho = np.ascontiguousarray(np.atleast_2d(self.rho), dtype=np.float32)
        if self.transmit is not None:
            t = np.asarray(self.transmit, dtype=np.float32)
            self.transmit = np.ascontiguousarray(np.broadcast_to(t, self.rho.shape), dtype=np.float32)


def uniform(name: str, rho: float, label: str = "other", transmit: float = 0.0,
            jitter: float = 0.0) -> Material:
    return Material(name, np.full((1, 1), rho, np.float32),
                    None if transmit == 0 else np.full((1, 1), transmit, np.float32),
                    pixel=1.0, wrap=True, jitter=jitter, label=label)


class Atlas:
    """All materials of a scene in flat arrays; :meth:`lookup` shades a batch of hits."""

    def __init__(self):
        self.materials: list[Material] = []
        self._index: dict[str, int] = {}
        self._packed = None

    def add(self, m: Material) -> int:
        if m.name in self._index:
            return self._index[m.name]
        self._index[m.name] = len(self.materials)
        self.materials.append(m)
        self._packed = None
        return self._index[m.name]

    def id(self, name: str) -> int:
        return self._index[name]

    def __contains__(self, name: str) -> bool:
        return name in self._index

    @property
    def labels(self) -> list[str]:
        return [m.label for m in self.materials]

    def pack(self):
        if self._packed is None:
            sizes = [m.rho.size for m in self.materials]
            off = np.concatenate([[0], np.cumsum(sizes)[:-1]]).astype(np.int64)
            rho = np.concatenate([m.rho.ravel() for m in self.materials]).astype(np.float32)
            tr = np.concatenate([(m.transmit if m.transmit is not None else np.zeros_like(m.rho)).ravel()
                                 for m in self.materials]).astype(np.float32)
            h = np.array([m.rho.shape[0] for m in self.materials], np.int64)
            w = np.array([m.rho.shape[1] for m in self.materials], np.int64)
            inv_pix = np.array([1.0 / m.pixel for m in self.materials], np.float32)
            wrap = np.array([m.wrap for m in self.materials], bool)
            jit = np.array([m.jitter for m in self.materials], np.float32)
            has_t = np.array([m.transmit is not None for m in self.materials], bool)
            self._packed = dict(off=off, rho=rho, tr=tr, h=h, w=w, inv_pix=inv_pix, wrap=wrap,
                                jitter=jit, has_t=has_t)
        return self._packed

    def lookup(self, mat: np.ndarray, u: np.ndarray, v: np.ndarray):
        """(rho, transmit) float32 of hits on material ids ``mat`` at surface coords (u, v) metres."""
        p = self.pack()
        ip = p["inv_pix"][mat]
        h, w = p["h"][mat], p["w"][mat]
        iu = np.floor(u * ip).astype(np.int64)
        iv = np.floor(v * ip).astype(np.int64)
        # wrapped textures repeat, the others clamp at their border
        wrap = p["wrap"][mat]
        iu = np.where(wrap, iu % w, np.clip(iu, 0, w - 1))
        iv = np.where(wrap, iv % h, np.clip(iv, 0, h - 1))
        flat = p["off"][mat] + iv * w + iu
        return p["rho"][flat], p["tr"][flat]


# --------------------------------------------------------------------------------------------------
# procedural generators (all seeded through the rng passed in)

def value_noise(shape, cell_px: float, rng: np.random.Generator, octaves: int = 3) -> np.ndarray:
    """Smooth noise in about [-1, 1]: bilinear-upsampled random grids, ``octaves`` scales."""
    h, w = shape
    out = np.zeros(shape, np.float32)
    amp, total = 1.0, 0.0
    cell = float(cell_px)
    for _ in range(octaves):
        gh, gw = max(2, int(np.ceil(h / cell)) + 2), max(2, int(np.ceil(w / cell)) + 2)
        g = rng.uniform(-1, 1, (gh, gw)).astype(np.float32)
        z = ndimage.zoom(g, (h / (gh - 1.0) * 1.0001, w / (gw - 1.0) * 1.0001), order=1)
        out += amp * z[:h, :w]
        total += amp
        amp *= 0.5
        cell = max(1.0, cell / 2.0)
    return out / total


def asphalt(rng, size=256, base=0.11, pixel=0.02) -> Material:
    n = value_noise((size, size), 40, rng, 3)
    grain = rng.normal(0, 1, (size, size)).astype(np.float32)
    stones = rng.random((size, size)) < 0.03
    rho = base * (1 + 0.18 * n + 0.12 * grain) + 0.08 * stones
    return Material(f"asphalt_{base:.3f}", np.clip(rho, 0.03, 0.4), pixel=pixel, label="road")


def grass_image(shape, rng) -> np.ndarray:
    n = value_noise(shape, 30, rng, 3)
    g = rng.normal(0, 1, shape).astype(np.float32)
    return np.clip(0.42 + 0.06 * n + 0.06 * g, 0.15, 0.7).astype(np.float32)


def tiles(rng, name, tile=0.3, joint=0.01, base=0.33, var=0.05, pixel=0.01, label="ground") -> Material:
    n_px = int(round(tile / pixel)) * 4
    yy, xx = np.mgrid[0:n_px, 0:n_px] * pixel
    tid = (np.floor(yy / tile) * 7 + np.floor(xx / tile)).astype(int)
    per = rng.normal(0, var, tid.max() + 1)
    rho = base + per[tid] + 0.02 * rng.normal(0, 1, tid.shape)
    j = (np.mod(xx, tile) < joint) | (np.mod(yy, tile) < joint)
    rho = np.where(j, base * 0.6, rho)
    return Material(name, np.clip(rho, 0.05, 0.9), pixel=pixel, label=label)


def bricks(rng, name, base=0.36, mortar=0.5, pixel=0.01) -> Material:
    bw, bh, mj = 0.225, 0.075, 0.01
    h_px, w_px = int(round(bh * 8 / pixel)), int(round(bw * 4 / pixel))
    yy, xx = np.mgrid[0:h_px, 0:w_px] * pixel
    course = np.floor(yy / bh).astype(int)
    xs = xx + (course % 2) * bw / 2
    col = np.floor(xs / bw).astype(int) % 4
    bid = course * 5 + col
    per = rng.normal(0, 0.04, bid.max() + 1)
    rho = base + per[bid] + 0.015 * rng.normal(0, 1, bid.shape)
    m = (np.mod(yy, bh) < mj) | (np.mod(xs, bw) < mj)
    rho = np.where(m, mortar, rho)
    return Material(name, np.clip(rho, 0.05, 0.9), pixel=pixel, label="wall")


def noisy(rng, name, base, amp=0.05, cell=20, size=128, pixel=0.02, label="other",
          transmit=0.0, jitter=0.0) -> Material:
    n = value_noise((size, size), cell, rng, 3)
    rho = np.clip(base + amp * n + 0.3 * amp * rng.normal(0, 1, (size, size)), 0.01, 5.0)
    tr = None if transmit == 0 else np.clip(transmit + 0.15 * n, 0, 0.95)
    return Material(name, rho, tr, pixel=pixel, wrap=True, jitter=jitter, label=label)


def _put(img, a, b, c, d, block):
    """Write ``block`` into ``img[a:b, c:d]`` cropped to the image (no broadcasting errors)."""
    H, W = img.shape
    a2, b2, c2, d2 = max(a, 0), min(b, H), max(c, 0), min(d, W)
    if b2 > a2 and d2 > c2:
        img[a2:b2, c2:d2] = block[a2 - a:b2 - a, c2 - c:d2 - c]


def _text_block(rng, h, w) -> np.ndarray:
    """A poster-like pattern: bands of 'letters' (small dark/bright blocks) on a background."""
    img = np.full((h, w), rng.uniform(0.5, 0.85), np.float32)
    ink = rng.uniform(0.05, 0.2)
    y = int(h * 0.08)
    while y < h * 0.9:
        lh = int(rng.integers(max(2, h // 20), max(3, h // 7)))
        x = int(w * 0.06)
        while x < w * 0.92:
            cw = int(rng.integers(max(1, lh // 3), max(2, lh)))
            if rng.random() < 0.8:
                img[y:y + lh, x:x + cw] = ink if rng.random() < 0.75 else rng.uniform(0.2, 0.5)
            x += cw + max(1, lh // 4)
            if rng.random() < 0.12:
                x += lh
        y += int(lh * rng.uniform(1.4, 2.2))
    if rng.random() < 0.5:  # a picture block
        ph, pw = int(h * rng.uniform(0.25, 0.5)), int(w * rng.uniform(0.3, 0.8))
        y0, x0 = int(rng.integers(0, max(1, h - ph))), int(rng.integers(0, max(1, w - pw)))
        img[y0:y0 + ph, x0:x0 + pw] = np.clip(0.4 + 0.35 * value_noise((ph, pw), max(2, pw / 6), rng, 2), 0.05, 0.9)
    return img


def facade(rng, name, width: float, height: float, style: str = "auto", pixel: float = 0.03,
           floors: float | None = None, door_side: bool = True) -> Material:
    """A whole building side (clamped texture, ``u`` along the wall, ``v`` up from the ground):
    a base (brick, plaster or concrete panels) with a grid of windows (glass: low rho, mostly
    transmitted; bright frames), doors and posters on the ground floor, a signage band."""
    W, H = max(2, int(np.ceil(width / pixel))), max(2, int(np.ceil(height / pixel)))
    if style == "auto":
        style = rng.choice(["brick", "plaster", "panel", "glass"], p=[0.35, 0.3, 0.2, 0.15])
    vv, uu = np.mgrid[0:H, 0:W]
    yy, xx = vv * pixel, uu * pixel
    if style == "brick":
        bw, bh, mj = 0.225, 0.075, 0.012
        course = np.floor(yy / bh).astype(np.int64)
        xs = xx + (course % 2) * bw / 2
        bid = course * 100003 + np.floor(xs / bw).astype(np.int64)
        base = rng.uniform(0.28, 0.4)
        rnd = np.random.default_rng(int(rng.integers(1 << 31)))
        per = rnd.normal(0, 0.04, 4096)
        rho = base + per[bid % 4096]
        rho = np.where((np.mod(yy, bh) < mj) | (np.mod(xs, bw) < mj), base + 0.12, rho)
    elif style == "panel":
        pw_, ph_ = rng.uniform(1.2, 2.5), rng.uniform(0.8, 1.6)
        pid = np.floor(xx / pw_).astype(np.int64) * 997 + np.floor(yy / ph_).astype(np.int64)
        base = rng.uniform(0.3, 0.5)
        rho = base + np.random.default_rng(int(rng.integers(1 << 31))).normal(0, 0.03, 4096)[pid % 4096]
        rho = np.where((np.mod(xx, pw_) < 0.02) | (np.mod(yy, ph_) < 0.02), base * 0.5, rho)
    else:
        base = rng.uniform(0.35, 0.6) if style == "plaster" else rng.uniform(0.25, 0.4)
        rho = base + 0.04 * value_noise((H, W), 1.0 / pixel, rng, 3)
    rho = rho.astype(np.float32) + 0.015 * rng.normal(0, 1, (H, W)).astype(np.float32)
    # dirt streaks near the ground
    rho *= (1 - 0.12 * np.exp(-yy / 0.4)).astype(np.float32)
    tr = np.zeros((H, W), np.float32)
    fh = floors or rng.uniform(3.0, 3.8)
    n_floors = max(1, int(height // fh))
    glass = style == "glass"
    win_w = rng.uniform(1.0, 1.8) if not glass else rng.uniform(1.2, 2.0)
    spacing = win_w + (rng.uniform(0.6, 1.8) if not glass else 0.12)
    n_win = max(0, int((width - 0.8) // spacing))
    x_start = (width - n_win * spacing) / 2 + (spacing - win_w) / 2
    frame_rho = rng.uniform(0.5, 0.8)
    glass_rho = rng.uniform(0.04, 0.08)

    def px(a):
        return int(round(a / pixel))

    for f in range(1 if door_side else 0, n_floors):
        y0 = f * fh + (0.9 if not glass else 0.15)
        y1 = f * fh + fh - (0.5 if not glass else 0.15)
        for i in range(n_win):
            if rng.random() < 0.04:
                continue
            x0 = x_start + i * spacing
            a, b, c, d = px(y0), px(y1), px(x0), px(x0 + win_w)
            rho[a:b, c:d] = frame_rho
            fr = max(1, px(0.05))
            rho[a + fr:b - fr, c + fr:d - fr] = glass_rho
            tr[a + fr:b - fr, c + fr:d - fr] = 0.6
            if not glass and rng.random() < 0.5:  # mullion
                m = (c + d) // 2
                rho[a:b, m - fr // 2 - 1:m + fr // 2 + 1] = frame_rho
                tr[a:b, m - fr // 2 - 1:m + fr // 2 + 1] = 0
            if rng.random() < 0.25:  # blinds behind the glass
                rho[a + fr:(a + b) // 2, c + fr:d - fr] = rng.uniform(0.3, 0.6)
                tr[a + fr:(a + b) // 2, c + fr:d - fr] = 0
    if door_side:
        # ground floor: doors, shop windows and posters
        x = rng.uniform(0.5, 2.0)
        while x < width - 1.5:
            kind = rng.choice(["door", "shop", "poster", "wall"], p=[0.3, 0.3, 0.25, 0.15])
            if kind == "door":
                dw = rng.uniform(0.9, 2.0)
                rho[0:px(2.2), px(x):px(x + dw)] = rng.uniform(0.15, 0.6)
                rho[0:px(2.2), px(x + dw / 2) - 1:px(x + dw / 2) + 1] = 0.1
                rho[px(0.95):px(1.05), px(x + dw * 0.8):px(x + dw * 0.88)] = 0.8   # handle
                rho[px(2.2):px(2.3), px(x - 0.1):px(x + dw + 0.1)] = frame_rho
                x += dw + rng.uniform(0.8, 2.5)
            elif kind == "shop":
                sw = min(rng.uniform(2.0, 4.5), width - x - 0.5)
                rho[px(0.5):px(2.6), px(x):px(x + sw)] = glass_rho
                tr[px(0.5):px(2.6), px(x):px(x + sw)] = 0.6
                _put(rho, px(2.7), px(3.1), px(x), px(x + sw),
                     np.clip(_text_block(rng, px(3.1) - px(2.7), px(x + sw) - px(x)), 0, 1))
                x += sw + rng.uniform(0.5, 2.0)
            elif kind == "poster":
                pw, ph = rng.uniform(0.6, 1.6), rng.uniform(0.8, 1.8)
                y0 = rng.uniform(0.6, 1.2)
                a, b, c, d = px(y0), px(y0 + ph), px(x), px(x + pw)
                _put(rho, a, b, c, d, _text_block(rng, b - a, d - c))
                x += pw + rng.uniform(0.3, 1.5)
            else:
                x += rng.uniform(1.0, 3.0)
        if rng.random() < 0.6:  # signage band
            y0 = min(height - 0.6, fh - 0.45)
            if width > 3:
                _put(rho, px(y0), px(y0 + 0.35), px(1.0), px(width - 1.0),
                     np.clip(_text_block(rng, px(y0 + 0.35) - px(y0), px(width - 1.0) - px(1.0)), 0, 1))
    # cornice / floor lines
    for f in range(1, n_floors):
        rho[px(f * fh) - 2:px(f * fh) + 2, :] = np.clip(rho[px(f * fh) - 2:px(f * fh) + 2, :] + 0.1, 0, 1)
    return Material(name, np.clip(rho, 0.01, 1.0), tr, pixel=pixel, wrap=False, label="wall")


# --------------------------------------------------------------------------------------------------
# the ground map: one clamped texture over the whole scene, painted like a plan

class GroundMap:
    """A plan of the ground (world x, y), painted region by region; becomes one :class:`Material`.

    ``paint_band`` rasterises a band along a polyline (roads, lane lines, kerb shadows); dashed
    lines use arc length. Values come from a texture function so asphalt keeps its grain."""

    def __init__(self, x0, y0, x1, y1, rng, pixel=0.04, fill="grass"):
        self.x0, self.y0, self.pixel = float(x0), float(y0), float(pixel)
        self.W = int(np.ceil((x1 - x0) / pixel))
        self.H = int(np.ceil((y1 - y0) / pixel))
        self.rng = rng
        self.label = np.zeros((self.H, self.W), np.uint8)  # 0 grass 1 road 2 paint 3 paving 4 gravel
        self.rho = np.zeros((self.H, self.W), np.float32)
        self._asphalt = (0.11 + 0.02 * value_noise((self.H, self.W), 3.0 / pixel, rng, 3)
                         ) * (1 + 0.12 * rng.normal(0, 1, (self.H, self.W)).astype(np.float32))
        self._asphalt += 0.07 * (rng.random((self.H, self.W)) < 0.02)
        if fill == "grass":
            self.rho[:] = grass_image((self.H, self.W), rng)
        elif fill == "asphalt":
            self.rho[:] = self._asphalt
            self.label[:] = 1
        elif fill == "paving":   # the paving pattern of _set, by broadcasting rows and columns
            yy = (np.arange(self.H) * pixel)[:, None]
            xx = (np.arange(self.W) * pixel)[None, :]
            t = 0.4
            row = np.floor(yy / t)
            joint = (np.mod(yy, t) < 0.015) | (np.mod(xx + 0.2 * row, t) < 0.015)
            tid = ((row * 131 + np.floor(xx / t)).astype(np.int64)) % 997
            per = np.random.default_rng(7).normal(0, 0.04, 997).astype(np.float32)
            self.rho[:] = np.where(joint, np.float32(0.32 * 0.6), np.float32(0.32) + per[tid])
            self.label[:] = 3
        elif fill == "gravel":
            self.rho[:] = 0.27 + 0.06 * rng.normal(0, 1, (self.H, self.W)).astype(np.float32)
            self.label[:] = 4
        else:
            self.rho[:] = float(fill)
            self.label[:] = 3

    LABELS = {0: "vegetation", 1: "road", 2: "paint", 3: "ground", 4: "ground"}

    def _index(self, x, y):
        ix = np.floor((np.asarray(x) - self.x0) / self.pixel).astype(np.int64)
        iy = np.floor((np.asarray(y) - self.y0) / self.pixel).astype(np.int64)
        ok = (ix >= 0) & (ix < self.W) & (iy >= 0) & (iy < self.H)
        return iy[ok], ix[ok]

    def band_points(self, polyline, half_width, offset=0.0, dash=None):
        """World (x, y) samples covering a band; ``dash=(on, period)`` in metres of arc length."""
        P = np.asarray(polyline, np.float64)[:, :2]
        seg = np.diff(P, axis=0)
        L = np.linalg.norm(seg, axis=1)
        s_cum = np.concatenate([[0], np.cumsum(L)])
        step = self.pixel * 0.5
        # on a curve the outer edge of the band is longer than the centre line: sample the
        # centre densely enough that the farthest offset still has no gaps
        heading = np.unwrap(np.arctan2(seg[:, 1], seg[:, 0]))
        kappa = np.abs(np.diff(heading)) / np.maximum(0.5 * (L[1:] + L[:-1]), 1e-9) if len(L) > 1 else np.zeros(1)
        reach = abs(offset) + half_width
        s = np.arange(0, s_cum[-1] + 1e-9, step / (1.0 + reach * float(kappa.max(initial=0.0))))
        if dash is not None:
            on, period = dash
            s = s[np.mod(s, period) < on]
        k = np.clip(np.searchsorted(s_cum, s, side="right") - 1, 0, len(L) - 1)
        f = (s - s_cum[k]) / np.maximum(L[k], 1e-9)
        c = P[k] + seg[k] * f[:, None]
        # vertex normals (as offset lines use), interpolated along each segment: no wedge gaps
        vt = np.gradient(P, axis=0)
        vt /= np.maximum(np.linalg.norm(vt, axis=1, keepdims=True), 1e-9)
        vn = np.stack([-vt[:, 1], vt[:, 0]], -1)
        nrm = vn[k] * (1 - f)[:, None] + vn[k + 1] * f[:, None]
        nrm /= np.maximum(np.linalg.norm(nrm, axis=1, keepdims=True), 1e-9)
        w = np.arange(offset - half_width, offset + half_width + 1e-9, step)
        pts = c[:, None, :] + nrm[:, None, :] * w[None, :, None]
        return pts.reshape(-1, 2)

    def paint_band(self, polyline, half_width, what="asphalt", offset=0.0, dash=None, value=None):
        pts = self.band_points(polyline, half_width, offset, dash)
        iy, ix = self._index(pts[:, 0], pts[:, 1])
        self._set(iy, ix, what, value)

    def paint_rect(self, cx, cy, lx, ly, yaw=0.0, what="asphalt", value=None):
        c, s = np.cos(yaw), np.sin(yaw)
        a = np.array([cx - c * lx / 2, cy - s * lx / 2])
        b = np.array([cx + c * lx / 2, cy + s * lx / 2])
        self.paint_band(np.stack([a, b]), ly / 2, what, value=value)

    def paint_disc(self, cx, cy, r, what="paving", value=None, r_in=0.0):
        i0, i1 = self._index(np.array([cx - r, cx + r]), np.array([cy - r, cy + r]))
        yy, xx = np.mgrid[max(0, int((cy - r - self.y0) / self.pixel)):min(self.H, int((cy + r - self.y0) / self.pixel) + 1),
                          max(0, int((cx - r - self.x0) / self.pixel)):min(self.W, int((cx + r - self.x0) / self.pixel) + 1)]
        d = np.hypot(self.x0 + (xx + 0.5) * self.pixel - cx, self.y0 + (yy + 0.5) * self.pixel - cy)
        m = (d <= r) & (d >= r_in)
        self._set(yy[m], xx[m], what, value)
        del i0, i1

    def _set(self, iy, ix, what, value):
        if what == "asphalt":
            self.rho[iy, ix] = self._asphalt[iy, ix]
            self.label[iy, ix] = 1
        elif what == "paint":
            v = 0.68 if value is None else value
            worn = 1 - 0.25 * np.clip(value_noise((1, 1), 1, self.rng, 1)[0, 0] + 0.5, 0, 1)
            self.rho[iy, ix] = v * worn * (1 + 0.08 * self.rng.normal(0, 1, len(iy)))
            self.label[iy, ix] = 2
        elif what == "grass":
            self.rho[iy, ix] = 0.42 + 0.07 * self.rng.normal(0, 1, len(iy))
            self.label[iy, ix] = 0
        elif what in ("paving", "gravel"):
            base = (0.32 if what == "paving" else 0.27) if value is None else value
            yy, xx = iy * self.pixel, ix * self.pixel
            if what == "paving":
                t = 0.4
                joint = (np.mod(yy, t) < 0.015) | (np.mod(xx + 0.2 * np.floor(yy / t), t) < 0.015)
                tid = (np.floor(yy / t) * 131 + np.floor(xx / t)).astype(np.int64) % 997
                per = np.random.default_rng(7).normal(0, 0.04, 997)
                self.rho[iy, ix] = np.where(joint, base * 0.6, base + per[tid])
            else:
                self.rho[iy, ix] = base + 0.06 * self.rng.normal(0, 1, len(iy))
            self.label[iy, ix] = 3 if what == "paving" else 4
        else:
            self.rho[iy, ix] = float(value)

    def material(self, name="ground") -> Material:
        return Material(name, np.clip(self.rho, 0.01, 1.0), pixel=self.pixel, wrap=False, label="ground")
