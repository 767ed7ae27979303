"""Procedural, seeded urban scenes for the simulator (the kinds of the paper's dataset).

A :class:`Scene` is one static trimesh plus moving :class:`Agent` meshes. Every face carries a
material (an entry of the scene's :class:`~superlidar.sim.textures.Atlas`) and a texture frame
(origin, u axis, v axis), so the reflectance of a hit is read from the material's texture at the
hit point: asphalt grain and painted lane markings come from the ground map (no geometry for
paint), facades have bricks, windows, doors and posters. Scenes also give the lane polylines
(world frame, street-like scenes) and a ``drive_path`` of (x, y) waypoints on free ground.

``make_scene("street", seed=3)`` builds a kind with a seed; ``make_scene("street_4lane_curved")``
builds one of the 20 :data:`DEFAULT_SCENES`. ``make_world(name_or_kind, world)`` draws a fresh
layout of that scene's kind from the world seed ``world`` (the plan's sizes, counts and places as
well as the objects; ``world=None`` is ``make_scene`` exactly). The ground is the plane z = 0.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import trimesh

from superlidar.errors import InputError
from superlidar.sim import textures as tx

# --------------------------------------------------------------------------------------------------
# geometry parts with texture frames


@dataclass
class Part:
    """Triangles with per-face material id and texture frame (local coordinates)."""
    vertices: np.ndarray  # (V, 3)
    faces: np.ndarray     # (F, 3)
    material: np.ndarray  # (F,)
    origin: np.ndarray    # (F, 3)
    u: np.ndarray         # (F, 3)
    v: np.ndarray         # (F, 3)


def _auto_frames(vertices, faces):
    tri = vertices[faces]
    n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-12)
    horiz = np.abs(n[:, 2]) > 0.9
    z = np.array([0.0, 0.0, 1.0])
    u = np.cross(z, n)
    u_norm = np.linalg.norm(u, axis=1, keepdims=True)
    u = np.where(horiz[:, None], [1.0, 0.0, 0.0], u / np.maximum(u_norm, 1e-12))
    v = np.where(horiz[:, None], [0.0, 1.0, 0.0], np.cross(n, u))
    return np.zeros_like(n), u, v


class Builder:
    """Collects parts; ``quad``/``box`` carry explicit frames, ``mesh`` uses automatic ones."""

    def __init__(self, atlas: tx.Atlas):
        self.atlas = atlas
        self.parts: list[Part] = []

    def mesh(self, m: trimesh.Trimesh, material: int, face_material=None):
        V = np.asarray(m.vertices, np.float64)
        F = np.asarray(m.faces, np.int64)
        o, u, v = _auto_frames(V, F)
        mat = np.full(len(F), material, np.int32) if face_material is None else np.asarray(face_material, np.int32)
        self.parts.append(Part(V, F, mat, o, u, v))

    def quad(self, p0, p1, p2, p3, material: int, origin=None, u=None, v=None):
        """Quad p0-p1-p2-p3 (counter-clockwise seen from the front). Frame: origin p0,
        u along p0->p1, v along p0->p3 unless given."""
        P = np.array([p0, p1, p2, p3], np.float64)
        o = P[0] if origin is None else np.asarray(origin, np.float64)
        uu = P[1] - P[0] if u is None else np.asarray(u, np.float64)
        vv = P[3] - P[0] if v is None else np.asarray(v, np.float64)
        uu = uu / np.linalg.norm(uu)
        vv = vv - uu * (vv @ uu)
        vv = vv / np.linalg.norm(vv)
        F = np.array([[0, 1, 2], [0, 2, 3]])
        self.parts.append(Part(P, F, np.full(2, material, np.int32), np.tile(o, (2, 1)),
                               np.tile(uu, (2, 1)), np.tile(vv, (2, 1))))

    def box(self, center, size, yaw=0.0, material=0, side_materials=None, top=None, bottom=False,
            world_top=True):
        """An oriented box on its centre. ``side_materials``: 4 ids (+x, +y, -x, -y faces in the box
        frame) whose texture u runs along the side seen from outside and v up from its base."""
        cx, cy, cz = center
        lx, ly, lz = size
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        hx, hy, hz = lx / 2, ly / 2, lz / 2
        loc = np.array([[-hx, -hy, -hz], [hx, -hy, -hz], [hx, hy, -hz], [-hx, hy, -hz],
                        [-hx, -hy, hz], [hx, -hy, hz], [hx, hy, hz], [-hx, hy, hz]])
        W = loc @ R.T + np.array([cx, cy, cz])
        sm = side_materials or [material] * 4
        # sides, counter-clockwise seen from outside, starting bottom-left
        self.quad(W[1], W[2], W[6], W[5], sm[0])  # +x
        self.quad(W[2], W[3], W[7], W[6], sm[1])  # +y
        self.quad(W[3], W[0], W[4], W[7], sm[2])  # -x
        self.quad(W[0], W[1], W[5], W[4], sm[3])  # -y
        tm = material if top is None else top
        if world_top:
            self.quad(W[4], W[5], W[6], W[7], tm, origin=np.zeros(3), u=[1, 0, 0], v=[0, 1, 0])
        else:
            self.quad(W[4], W[5], W[6], W[7], tm)
        if bottom:
            self.quad(W[0], W[3], W[2], W[1], material)

    def build(self):
        if not self.parts:
            raise ValueError("empty scene")
        offs = np.cumsum([0] + [len(p.vertices) for p in self.parts[:-1]])
        V = np.concatenate([p.vertices for p in self.parts])
        F = np.concatenate([p.faces + o for p, o in zip(self.parts, offs)])
        mesh = trimesh.Trimesh(V, F, process=False)
        cat = lambda a: np.concatenate([getattr(p, a) for p in self.parts])  # noqa: E731
        return mesh, cat("material").astype(np.int32), cat("origin"), cat("u"), cat("v")


# --------------------------------------------------------------------------------------------------
# agents


@dataclass
class Agent:
    """A rigid moving object: ``mesh`` in its own frame (x forward, z up, base at z = 0), driven
    along ``path`` ((K, 2) world waypoints) at ``speed`` m/s, ping-pong or looped."""

    kind: str
    mesh: trimesh.Trimesh
    material: np.ndarray
    origin: np.ndarray
    u: np.ndarray
    v: np.ndarray
    path: np.ndarray
    speed: float
    t_offset: float = 0.0
    loop: bool = False
    _cum: np.ndarray | None = field(default=None, repr=False)

    def __post_init__(self):
        P = np.asarray(self.path, np.float64)
        if self.loop:
            P = np.vstack([P, P[:1]])
        self.path = P
        self._cum = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
        c = np.asarray(self.mesh.vertices)
        self.radius = float(np.linalg.norm(c, axis=1).max())
        self.face_normals = np.asarray(self.mesh.face_normals, np.float64)

    def planar(self, t):
        """(x, y, yaw, z) of the agent at times ``t`` (vectorised; the fast form of poses)."""
        t = np.atleast_1d(np.asarray(t, np.float64))
        L = self._cum[-1]
        s = self.speed * (t - self.t_offset)
        if self.loop:
            s = np.mod(s, L)
            back = np.zeros_like(s, dtype=bool)
        else:
            s = np.mod(s, 2 * L)
            back = s > L
            s = np.where(back, 2 * L - s, s)
        k = np.clip(np.searchsorted(self._cum, s, side="right") - 1, 0, len(self._cum) - 2)
        seg = self.path[k + 1] - self.path[k]
        ln = np.maximum(self._cum[k + 1] - self._cum[k], 1e-9)
        f = (s - self._cum[k]) / ln
        x = self.path[k, 0] + seg[:, 0] * f
        y = self.path[k, 1] + seg[:, 1] * f
        yaw = np.arctan2(seg[:, 1], seg[:, 0]) + np.where(back, np.pi, 0.0)
        z = 0.02 * np.abs(np.sin(2 * np.pi * 1.8 * t)) if self.kind == "pedestrian" else np.zeros_like(t)
        return x, y, yaw, z

    def to_local(self, t, points=None, dirs=None):
        """World points/directions at times ``t`` expressed in the agent frame."""
        x, y, yaw, z = self.planar(t)
        c, s = np.cos(yaw), np.sin(yaw)
        out = []
        if points is not None:
            dx, dy = points[:, 0] - x, points[:, 1] - y
            out.append(np.stack([c * dx + s * dy, -s * dx + c * dy, points[:, 2] - z], -1))
        if dirs is not None:
            out.append(np.stack([c * dirs[:, 0] + s * dirs[:, 1], -s * dirs[:, 0] + c * dirs[:, 1],
                                 dirs[:, 2]], -1))
        return out

    def dirs_to_world(self, t, dirs):
        _, _, yaw, _ = self.planar(t)
        c, s = np.cos(yaw), np.sin(yaw)
        return np.stack([c * dirs[:, 0] - s * dirs[:, 1], s * dirs[:, 0] + c * dirs[:, 1], dirs[:, 2]], -1)

    def poses(self, t) -> np.ndarray:
        """(N, 4, 4) world_T_agent at times ``t`` (vectorised; built from :meth:`planar`)."""
        x, y, yaw, z = self.planar(t)
        T = np.zeros((len(x), 4, 4))
        c, s_ = np.cos(yaw), np.sin(yaw)
        T[:, 0, 0], T[:, 0, 1], T[:, 1, 0], T[:, 1, 1] = c, -s_, s_, c
        T[:, 2, 2] = T[:, 3, 3] = 1.0
        T[:, 0, 3], T[:, 1, 3], T[:, 2, 3] = x, y, z    # z: a pedestrian's little gait bob
        return T

    def at(self, t: float) -> np.ndarray:
        """world_T_agent (4x4) at time ``t``."""
        return self.poses(np.array([t]))[0]


# --------------------------------------------------------------------------------------------------
# the scene


@dataclass
class Scene:
    name: str
    kind: str
    seed: int
    mesh: trimesh.Trimesh
    face_material: np.ndarray
    face_origin: np.ndarray
    face_u: np.ndarray
    face_v: np.ndarray
    atlas: tx.Atlas
    agents: list = field(default_factory=list)
    lanes: list = field(default_factory=list)
    lane_styles: list = field(default_factory=list)
    drive_path: list = field(default_factory=list)
    ground_label: np.ndarray | None = None
    ground_origin: tuple = (0.0, 0.0)
    ground_pixel: float = 0.04
    indoor: bool = False
    world: int | None = None    # the world seed of a fresh layout (None: the fixed plan)
    ground_height: object = None   # callable (x, y) -> z of ground above z = 0 (a ramp), or None

    @property
    def spec(self) -> dict:
        """What rebuilds this scene exactly: ``scene_from_spec(scene.spec)``."""
        return {"name": self.name, "kind": self.kind, "seed": int(self.seed),
                "world": None if self.world is None else int(self.world)}

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) min/max corner of the static mesh."""
        return np.asarray(self.mesh.bounds)

    @property
    def face_normals(self) -> np.ndarray:
        return np.asarray(self.mesh.face_normals)

    @property
    def n_faces(self) -> int:
        return len(self.mesh.faces) + sum(len(a.mesh.faces) for a in self.agents)

    def surface(self, mat, origin, u, v, points):
        """(rho, transmit, jitter) of hits at ``points`` (in the faces' own frame)."""
        d = points - origin
        uu = np.einsum("ij,ij->i", d, u)
        vv = np.einsum("ij,ij->i", d, v)
        rho, tr = self.atlas.lookup(mat, uu, vv)
        return rho, tr, self.atlas.pack()["jitter"][mat]

    def reflectance(self, face: np.ndarray, points: np.ndarray) -> np.ndarray:
        """True reflectance of the static mesh at world ``points`` on faces ``face``."""
        face = np.asarray(face, np.int64)
        return self.surface(self.face_material[face], self.face_origin[face], self.face_u[face],
                            self.face_v[face], np.asarray(points, np.float64))[0]

    def semantic(self, mat: np.ndarray, points: np.ndarray) -> np.ndarray:
        """Class names per hit (road, paint, wall, vegetation, ground, object, retro, ...)."""
        labels = np.array(self.atlas.labels, dtype=object)[mat]
        if self.ground_label is not None and "ground" in self.atlas:
            g = mat == self.atlas.id("ground")
            if g.any():
                ix = np.clip(((points[g, 0] - self.ground_origin[0]) / self.ground_pixel).astype(int), 0,
                             self.ground_label.shape[1] - 1)
                iy = np.clip(((points[g, 1] - self.ground_origin[1]) / self.ground_pixel).astype(int), 0,
                             self.ground_label.shape[0] - 1)
                names = np.array([tx.GroundMap.LABELS[k] for k in range(5)], dtype=object)
                labels[g] = names[self.ground_label[iy, ix]]
        return labels


# --------------------------------------------------------------------------------------------------
# scene assembly helpers


class Layout:
    """The constants of a kind's plan (sizes, counts, places): today's values for the fixed
    scenes (:data:`FIXED`), or drawn afresh from a world seed (:func:`make_world`). Every call
    gives the fixed value untouched when fixed, so the fixed scenes stay byte for byte."""

    def __init__(self, world: int | None = None, seed: int | None = None):
        self.world = world
        self.rng = None if world is None else np.random.default_rng(seed)

    @property
    def fresh(self) -> bool:
        return self.rng is not None

    def uniform(self, fixed, lo, hi):
        """``fixed``, or a draw from U(lo, hi) in a fresh layout."""
        return fixed if self.rng is None else float(self.rng.uniform(lo, hi))

    def integers(self, fixed, lo, hi):
        """``fixed``, or an integer of [lo, hi] in a fresh layout."""
        return fixed if self.rng is None else int(self.rng.integers(lo, hi + 1))

    def choice(self, fixed, options):
        return fixed if self.rng is None else options[int(self.rng.integers(len(options)))]

    def either(self, fixed, fresh):
        """``fixed`` in the fixed plan, ``fresh`` (worked out from drawn constants) otherwise."""
        return fixed if self.rng is None else fresh


FIXED = Layout()


class Kit:
    """Shared vocabulary of urban objects, writing into one builder, atlas and ground map."""

    def __init__(self, name, kind, seed, extent, fill="grass", ground_pixel=0.04, layout=None):
        self.name, self.kind, self.seed = name, kind, seed
        self.layout = layout or FIXED
        self.rng = np.random.default_rng(seed)
        self.atlas = tx.Atlas()
        self.b = Builder(self.atlas)
        x0, y0, x1, y1 = extent
        self.extent = extent
        self.ground = tx.GroundMap(x0, y0, x1, y1, self.rng, pixel=ground_pixel, fill=fill)
        self.lanes: list[np.ndarray] = []
        self.lane_styles: list[str] = []
        self.drive_path: list = []
        self.agents: list[Agent] = []
        self.occupied: list[tuple] = []  # (x, y, r) discs kept free of new props
        r = self.rng
        self.m = {
            "concrete": self.atlas.add(tx.noisy(r, "concrete", 0.38, 0.05, label="ground")),
            "kerb": self.atlas.add(tx.noisy(r, "kerb", 0.42, 0.05, cell=10, label="ground")),
            "sidewalk": self.atlas.add(tx.tiles(r, "sidewalk", 0.3, 0.012, 0.34, 0.04, label="ground")),
            "metal": self.atlas.add(tx.noisy(r, "metal", 0.3, 0.06, label="object")),
            "dark_metal": self.atlas.add(tx.noisy(r, "dark_metal", 0.12, 0.03, label="object")),
            "bark": self.atlas.add(tx.noisy(r, "bark", 0.25, 0.06, cell=6, label="vegetation")),
            "foliage": self.atlas.add(tx.noisy(r, "foliage", 0.5, 0.12, cell=8, pixel=0.05,
                                                label="vegetation", transmit=0.6, jitter=0.6)),
            "hedge": self.atlas.add(tx.noisy(r, "hedge", 0.45, 0.1, cell=6, pixel=0.04,
                                              label="vegetation", transmit=0.3, jitter=0.25)),
            "wood": self.atlas.add(tx.noisy(r, "wood", 0.3, 0.06, cell=4, label="object")),
            "roof": self.atlas.add(tx.noisy(r, "roof", 0.2, 0.04, label="wall")),
            "glass": self.atlas.add(tx.uniform("glass", 0.05, "wall", transmit=0.6)),
            "tyre": self.atlas.add(tx.uniform("tyre", 0.04, "object")),
            "retro_white": self.atlas.add(tx.uniform("retro_white", 4.0, "retro")),
            "retro_red": self.atlas.add(tx.uniform("retro_red", 2.2, "retro")),
            "retro_blue": self.atlas.add(tx.uniform("retro_blue", 1.6, "retro")),
            "plate": self.atlas.add(tx.uniform("plate", 3.0, "retro")),
            "cloth": self.atlas.add(tx.noisy(r, "cloth", 0.3, 0.15, cell=3, label="object")),
            "skin": self.atlas.add(tx.uniform("skin", 0.45, "object")),
            "water": self.atlas.add(tx.uniform("water", 0.02, "object", transmit=0.3)),
        }
        self.car_paints = [self.atlas.add(tx.uniform(f"paint_{i}", v, "object"))
                           for i, v in enumerate([0.08, 0.15, 0.3, 0.45, 0.6, 0.22])]

    # -- bookkeeping
    def free(self, x, y, r) -> bool:
        return all(np.hypot(x - ox, y - oy) > r + orad for ox, oy, orad in self.occupied)

    def occupy(self, x, y, r):
        self.occupied.append((float(x), float(y), float(r)))

    def keep_path_free(self, path, r=1.6):
        P = np.asarray(path, np.float64)
        for a, b in zip(P[:-1], P[1:]):
            n = max(2, int(np.linalg.norm(b - a) / 1.0) + 1)
            for f in np.linspace(0, 1, n):
                self.occupy(*(a + f * (b - a)), r)

    # -- objects
    def building(self, cx, cy, lx, ly, h, yaw=0.0, style="auto", doors=(True, True, True, True)):
        sides = []
        for i, (w, d) in enumerate([(ly, True), (lx, True), (ly, True), (lx, True)]):
            m = tx.facade(self.rng, f"facade_{len(self.atlas.materials)}", w, h, style,
                          door_side=doors[i])
            sides.append(self.atlas.add(m))
        self.b.box((cx, cy, h / 2), (lx, ly, h), yaw, self.m["roof"], side_materials=sides)
        self.occupy(cx, cy, 0.5 * np.hypot(lx, ly))

    def wall(self, a, b, h, material=None, thickness=0.25, style="plaster"):
        a, b = np.asarray(a, float), np.asarray(b, float)
        L = float(np.linalg.norm(b - a))
        yaw = float(np.arctan2(*(b - a)[::-1]))
        c = (a + b) / 2
        if material is None:
            m1 = self.atlas.add(tx.facade(self.rng, f"facade_{len(self.atlas.materials)}", L, h, style, door_side=False))
            m2 = self.atlas.add(tx.facade(self.rng, f"facade_{len(self.atlas.materials)}", L, h, style, door_side=False))
            sides = [self.m["concrete"], m1, self.m["concrete"], m2]
        else:
            sides = [material] * 4
        self.b.box((c[0], c[1], h / 2), (L, thickness, h), yaw, self.m["concrete"], side_materials=sides)

    def tree(self, x, y, h=None, r=None):
        h = h or self.rng.uniform(4.0, 8.0)
        r = r or self.rng.uniform(1.3, 2.6)
        h = max(h, 1.9 * r + 1.2)
        trunk = trimesh.creation.cylinder(radius=self.rng.uniform(0.12, 0.25), height=h - r, sections=7)
        trunk.apply_translation((x, y, (h - r) / 2))
        self.b.mesh(trunk, self.m["bark"])
        # the crown: a cluster of jittered leaf blobs (semi-transparent, noisy returns) around an
        # inner core, so beams that pass the outer leaves hit inner ones or the far side
        zc = h - r * 0.6
        n_blobs = int(self.rng.integers(4, 7))
        for j in range(n_blobs + 1):
            if j == n_blobs:
                c, rb = np.array([x, y, zc]), r * 0.5
            else:
                a = self.rng.uniform(0, 2 * np.pi)
                el = self.rng.uniform(-0.4, 0.9)
                c = np.array([x, y, zc]) + 0.5 * r * np.array([np.cos(a) * np.cos(el), np.sin(a) * np.cos(el), np.sin(el)])
                rb = r * self.rng.uniform(0.45, 0.65)
            blob = trimesh.creation.icosphere(subdivisions=1, radius=rb)
            blob.vertices += self.rng.normal(0, 0.12 * rb, blob.vertices.shape)
            blob.apply_translation(c)
            self.b.mesh(blob, self.m["foliage"])
        self.occupy(x, y, 0.6)

    def hedge(self, x, y, lx, ly, h=1.0, yaw=0.0):
        self.b.box((x, y, h / 2), (lx, ly, h), yaw, self.m["hedge"], world_top=False)
        self.occupy(x, y, 0.5 * max(lx, ly))

    def pole(self, x, y, h=6.0, lamp=True, r=0.07):
        p = trimesh.creation.cylinder(radius=r, height=h, sections=8)
        p.apply_translation((x, y, h / 2))
        self.b.mesh(p, self.m["metal"])
        if lamp:
            self.b.box((x + 0.5, y, h - 0.1), (1.0, 0.25, 0.15), 0.0, self.m["metal"])
        self.occupy(x, y, 0.3)

    def sign(self, x, y, facing_yaw, h=2.2, kind=None, w=0.7):
        """A pole with a retro-reflective plate facing ``facing_yaw`` (back side plain metal)."""
        self.pole(x, y, h + 0.4, lamp=False, r=0.04)
        kind = kind or self.rng.choice(["retro_white", "retro_red", "retro_blue"])
        c, s = np.cos(facing_yaw), np.sin(facing_yaw)
        ctr = np.array([x + 0.06 * c, y + 0.06 * s, h])
        # plate: a thin box whose +x side faces facing_yaw
        self.b.box(tuple(ctr), (0.03, w, w), facing_yaw, self.m["metal"],
                   side_materials=[self.m[kind], self.m["metal"], self.m["metal"], self.m["metal"]])

    def bench(self, x, y, yaw):
        self.b.box((x, y, 0.45), (1.8, 0.45, 0.06), yaw, self.m["wood"])
        c, s = np.cos(yaw), np.sin(yaw)
        self.b.box((x - 0.22 * s, y + 0.22 * c, 0.7), (1.8, 0.05, 0.4), yaw, self.m["wood"])
        for f in (-0.75, 0.75):
            self.b.box((x + f * c, y + f * s, 0.22), (0.06, 0.45, 0.44), yaw, self.m["dark_metal"])
        self.occupy(x, y, 1.0)

    def car_parts(self, paint=None):
        """Car mesh parts in the car frame (x forward, base at z = 0)."""
        atlas = self.atlas
        paint = paint if paint is not None else int(self.rng.choice(self.car_paints))
        b = Builder(atlas)
        L, W = self.rng.uniform(4.0, 4.8), self.rng.uniform(1.7, 1.9)
        b.box((0, 0, 0.65), (L, W, 0.7), 0.0, paint, world_top=False)
        b.box((-0.2, 0, 1.2), (L * 0.55, W * 0.92, 0.5), 0.0, paint, world_top=False,
              side_materials=[self.m["glass"]] * 4)
        for sx in (1, -1):
            b.box((sx * (L / 2 + 0.005), 0, 0.6), (0.01, 0.52, 0.12), 0.0, self.m["plate"])
            for sy in (1, -1):
                b.box((sx * L * 0.32, sy * W * 0.45, 0.33), (0.66, 0.22, 0.66), 0.0, self.m["tyre"], world_top=False)
        return b.build()

    def parked_car(self, x, y, yaw):
        mesh, mat, o, u, v = self.car_parts()
        c, s = np.cos(yaw), np.sin(yaw)
        R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1.0]])
        V = np.asarray(mesh.vertices) @ R.T + [x, y, 0]
        self.b.parts.append(Part(V, np.asarray(mesh.faces), mat, o @ R.T + [x, y, 0], u @ R.T, v @ R.T))
        self.occupy(x, y, 2.3)

    def car_agent(self, path, speed, t_offset=0.0, loop=False):
        mesh, mat, o, u, v = self.car_parts()
        self.agents.append(Agent("car", mesh, mat, o, u, v, np.asarray(path, float), speed, t_offset, loop))

    def pedestrian_agent(self, path, speed=None, t_offset=0.0, loop=False):
        b = Builder(self.atlas)
        h = self.rng.uniform(1.55, 1.9)
        cloth = self.atlas.add(tx.uniform(f"cloth_{len(self.atlas.materials)}", self.rng.uniform(0.08, 0.6), "object"))
        b.box((0, 0.1, h * 0.25), (0.22, 0.16, h * 0.5), 0.0, cloth, world_top=False)
        b.box((0, -0.1, h * 0.25), (0.22, 0.16, h * 0.5), 0.0, cloth, world_top=False)
        b.box((0, 0, h * 0.66), (0.28, 0.46, h * 0.34), 0.0, cloth, world_top=False)
        head = trimesh.creation.icosphere(subdivisions=1, radius=0.11)
        head.apply_translation((0, 0, h - 0.11))
        b.mesh(head, self.m["skin"])
        mesh, mat, o, u, v = b.build()
        self.agents.append(Agent("pedestrian", mesh, mat, o, u, v, np.asarray(path, float),
                                 speed or self.rng.uniform(0.9, 1.5), t_offset, loop))

    def road(self, centre, n_lanes, lane_w=3.3, two_way=True, kerb=True, sidewalk_w=2.5,
             edge_lines=True, parking_w=0.0):
        """Asphalt band with painted lanes along ``centre`` ((K, 2)); returns the lane centres.

        Markings: edge lines solid, lane dividers dashed (3 m on, 9 m period), the centre of a
        two-way road a double solid line. Lines go into :attr:`lanes` as 3D polylines."""
        C = resample(np.asarray(centre, float), 1.0)
        half = n_lanes * lane_w / 2
        g = self.ground
        g.paint_band(C, half + 0.3, "asphalt")
        if parking_w > 0:  # a parking strip beyond the right edge line (side -1)
            g.paint_band(C, parking_w / 2 + 0.3, "asphalt", offset=-(half + parking_w / 2))
        lw = 0.075
        offsets = [-half + i * lane_w for i in range(n_lanes + 1)]
        for i, off in enumerate(offsets):
            edge = i in (0, n_lanes)
            if edge:
                if not edge_lines:
                    continue
                style, pls = "solid", [(off + np.sign(-off) * 0.25, None)]
            elif two_way and n_lanes % 2 == 0 and i == n_lanes // 2:
                style, pls = "double", [(off - 0.12, None), (off + 0.12, None)]
            else:
                style, pls = "dashed", [(off, (3.0, 9.0))]
            for o_, dash in pls:
                g.paint_band(C, lw, "paint", offset=o_, dash=dash)
                self.lanes.append(offset_polyline(C, o_, z=0.0))
                self.lane_styles.append(style)
        if two_way and n_lanes % 2 == 1 and n_lanes > 1:
            pass  # odd two-way roads: the middle lane is a turn lane bounded by dashed lines
        if kerb:
            for side in (-1, 1):
                extra = parking_w if side < 0 else 0.0
                k = offset_polyline(C, side * (half + extra + 0.45), z=0.0)[:, :2]
                self.kerb_line(k, side)
                if sidewalk_w > 0:
                    sw = offset_polyline(C, side * (half + extra + 0.6 + sidewalk_w / 2), z=0.0)[:, :2]
                    self.slab_line(sw, sidewalk_w, 0.12, self.m["sidewalk"])
        return [offset_polyline(C, -half + (i + 0.5) * lane_w, z=0.0) for i in range(n_lanes)]

    def kerb_line(self, P, side, h=0.13, w=0.3):
        for a, bb in zip(P[:-1], P[1:]):
            L = np.linalg.norm(bb - a)
            if L < 1e-6:
                continue
            c = (a + bb) / 2
            self.b.box((c[0], c[1], h / 2), (L + 0.02, w, h), float(np.arctan2(*(bb - a)[::-1])),
                       self.m["kerb"], world_top=True)

    def slab_line(self, P, width, h, material):
        for a, bb in zip(P[:-1], P[1:]):
            L = np.linalg.norm(bb - a)
            if L < 1e-6:
                continue
            c = (a + bb) / 2
            self.b.box((c[0], c[1], h / 2), (L + 0.05, width, h), float(np.arctan2(*(bb - a)[::-1])),
                       material, world_top=True)

    def scatter(self, n, fn, margin=1.0, region=None, r=1.0, tries=40):
        x0, y0, x1, y1 = region or self.extent
        done = 0
        for _ in range(n * tries):
            if done >= n:
                break
            x, y = self.rng.uniform(x0 + margin, x1 - margin), self.rng.uniform(y0 + margin, y1 - margin)
            if self.free(x, y, r):
                fn(x, y)
                done += 1
        return done

    def finish(self, indoor=False) -> Scene:
        x0, y0, x1, y1 = self.extent
        gid = self.atlas.add(self.ground.material("ground"))
        # the ground: a few big quads with the plan texture (frame = world x, y from the corner)
        self.b.quad((x0, y0, 0), (x1, y0, 0), (x1, y1, 0), (x0, y1, 0), gid,
                    origin=(x0, y0, 0), u=(1, 0, 0), v=(0, 1, 0))
        mesh, mat, o, u, v = self.b.build()
        return Scene(self.name, self.kind, self.seed, mesh, mat, o, u, v, self.atlas, self.agents,
                     self.lanes, self.lane_styles, [tuple(map(float, p)) for p in self.drive_path],
                     self.ground.label, (x0, y0), self.ground.pixel, indoor, self.layout.world)


def resample(P, step):
    P = np.asarray(P, float)
    L = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    s = np.linspace(0, L[-1], max(2, int(np.ceil(L[-1] / step)) + 1))
    return np.stack([np.interp(s, L, P[:, i]) for i in range(P.shape[1])], -1)


def offset_polyline(P, off, z=None):
    P = np.asarray(P, float)[:, :2]
    t = np.gradient(P, axis=0)
    t /= np.maximum(np.linalg.norm(t, axis=1, keepdims=True), 1e-9)
    n = np.stack([-t[:, 1], t[:, 0]], -1)
    Q = P + off * n
    if z is not None:
        Q = np.column_stack([Q, np.full(len(Q), z)])
    return Q


def arc_path(length, curvature, start=(0.0, 0.0), heading=0.0, step=1.0):
    """Points along a road of ``length`` m with constant ``curvature`` (1/m; 0 = straight)."""
    s = np.arange(0, length + 1e-9, step)
    if abs(curvature) < 1e-9:
        x, y = s * np.cos(heading), s * np.sin(heading)
    else:
        a = heading + curvature * s
        x = (np.sin(a) - np.sin(heading)) / curvature
        y = -(np.cos(a) - np.cos(heading)) / curvature
    return np.column_stack([x + start[0], y + start[1]])


# --------------------------------------------------------------------------------------------------
# the kinds


def _street(name, seed, lay=FIXED):
    rng0 = np.random.default_rng(seed)
    n_lanes = 1 + seed % 4
    curved = (seed // 4) % 2 == 1
    k = Kit(name, "street", seed, (-45, -45, 45, 45), fill="paving", layout=lay)
    curv = (rng0.choice([-1, 1]) * rng0.uniform(1 / 110, 1 / 55)) if curved else 0.0
    L = 110.0
    C = arc_path(L, curv, start=(0, 0), heading=lay.uniform(0.0, -0.6, 0.6))
    C -= C[len(C) // 2]
    C = C[np.all(np.abs(C) < 44, axis=1)]
    lane_w = lay.uniform(3.3, 2.9, 3.8)
    park = lay.uniform(2.4, 2.0, 2.9) if n_lanes >= 2 else 0.0
    walk = lay.uniform(2.5, 1.8, 4.0)
    setback = lay.uniform(0.3, 0.2, 3.0)
    centres = k.road(C, n_lanes, lane_w, two_way=n_lanes >= 2, sidewalk_w=walk, parking_w=park)
    half = n_lanes * lane_w / 2
    k.keep_path_free(C, half + 0.6)
    # drive path: the rightmost lane (robot/car drives on the right)
    k.drive_path = list(centres[0][:, :2][::4])
    # crosswalk
    if rng0.random() < 0.7:
        j = len(C) // 2 + int(rng0.integers(-15, 15))
        t = C[min(j + 1, len(C) - 1)] - C[j - 1]
        t /= np.linalg.norm(t)
        for w in np.arange(-half + 0.3, half - 0.2, 1.0):
            p = C[j] + w * np.array([-t[1], t[0]])
            k.ground.paint_rect(p[0], p[1], 3.0, 0.5, np.arctan2(t[1], t[0]), "paint")
    # facades both sides
    wide = (8, 22) if not lay.fresh else (lay.uniform(0, 5, 10), lay.uniform(0, 14, 30))
    for side in (-1, 1):
        off = half + 0.6 + walk + setback + (park if side < 0 else 0.0)
        line = offset_polyline(C, side * off)
        s = 0.0
        cum = np.concatenate([[0], np.cumsum(np.linalg.norm(np.diff(line, axis=0), axis=1))])
        while s < cum[-1] - 8:
            w = k.rng.uniform(*wide)
            depth = k.rng.uniform(8, 14)
            a = np.array([np.interp(s, cum, line[:, 0]), np.interp(s, cum, line[:, 1])])
            bpt = np.array([np.interp(min(s + w, cum[-1]), cum, line[:, 0]), np.interp(min(s + w, cum[-1]), cum, line[:, 1])])
            t = (bpt - a) / max(np.linalg.norm(bpt - a), 1e-6)
            nrm = side * np.array([-t[1], t[0]])
            c = (a + bpt) / 2 + nrm * (depth / 2 + k.rng.uniform(0, 1.5))
            if k.rng.random() < 0.85:
                k.building(c[0], c[1], np.linalg.norm(bpt - a), depth, k.rng.uniform(6, 22),
                           yaw=float(np.arctan2(t[1], t[0])))
            s += w + k.rng.uniform(0.5, 4)
        # street furniture on the sidewalk
        furniture = (9, 14) if not lay.fresh else (lay.integers(0, 5, 9), lay.integers(0, 12, 18))
        fl = offset_polyline(C, side * (half + 1.3 + (park if side < 0 else 0.0)))
        for i in range(3, len(fl) - 3, int(k.rng.integers(*furniture))):
            r = k.rng.random()
            x, y = fl[i]
            if r < 0.35:
                k.pole(x, y, k.rng.uniform(5, 8))
            elif r < 0.6:
                t = fl[min(i + 1, len(fl) - 1)] - fl[i - 1]
                k.sign(x, y, float(np.arctan2(t[1], t[0])) + (np.pi if side < 0 else 0.0))
            elif r < 0.85:
                k.tree(x + side * 0.4 * 0, y, k.rng.uniform(4, 7), k.rng.uniform(1.0, 1.8))
    # parked cars along the outer lane edge if there are >= 2 lanes; moving cars in every lane
    if park > 0:
        pk = offset_polyline(C, -half - park / 2)
        i = 5
        while i < len(pk) - 5:
            if k.rng.random() < 0.6:
                t = pk[i + 1] - pk[i - 1]
                k.parked_car(pk[i, 0], pk[i, 1], float(np.arctan2(t[1], t[0])))
            i += int(k.rng.integers(6, 14))
    # traffic in every lane but the ego lane (lane 0, the drive path); the far half drives back
    for li, cl in enumerate(centres):
        if li == 0:
            continue
        direction = 1 if (n_lanes < 2 or li < n_lanes // 2) else -1
        path = cl[:, :2] if direction > 0 else cl[::-1, :2]
        for j in range(int(k.rng.integers(1, 3))):
            k.car_agent(path, k.rng.uniform(5, 12), t_offset=k.rng.uniform(-20, 0))
    for side in (-1, 1):
        sw = offset_polyline(C, side * (half + 1.9 + (park if side < 0 else 0.0)))
        for _ in range(int(k.rng.integers(1, 4))):
            k.pedestrian_agent(sw, t_offset=k.rng.uniform(-60, 0))
    return k.finish()


def _campus_road(name, seed, lay=FIXED):
    k = Kit(name, "campus_road", seed, (-45, -45, 45, 45), fill="grass", layout=lay)
    curv = k.rng.choice([-1, 1]) * k.rng.uniform(1 / 80, 1 / 40)
    C = arc_path(100, curv, heading=k.rng.uniform(-0.3, 0.3) + lay.uniform(0.0, -1.2, 1.2))
    C -= C[len(C) // 2]
    C = C[np.all(np.abs(C) < 43, axis=1)]
    lane_w = lay.uniform(3.2, 2.8, 3.6)
    centres = k.road(C, 2, lane_w, two_way=True, kerb=True, sidewalk_w=0.0)
    k.keep_path_free(C, lay.either(6.0, lane_w + 2.8))
    # a footpath beside the road (paving, flush with the grass)
    fp = offset_polyline(C, lay.choice(1, (-1, 1)) * lay.uniform(7.5, 6.5, 11.0))
    k.ground.paint_band(fp, lay.uniform(1.2, 0.8, 1.8), "paving")
    k.keep_path_free(fp, 1.5)
    k.drive_path = list(centres[0][:, :2][::4])
    rows = (-11, 11, -20, 20) if not lay.fresh else tuple(
        side * lay.uniform(0, a, b) for side, (a, b) in
        list(zip((-1, 1, -1, 1), ((9, 14), (9, 14), (17, 26), (17, 26))))[:lay.integers(0, 2, 4)])
    for fn_off in rows:
        line = offset_polyline(C, fn_off + k.rng.uniform(-1, 1))
        for i in range(2, len(line) - 2, int(k.rng.integers(6, 11))):
            if k.free(*line[i], 2.0):
                k.tree(*line[i])
    for _ in range(lay.integers(3, 1, 5)):
        k.scatter(1, lambda x, y: k.building(x, y, k.rng.uniform(15, 30), k.rng.uniform(10, 18),
                                             k.rng.uniform(8, 18), yaw=k.rng.uniform(-0.2, 0.2)), margin=10, r=14)
    for i in range(4, len(C) - 4, lay.integers(18, 12, 26)):
        p = offset_polyline(C, lay.either(-4.2, -(lane_w + 1.0)))[i]
        k.pole(*p, 7.0)
    for i in range(10, len(C) - 10, 35):
        p = offset_polyline(C, lay.either(4.4, lane_w + 1.2))[i]
        t = C[i + 1] - C[i - 1]
        k.sign(*p, float(np.arctan2(t[1], t[0])) + np.pi)
    k.car_agent(centres[0][:, :2], 6.0, t_offset=-3)
    k.car_agent(centres[1][::-1, :2], 7.0, t_offset=-10)
    k.pedestrian_agent(fp, t_offset=-5)
    k.pedestrian_agent(fp[::-1], t_offset=-30)
    return k.finish()


def _parking_lot(name, seed, lay=FIXED):
    k = Kit(name, "parking_lot", seed, (-40, -40, 40, 40), fill="grass", layout=lay)
    g = k.ground
    n_rows, pitch = lay.integers(4, 3, 4), lay.uniform(10, 9.5, 12.0)
    bay_w, bay_d = lay.uniform(2.6, 2.3, 3.0), lay.uniform(5.0, 4.5, 5.5)
    # the bays' half-length along x: a whole number of bays (cars stay inside the painted rows)
    half = lay.either(26, bay_w * round(lay.uniform(0, 16, 28) * 2 / bay_w) / 2)
    rows = lay.either([-15, -5, 5, 15], [pitch * (i - (n_rows - 1) / 2) for i in range(n_rows)])
    aisles = lay.either((-10, 0, 10), tuple((a + b) / 2 for a, b in zip(rows[:-1], rows[1:])))
    edge = rows[-1] + bay_d / 2                       # the outer bays' far end
    g.paint_rect(0, 0, lay.either(60, 2 * half + 8), lay.either(44, 2 * edge + 9), 0.0, "asphalt")
    for ry in rows:
        for side in (-1, 1):
            for x in np.arange(-half, half + 0.01, bay_w):
                g.paint_rect(x, ry + side * bay_d / 4, 0.1, bay_d / 2, 0.0, "paint")
        g.paint_rect(0, ry, 2 * half, 0.1, 0.0, "paint")
    # aisles between the rows (fixed plan: y = -10, 0, 10): arrows
    for ay in aisles:
        for ax in lay.either((-15, 5), (-0.6 * half, 0.2 * half)):
            g.paint_rect(ax, ay, 3.0, 0.3, 0.0, "paint")
            g.paint_band(np.array([[ax + 1.0, ay + 0.8], [ax + 2.0, ay], [ax + 1.0, ay - 0.8]]), 0.12, "paint")
    snake = [(x, ay) for i, ay in enumerate(aisles) for x in ((-1, 1) if i % 2 == 0 else (1, -1))]
    k.keep_path_free(lay.either(np.array([[-28, -10], [28, -10], [28, 10], [-28, 10], [-28, 0], [28, 0]]),
                                np.array([(x * (half + 2), y) for x, y in snake])), 2.0)
    occupancy = lay.uniform(0.6, 0.3, 0.9)
    for ry in rows:
        for side in (-1, 1):
            for x in np.arange(-half + bay_w / 2, half, bay_w):
                if k.rng.random() < occupancy:
                    k.parked_car(x + k.rng.normal(0, 0.1), ry + side * bay_d / 4 + k.rng.normal(0, 0.1),
                                 np.pi / 2 * side + k.rng.normal(0, 0.04))
    pole_y = lay.uniform(20, edge + 1.5, edge + 4.0)
    for x in lay.either((-20, 0, 20), (-(half - 6), 0, half - 6)):
        for y in (-pole_y, pole_y):
            k.pole(x, y, lay.uniform(8.0, 5.0, 10.0))
    if not lay.fresh:
        k.building(0, 32, 50, 12, 10, 0.0)
    else:
        depth = lay.uniform(0, 8, 12)
        k.building(lay.uniform(0, -10, 10), min(edge + 5.5 + depth / 2, 39 - depth / 2),
                   lay.uniform(0, 24, 56), depth, lay.uniform(0, 5, 16), 0.0)
    tree_y = lay.either(-28, -min(edge + lay.uniform(0, 6, 10), 37))
    for x in np.arange(-34, 35, lay.uniform(6, 5, 10)):
        k.tree(x, tree_y + k.rng.normal(0, 0.8))
    k.sign(lay.either(-30, -(half + 4)), lay.either(-8, aisles[0] + 2), 0.0, kind="retro_blue")
    k.sign(lay.either(30, half + 4), lay.either(8, aisles[-1] - 2), np.pi, kind="retro_white")
    k.hedge(lay.either(-33, -(half + 7)), 0, 1.2, lay.uniform(40, 16, 50), 1.1)
    k.drive_path = lay.either([(-27, -10), (27, -10), (27, 0), (-27, 0), (-27, 10), (27, 10)],
                              [(x * (half + 1), y) for x, y in snake])
    mid = aisles[len(aisles) // 2]
    k.car_agent(lay.either(np.array([[-27, 0], [27, 0]]), np.array([[-half - 1, mid], [half + 1, mid]])),
                3.0, t_offset=-4)
    walk = lay.either(-12.4, aisles[0] - (pitch - bay_d) / 2 + 0.1)
    k.pedestrian_agent(np.array([[-25, walk], [25, walk]]) * lay.either(1, [half / 26, 1]), t_offset=-10)
    k.pedestrian_agent(lay.either(np.array([[-20, 12.5], [10, 7.5]]),
                                  np.array([[-0.8 * half, aisles[-1] + 2.5], [0.4 * half, aisles[-1] - 2.5]])),
                       t_offset=-2)
    return k.finish()


def _plaza(name, seed, lay=FIXED):
    k = Kit(name, "plaza", seed, (-40, -40, 40, 40), fill="paving", layout=lay)
    g = k.ground
    f = lay.uniform(1.0, 0.7, 1.25)                   # the fountain's scale
    g.paint_disc(0, 0, 9 * f, "paving", value=0.4)
    g.paint_disc(0, 0, 4.2 * f, "gravel")
    # fountain
    basin = trimesh.creation.annulus(r_min=3.3 * f, r_max=3.6 * f, height=0.5, sections=20)
    basin.apply_translation((0, 0, 0.25))
    k.b.mesh(basin, k.m["concrete"])
    k.b.mesh(trimesh.creation.cylinder(radius=3.3 * f, height=0.3, sections=20).apply_translation((0, 0, 0.15)), k.m["water"])
    k.b.mesh(trimesh.creation.cylinder(radius=0.35, height=2.2, sections=10).apply_translation((0, 0, 1.1)), k.m["concrete"])
    k.occupy(0, 0, 4.5 * f)
    # buildings around
    L = lay.uniform(60, 40, 66)
    for yaw, (cx, cy) in zip((0, np.pi / 2, 0, np.pi / 2), ((0, 30), (30, 0), (0, -30), (-30, 0))):
        d, w = lay.uniform(1, 0.88, 1.12), lay.uniform(12, 8, 14)
        lx, ly = (L * k.rng.uniform(0.6, 0.95), w) if yaw == 0 else (w, L * k.rng.uniform(0.6, 0.95))
        k.building(cx * d, cy * d, lx, ly, k.rng.uniform(10, 24), 0.0)
    ring_r = lay.uniform(7.0, 3.6 * f + 2.0, 3.6 * f + 3.5)
    n_ring = lay.integers(13, 9, 17)
    ring = [(ring_r * np.cos(a), ring_r * np.sin(a)) for a in np.linspace(0, 2 * np.pi, n_ring)[:-1]]
    h = lay.either(12, max(ring_r + 3.2, lay.uniform(0, 10, 15)))   # the drive's square
    k.drive_path = [(h, -h), (h, h), (-h, h), (-h, -h), (h, -h)]
    k.keep_path_free(np.array(k.drive_path), 1.6)
    every = lay.integers(3, 2, 4)
    for i, (x, y) in enumerate(ring):
        if i % every == 0:
            k.bench(x, y, np.arctan2(y, x) + np.pi / 2)
    tree_r = lay.uniform(17, h + 3.0, 21)
    for a in np.linspace(0, 2 * np.pi, lay.integers(9, 6, 14))[:-1] + k.rng.uniform(0, 0.3):
        if k.free(tree_r * np.cos(a), tree_r * np.sin(a), 1.0):
            k.tree(tree_r * np.cos(a), tree_r * np.sin(a))
    k.scatter(lay.integers(6, 2, 10), lambda x, y: k.pole(x, y, 5.0), margin=6, region=(-22, -22, 22, 22), r=1.0)
    k.scatter(lay.integers(2, 0, 4), lambda x, y: k.b.box((x, y, 1.3), (3.0, 2.0, 2.6), k.rng.uniform(0, 3), k.m["wood"]),
              margin=4, region=(-20, -20, 20, 20), r=2.5)  # kiosks
    k.sign(-(h - 3), h - 3, -np.pi / 4)
    for j in range(lay.integers(6, 3, 9)):
        a0 = k.rng.uniform(0, 2 * np.pi)
        rr = k.rng.uniform(6, 20)
        path = np.array([[rr * np.cos(a0 + s), rr * np.sin(a0 + s)] for s in np.linspace(0, 2, 12)])
        k.pedestrian_agent(path, t_offset=k.rng.uniform(-30, 0))
    return k.finish()


def _garden(name, seed, lay=FIXED):
    k = Kit(name, "garden", seed, (-35, -35, 35, 35), fill="grass", layout=lay)
    # winding gravel paths (a fresh plan moves their bends, sways and width)
    bend = lambda fixed, sd: lay.either(fixed, fixed + (lay.uniform(0, -sd, sd) if abs(fixed) < 30 else 0))  # noqa: E731
    P = np.array([[-32, bend(-5, 6)], [-15, bend(-8, 6)], [0, bend(0, 6)], [12, bend(8, 6)], [32, bend(4, 6)]], float)
    P = resample(P, 1.0)
    P[:, 1] += lay.uniform(2.0, 0.5, 3.5) * np.sin(P[:, 0] / lay.uniform(6.0, 4.0, 10.0) + k.rng.uniform(0, 6))
    Q = resample(np.array([[bend(0, 6), -32], [bend(-3, 6), -12], [bend(0, 6), 0], [bend(6, 6), 15],
                           [bend(2, 6), 32]], float), 1.0)
    width = lay.uniform(1.4, 1.0, 2.2)
    for path in (P, Q):
        k.ground.paint_band(path, width, "gravel")
        k.keep_path_free(path, lay.either(1.9, 0.5 + width))
    k.drive_path = [tuple(p) for p in P[::3]]
    # hedges lining the paths, flower beds, a pavilion, trees
    hedge_off, hedge_p = lay.either(2.6, width + 1.2), lay.uniform(0.5, 0.2, 0.8)
    for path in (P, Q):
        for side in (-1, 1):
            line = offset_polyline(path, side * hedge_off)
            for i in range(0, len(line) - 4, 6):
                if k.rng.random() < hedge_p and k.free(*line[i + 2], 0.6):
                    a, b = line[i], line[i + 4]
                    c = (a + b) / 2
                    k.hedge(c[0], c[1], np.linalg.norm(b - a), 0.8, k.rng.uniform(0.6, 1.3),
                            float(np.arctan2(*(b - a)[::-1])))
    k.scatter(int(k.rng.integers(*lay.either((18, 30), (8, 40)))), lambda x, y: k.tree(x, y), margin=2, r=3.0)
    for _ in range(lay.integers(4, 0, 8)):
        x, y = k.rng.uniform(-25, 25, 2)
        if k.free(x, y, 3):
            k.ground.paint_disc(x, y, 2.2, value=0.25)  # flower bed soil
            k.b.mesh(trimesh.creation.annulus(r_min=2.2, r_max=2.45, height=0.35, sections=14)
                     .apply_translation((x, y, 0.175)), k.m["concrete"])
            k.occupy(x, y, 2.6)
    def pavilion(x, y):
        for dx in (-3, 3):
            for dy in (-3, 3):
                k.b.mesh(trimesh.creation.cylinder(radius=0.15, height=3.0, sections=8).apply_translation((x + dx, y + dy, 1.5)), k.m["wood"])
        k.b.box((x, y, 3.15), (7.0, 7.0, 0.3), 0.3, k.m["roof"])
        k.occupy(x, y, 5)

    if lay.fresh:
        k.scatter(lay.integers(0, 0, 2), pavilion, margin=6, r=5.0)
    else:
        pavilion(12, -14)
    # two brick walls on adjacent sides (fixed plan: west and north) and a house in their corner
    turn = lay.integers(0, 0, 3)
    c, s_ = np.cos(turn * np.pi / 2), np.sin(turn * np.pi / 2)
    at = lambda x, y: lay.either((x, y), (float(np.rint(c * x - s_ * y)), float(np.rint(s_ * x + c * y))))  # noqa: E731
    k.wall(at(-34, -34), at(-34, 34), 2.2, style="brick")
    k.wall(at(-34, 34), at(34, 34), 2.2, style="brick")
    hx, hy = at(26, 26)
    k.building(hx, hy, lay.uniform(14, 8, 18), lay.uniform(10, 7, 14), lay.uniform(7, 4, 10), 0.0)
    for i in range(0, len(P), lay.integers(12, 8, 20)):
        p = offset_polyline(P, lay.either(1.9, width + 0.5))[i]
        if k.free(*p, 0.8):
            k.bench(p[0], p[1], float(np.arctan2(*(P[min(i + 1, len(P) - 1)] - P[max(i - 1, 0)])[::-1])))
    if lay.fresh:
        k.scatter(lay.integers(0, 0, 4), lambda x, y: k.pole(x, y, 4.0), margin=4, r=1.0)
    else:
        k.pole(-10, 2, 4.0)
        k.pole(8, 10, 4.0)
    k.pedestrian_agent(P, t_offset=-20)
    k.pedestrian_agent(Q[::-1], t_offset=-5)
    return k.finish()


def _library(name, seed, lay=FIXED):
    k = Kit(name, "library", seed, (-45, -40, 45, 40), fill="grass", layout=lay)
    g = k.ground
    dy = lay.uniform(0, -1.5, 4)                      # the library's front moves back or forth
    g.paint_rect(0, 2 + dy / 2, 70, 26 + dy, 0.0, "paving")
    # the library: a long building with a colonnade and stairs in front
    L = lay.uniform(64, 40, 72)
    k.building(0, 24 + dy, L, 18, k.rng.uniform(14, 20), 0.0, style=str(k.rng.choice(["brick", "panel", "glass"])))
    span, step = lay.either(24, 4.0 * ((L / 2 - 6) // 4)), lay.uniform(4.0, 3.0, 5.0)
    for x in np.arange(-span, lay.either(24.1, span + 0.1), step):
        k.b.mesh(trimesh.creation.cylinder(radius=0.4, height=8.0, sections=10).apply_translation((x, 13.8 + dy, 4.0)), k.m["concrete"])
        k.occupy(x, 13.8 + dy, 0.6)
    for i in range(4):
        k.b.box((0, 14.6 - i * 0.4 + dy, 0.08 + i * 0.16), (lay.either(40, L * 0.6), 0.4 + 0.0, 0.16), 0.0, k.m["concrete"])
    k.b.box((0, 14.8 + dy, 8.3), (lay.either(52, 2 * span + 4), 3.0, 0.6), 0.0, k.m["concrete"])  # portico roof
    # bike racks, benches, poster boards, trees
    rack = lay.uniform(-30, -34, 14)
    for x in np.arange(rack, rack + 12, 1.0):
        k.b.box((x, 8 + dy, 0.45), (0.05, 0.7, 0.9), 0.0, k.m["metal"])
    k.occupy(rack + 6, 8 + dy, 6)
    for x in lay.either((-12, 12), (-lay.uniform(0, 8, 18), lay.uniform(0, 8, 18))):
        m = k.atlas.add(tx.Material(f"board_{x}", tx._text_block(k.rng, 60, 40), pixel=0.03, wrap=False, label="wall"))
        k.b.box((x, 6 + dy, 1.0), (1.2, 0.1, 2.0), 0.0, k.m["metal"], side_materials=[k.m["metal"], k.m["metal"], k.m["metal"], m])
        k.occupy(x, 6 + dy, 1.0)
    # the two wings (x, width, depth, height) and the drive's loop between them
    wings = [(lay.uniform(38, 34, 41), lay.uniform(10, 6, 12), lay.uniform(14, 8, 18),
              lay.either(h, lay.uniform(0, 5, 16))) for h in (9, 12)]
    xd = lay.either(28, min(lay.uniform(0, 18, 30), min(bx - bw / 2 for bx, bw, _, _ in wings) - 2.5))
    for x in np.arange(-30, 31, lay.uniform(10, 6, 15)):
        if not lay.fresh or abs(x + 5) < xd - 2.0:
            k.bench(x + 5, -4, 0.0)
    road = lay.uniform(-25, -30, -23)
    for x in np.arange(-40, 41, lay.uniform(8, 5, 12)):
        k.tree(x + k.rng.normal(0, 1), road + 9 + k.rng.normal(0, 1))
    k.road(np.array([[-45, road], [45, road]]), 2, lay.uniform(3.3, 3.0, 3.7), two_way=True,
           sidewalk_w=lay.uniform(2.0, 1.5, 3.0))
    k.keep_path_free(np.array([[-45, road], [45, road]]), 6)
    for side, (bx, bw, bd, bh) in zip((-1, 1), wings):
        k.building(side * bx, -2, bw, bd, bh, 0.0)
    k.drive_path = [(-xd, 2), (xd, 2), (xd, -6), (-xd, -6)]
    k.keep_path_free(np.array(k.drive_path), 1.5)
    xp = lay.uniform(20, 8, 26)
    k.pole(-xp, -8, 5.0)
    k.pole(xp, -8, 5.0)
    k.sign(lay.uniform(30, -35, 35), road + 3.5, np.pi / 2)
    for j in range(lay.integers(5, 2, 9)):
        x0 = k.rng.uniform(-25, 25)
        k.pedestrian_agent(np.array([[x0, 0], [x0 + k.rng.uniform(-10, 10), 12 + dy]]), t_offset=-k.rng.uniform(0, 20))
    lane = lay.either(-26.6, road - 1.6)
    k.car_agent(np.array([[-45, lane], [45, lane]]), 8.0, t_offset=-2)
    return k.finish()


def _courtyard(name, seed, lay=FIXED):
    k = Kit(name, "courtyard", seed, (-30, -30, 30, 30), fill="grass", layout=lay)
    g = k.ground
    a = k.rng.uniform(*lay.either((18, 24), (13, 26)))
    g.paint_rect(0, 0, 2 * a - 2, 3.0, 0.0, "paving")
    g.paint_rect(0, 0, 3.0, 2 * a - 2, 0.0, "paving")
    g.paint_band(np.array([[-a + 2, -a + 2], [a - 2, -a + 2], [a - 2, a - 2], [-a + 2, a - 2], [-a + 2, -a + 2]]), 1.0, "paving")
    h = k.rng.uniform(9, 18)
    dep = lay.uniform(10, 6, 14)                      # the surrounding wings' depth
    for (cx, cy, lx, ly) in ((0, a + dep / 2, 2 * a + 2 * dep, dep), (0, -a - dep / 2, 2 * a + 2 * dep, dep),
                             (a + dep / 2, 0, dep, 2 * a), (-a - dep / 2, 0, dep, 2 * a)):
        k.building(cx, cy, lx, ly, h + k.rng.uniform(-2, 2), 0.0)
    k.drive_path = [(-a + 2, -a + 2), (a - 2, -a + 2), (a - 2, a - 2), (-a + 2, a - 2), (-a + 2, -a + 2)]
    k.keep_path_free(np.array(k.drive_path), 1.6)
    k.keep_path_free(np.array([[0, -a], [0, a]]), 2.0)
    k.keep_path_free(np.array([[-a, 0], [a, 0]]), 2.0)
    spot = lay.uniform(2, 1.6, 2.6)                   # trees at a / spot from the centre lines
    for q in ((1, 1), (1, -1), (-1, 1), (-1, -1)):
        if lay.fresh and lay.uniform(0, 0, 1) < 0.25:
            continue
        k.tree(q[0] * a / spot, q[1] * a / spot, k.rng.uniform(5, 8), k.rng.uniform(1.8, 2.8))
        k.bench(q[0] * (a / spot - 3.5), q[1] * a / spot, np.pi / 2)
    k.scatter(lay.integers(4, 1, 9), lambda x, y: k.hedge(x, y, k.rng.uniform(2, 5), 0.9, 1.0, k.rng.choice([0, np.pi / 2])),
              margin=4, region=(-a, -a, a, a), r=2.5)
    p = lay.uniform(3, 2.5, 7.0)
    k.pole(p, p, 4.5)
    k.pole(-p, -p, 4.5)
    k.pedestrian_agent(np.array([[0, -a + 1], [0, a - 1]]), t_offset=-7)
    k.pedestrian_agent(np.array([[-a + 1, 0], [a - 1, 0]]), t_offset=-3)
    return k.finish()


def _alley(name, seed, lay=FIXED):
    k = Kit(name, "alley", seed, (-40, -15, 40, 15), fill="asphalt", layout=lay)
    w = k.rng.uniform(*lay.either((4.5, 7.0), (3.6, 9.0)))
    # worn centre gutter (paint-free), manholes
    k.ground.paint_rect(0, 0, 80, 0.3, 0.0, value=0.06)
    for x in k.rng.uniform(-30, 30, lay.integers(3, 0, 6)):
        k.ground.paint_disc(x, k.rng.uniform(-1, 1), 0.35, value=0.22)
    x = -40.0
    dep = lay.uniform(10, 6, 12)
    lots = lay.either((6, 16), (lay.uniform(0, 3, 8), lay.uniform(0, 10, 24)))
    for side in (-1, 1):
        x = -40.0
        while x < 40:
            L = k.rng.uniform(*lots)
            k.building(x + L / 2, side * (w / 2 + dep / 2), L, dep, k.rng.uniform(9, 25), 0.0)
            x += L + k.rng.uniform(0, lay.uniform(0.5, 0.2, 3.0))
    k.keep_path_free(np.array([[-38, 0], [38, 0]]), 1.6)
    k.drive_path = [(-36, 0), (36, 0)]
    for _ in range(int(k.rng.integers(*lay.either((4, 8), (1, 12))))):  # dumpsters, crates, pipes
        xx = k.rng.uniform(-34, 34)
        side = k.rng.choice([-1, 1])
        y = side * (w / 2 - 0.8)
        if k.free(xx, y, 1.0):
            k.b.box((xx, y, 0.65), (1.8, 1.1, 1.3), 0.0, k.m["dark_metal"] if k.rng.random() < 0.5 else k.m["metal"])
            k.occupy(xx, y, 1.0)
    for xx in np.arange(-35, 35, lay.uniform(9, 5, 15)):
        side = k.rng.choice([-1, 1])
        k.b.mesh(trimesh.creation.cylinder(radius=0.06, height=8, sections=6).apply_translation((xx, side * (w / 2 - 0.1), 4)), k.m["metal"])
    k.sign(lay.uniform(-20, -34, 34), w / 2 - 0.3, -np.pi / 2, h=2.5, kind="retro_red")
    k.pole(lay.uniform(10, -34, 34), -w / 2 + 0.3, 5.0)
    k.pedestrian_agent(np.array([[-35, 0.8], [35, -0.8]]), t_offset=-9)
    if k.rng.random() < lay.uniform(0.5, 0.2, 0.9) and (not lay.fresh or w > 6.0):
        k.parked_car(k.rng.uniform(-25, 25), -w / 2 + 1.1, 0.0)     # room beside it to pass
    return k.finish()


def _atrium(name, seed, lay=FIXED):
    """An indoor hall: a closed room (floor, walls with posters and doors, ceiling), columns,
    shelves and tables. Every direction sees geometry (used for the coverage test)."""
    k = Kit(name, "atrium", seed, (-16, -11, 16, 11), fill=0.3, layout=lay)
    k.ground._set(*np.mgrid[0:k.ground.H, 0:k.ground.W].reshape(2, -1), "paving", 0.35)
    lx, ly, h = lay.uniform(30.0, 20.0, 31.0), lay.uniform(20.0, 13.0, 21.0), k.rng.uniform(6, 9)
    # walls as inward-facing quads with their own facade textures
    corners = [(-lx / 2, -ly / 2), (lx / 2, -ly / 2), (lx / 2, ly / 2), (-lx / 2, ly / 2)]
    for i in range(4):
        a, b = np.array(corners[i]), np.array(corners[(i + 1) % 4])
        L = float(np.linalg.norm(b - a))
        m = k.atlas.add(tx.facade(k.rng, f"inner_{i}", L, h, "plaster", floors=h / 2, door_side=True))
        # seen from inside: p0 = b, p1 = a so that the quad faces inward with u left->right
        k.b.quad((b[0], b[1], 0), (a[0], a[1], 0), (a[0], a[1], h), (b[0], b[1], h), m)
    k.b.quad((-lx / 2, -ly / 2, h), (-lx / 2, ly / 2, h), (lx / 2, ly / 2, h), (lx / 2, -ly / 2, h),
             k.m["concrete"], origin=(0, 0, h), u=(1, 0, 0), v=(0, 1, 0))
    col_y = lay.either(5, ly * lay.uniform(0, 0.25, 0.32))
    cols = lay.either((-7.5, 0.0, 7.5), tuple(np.linspace(-lx / 4, lx / 4, lay.integers(0, 2, 4))))
    for x in cols:
        for y in (-col_y, col_y):
            k.b.box((x, y, h / 2), (0.6, 0.6, h), 0.0, k.m["concrete"])
            k.occupy(x, y, 0.8)
    shelf_x = lay.either(12, lx / 2 - lay.uniform(0, 2.5, 4.0))
    for x in (-shelf_x, shelf_x):
        k.b.box((x, 0, 1.0), (0.6, lay.uniform(8.0, 3.0, ly * 0.5), 2.0), 0.0, k.m["wood"])
        k.occupy(x, 0, 4.0)
    px, py = lay.either(10, shelf_x - 2), lay.either(2.5, col_y / 2)
    k.drive_path = [(-px, -py), (px, -py), (px, py), (-px, py)]
    k.keep_path_free(np.array(k.drive_path), 1.2)
    k.scatter(lay.integers(5, 2, 9), lambda x, y: k.b.box((x, y, 0.38), (1.6, 0.8, 0.76), 0.0, k.m["wood"]), margin=2,
              region=lay.either((-14, -9, 14, 9), (-lx / 2 + 1, -ly / 2 + 1, lx / 2 - 1, ly / 2 - 1)), r=1.5)
    walk = lay.either(7.5, ly / 2 - 2.5)
    k.pedestrian_agent(np.array([[-px, walk], [px, walk]]), t_offset=-4)
    return k.finish(indoor=True)


SCENE_KINDS = {
    "street": _street,
    "campus_road": _campus_road,
    "parking_lot": _parking_lot,
    "plaza": _plaza,
    "garden": _garden,
    "library": _library,
    "courtyard": _courtyard,
    "alley": _alley,
    "atrium": _atrium,
}

#: The 20 named scenes of the default dataset: name -> (kind, seed). Street seeds pick
#: ``1 + seed % 4`` lanes and a curve when ``(seed // 4) % 2 == 1``.
DEFAULT_SCENES: dict[str, tuple[str, int]] = {
    "street_1lane_straight": ("street", 0),
    "street_2lane_straight": ("street", 1),
    "street_3lane_straight": ("street", 2),
    "street_4lane_straight": ("street", 3),
    "street_1lane_curved": ("street", 4),
    "street_2lane_curved": ("street", 5),
    "street_4lane_curved": ("street", 7),
    "campus_road_a": ("campus_road", 11),
    "campus_road_b": ("campus_road", 12),
    "parking_lot_a": ("parking_lot", 21),
    "parking_lot_b": ("parking_lot", 22),
    "plaza_a": ("plaza", 31),
    "plaza_b": ("plaza", 32),
    "garden_a": ("garden", 41),
    "garden_b": ("garden", 42),
    "library_a": ("library", 51),
    "library_b": ("library", 52),
    "courtyard_a": ("courtyard", 61),
    "alley_a": ("alley", 71),
    "atrium_a": ("atrium", 81),
}


def scene_identity(name_or_kind: str, seed: int | None = None) -> tuple[str, int, str]:
    """``(kind, seed, name)`` of a default scene name (its own seed unless ``seed``) or a kind
    (seed 0 unless ``seed``; named ``<kind>_<seed>``)."""
    if name_or_kind in DEFAULT_SCENES:
        kind, s = DEFAULT_SCENES[name_or_kind]
        return kind, int(s if seed is None else seed), name_or_kind
    if name_or_kind in SCENE_KINDS:
        s = 0 if seed is None else int(seed)
        return name_or_kind, s, f"{name_or_kind}_{s}"
    raise InputError(f"unknown scene '{name_or_kind}'; choose a kind ({', '.join(SCENE_KINDS)}) "
                     f"or a default scene ({', '.join(DEFAULT_SCENES)})")


def make_scene(name_or_kind: str, seed: int | None = None) -> Scene:
    """A scene by its default name (``DEFAULT_SCENES``) or by kind and seed (the fixed plan)."""
    kind, seed, name = scene_identity(name_or_kind, seed)
    return SCENE_KINDS[kind](name, seed, FIXED)


def make_world(name_or_kind: str, world: int | None = None, seed: int | None = None) -> Scene:
    """A fresh layout of a scene's kind drawn from the world seed ``world``.

    ``name_or_kind``: a default scene name or a kind; ``seed`` the kind seed (default: the named
    scene's, or 0). ``world=None`` is :func:`make_scene` exactly. Otherwise the plan's constants
    (:class:`Layout`) and every object are drawn from (world, kind, seed): new sizes, counts,
    places and curvature, never one of the fixed scenes. The kind seed's lowest three bits are
    kept, so a street keeps its lane count (1 + seed % 4) and its shape (curved if
    (seed // 4) % 2). The scene is named ``<name>-w<world>``.
    """
    from superlidar.sim.seeds import sub_seed

    if world is None:
        return make_scene(name_or_kind, seed)
    kind, s, name = scene_identity(name_or_kind, seed)
    fresh = (sub_seed("world", int(world), kind, s) & ~7) | (s & 7)
    return scene_from_spec({"name": f"{name}-w{int(world)}", "kind": kind, "seed": fresh,
                            "world": int(world)})


def scene_from_spec(spec: dict) -> Scene:
    """The scene a :attr:`Scene.spec` describes (a fixed or a fresh layout)."""
    from superlidar.sim.seeds import sub_seed

    kind, seed, world = spec["kind"], int(spec["seed"]), spec.get("world")
    if kind not in SCENE_KINDS:
        raise InputError(f"unknown scene kind '{kind}'; choose one of {', '.join(SCENE_KINDS)}")
    layout = FIXED if world is None else Layout(int(world), sub_seed("layout", int(world), kind, seed))
    return SCENE_KINDS[kind](spec.get("name") or f"{kind}_{seed}", seed, layout)


def _agent_key(agent) -> list:
    return [agent.kind, round(float(agent.speed), 6), round(float(agent.t_offset), 6), bool(agent.loop),
            len(agent.path), [round(float(v), 4) for v in np.asarray(agent.path)[0]]]


def _mesh_sha256(scene) -> str:
    import hashlib

    h = hashlib.sha256(np.ascontiguousarray(np.asarray(scene.mesh.vertices, np.float64)).tobytes())
    h.update(np.ascontiguousarray(np.asarray(scene.mesh.faces, np.int64)).tobytes())
    return h.hexdigest()


def scene_truth(scene: Scene) -> dict:
    """What rebuilds ``scene`` as simulated, agents as kept (a :func:`clear_agents` copy keeps
    fewer): its spec, its static mesh's sha256 and its agents' keys (JSON-ready)."""
    return {"spec": scene.spec, "mesh_sha256": _mesh_sha256(scene),
            "agents": [_agent_key(a) for a in scene.agents]}


def scene_from_truth(truth: dict) -> Scene:
    """The scene a :func:`scene_truth` record describes, checked: the same static mesh and the
    same agents, or :class:`InputError`."""
    import copy

    try:
        scene = scene_from_spec(truth["spec"])
        keys = [list(k) for k in truth["agents"]]
        want = truth["mesh_sha256"]
    except (KeyError, TypeError, ValueError) as exc:
        raise InputError(f"cannot rebuild the scene: bad record ({exc})") from None
    if _mesh_sha256(scene) != want:
        raise InputError(f"scene {truth['spec'].get('name')}: this code builds another static mesh "
                         f"than the one simulated (simulate it again)")
    have = [_agent_key(a) for a in scene.agents]
    kept = [a for a, k in zip(scene.agents, have) if k in keys]
    if len(kept) != len(keys):
        raise InputError(f"scene {truth['spec'].get('name')}: {len(keys) - len(kept)} of its "
                         f"simulated agents are not in the rebuilt scene (simulate it again)")
    out = copy.copy(scene)
    out.agents = kept
    return out


def wall_scene(rho: float = 0.2, width: float = 40.0, height: float = 30.0, name: str = "wall") -> Scene:
    """A single planar Lambertian wall of reflectance ``rho`` at x = 0 facing -x (calibration)."""
    atlas = tx.Atlas()
    m = atlas.add(tx.uniform("calibration_wall", rho, "wall"))
    b = Builder(atlas)
    y0, y1, z0, z1 = -width / 2, width / 2, -height / 3, 2 * height / 3
    b.quad((0, y1, z0), (0, y0, z0), (0, y0, z1), (0, y1, z1), m)
    mesh, mat, o, u, v = b.build()
    return Scene(name, "wall", 0, mesh, mat, o, u, v, atlas, [], [], [], [(-5.0, 0.0)])
