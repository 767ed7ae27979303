"""The LiDAR simulator: embree ray casting through a scan pattern, with the paper's intensity physics.

Per fired ray (all vectorised, batched):

1. **Geometry.** The ray leaves the sensor pose *at its own firing time* (a moving sensor distorts
   its sweep like a real one) with a small angular jitter, and is cast with embree
   (``trimesh.ray.ray_pyembree.RayMeshIntersector``; there is no fallback: without embree the
   simulator refuses to start) against the static mesh and the moving agents, which stand at their
   pose at the middle of the sweep.
2. **Surface.** The hit's material texture gives reflectance ``rho`` and a transmission
   probability: leaves and glass let a share of beams through to what lies behind (re-cast up to
   three times); leaves also scatter the range through the crown.
3. **Detection.** Returns closer than 0.1 m are lost; the maximum range depends on reflectivity,
   ``R_max = 40 m (rho_eff / 0.1)^0.269`` (40 m at 10 %, 70 m at 80 %, datasheet) with
   ``rho_eff = rho sqrt(cos alpha)``, and detection falls off smoothly around it (weak returns
   drop out). "day" shortens ranges by 10 % and adds solar background returns (0.4 % of the
   rays, uniform in range, reflectivity 0..6, true reflectance 0).
4. **Measurement.** Range noise ``sigma = 1.5 cm + 0.05 % R`` (2 cm at 10 m); raw intensity by
   Eq. 6-7 (:mod:`superlidar.intensity`) with 3 % multiplicative noise and Livox quantisation
   (0..150 diffuse, 151..255 retro-reflective). The point is ``range * nominal direction`` in the
   sensor frame at the firing time.

``noise=False`` turns off every random part (jitter, noise, dropout, solar points, scatter) so
tests can compare with hand-computed values; transmission stays (it is geometry, not noise) unless
``transmission=False``.
"""

from __future__ import annotations

from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass

import numpy as np

from superlidar.intensity import IntensityModel, intensity_linear, quantize_livox
from superlidar.projection import MIN_RANGE
from superlidar.scan import Scan
from superlidar.sim.pattern import ScanPattern

try:  # embree or nothing: trimesh's pure-python ray caster is thousands of times slower
    from trimesh.ray.ray_pyembree import RayMeshIntersector
    _EMBREE_ERROR = None
except ImportError as exc:  # pragma: no cover - embreex is a pinned dependency
    RayMeshIntersector = None
    _EMBREE_ERROR = exc

# semantic class codes in extra["class"]
CLASSES = ("none", "road", "paint", "wall", "vegetation", "ground", "object", "retro", "other")
_CLASS_OF_LABEL = {n: i for i, n in enumerate(CLASSES)}


@dataclass
class SensorNoise:
    """Noise and range figures of the sensor (MID-360 datasheet where it gives one)."""
    range_sigma0: float = 0.015        # m
    range_sigma_per_m: float = 0.0005  # m per m of range (2 cm at 10 m)
    angular_sigma_deg: float = 0.05    # per axis (datasheet: < 0.15 deg)
    intensity_rel_sigma: float = 0.03
    min_range: float = MIN_RANGE        # m (the blind zone; superlidar.projection)
    range_at_10pct: float = 40.0
    range_exponent: float = 0.269      # log(70/40) / log(8): 70 m at 80 %
    range_softness: float = 0.04       # relative width of the detection fall-off
    max_range_cap: float = 200.0
    day_range_factor: float = 0.9
    day_noise_rate: float = 0.004      # solar background returns per fired ray
    day_noise_max_raw: float = 6.0


def _require_embree():
    if RayMeshIntersector is None:
        raise RuntimeError(f"the simulator needs embree (pip install embreex): {_EMBREE_ERROR}")


class _Caster:
    """One embree scene (a mesh in its own frame); returns distance and face of the first hit."""

    def __init__(self, mesh):
        _require_embree()
        self.intersector = RayMeshIntersector(mesh, scale_to_box=False)
        self._wrap = self.intersector._scene  # builds the embree BVH once

    def cast(self, o: np.ndarray, d: np.ndarray):
        r = self._wrap.run(o, d, output=1)
        prim = np.asarray(r["primID"], np.int64)
        t = np.asarray(r["tfar"], np.float64)
        hit = prim >= 0
        t = np.where(hit, t, np.inf)
        return t, np.where(hit, prim, -1)


def _interp_poses(pose_at, times: np.ndarray, t_lo: float, t_hi: float, step: float = 0.005):
    """Per-ray rotations (N,3,3) and positions (N,3) from ``pose_at`` sampled every ``step`` s
    (slerp for rotation, linear for translation)."""
    from scipy.spatial.transform import Rotation, Slerp
    n = max(2, int(np.ceil((t_hi - t_lo) / step)) + 1)
    ts = np.linspace(t_lo, t_hi, n)
    Ts = np.stack([np.asarray(pose_at(float(t)), np.float64) for t in ts])
    rots = Rotation.from_matrix(Ts[:, :3, :3])
    tt = np.clip(times, ts[0], ts[-1])
    R = Slerp(ts, rots)(tt).as_matrix()
    p = np.stack([np.interp(tt, ts, Ts[:, i, 3]) for i in range(3)], -1)
    return R, p


class LidarSimulator:
    """Simulate sweeps of ``pattern`` (default: the MID-360 model) in ``scene``.

    ``condition``: "night" (no sunlight) or "day" (solar background points, 10 % shorter range).
    ``seed``: noise seed (a sweep's noise depends on the seed and its firing index only, so
    results do not depend on threading or batching). ``threads``: worker threads for batches.
    """

    def __init__(self, scene, pattern: ScanPattern | None = None, condition: str = "night",
                 seed: int = 0, intensity_model: IntensityModel | None = None, noise: bool = True,
                 transmission: bool = True, sensor: SensorNoise | None = None, threads: int = 2,
                 batch: int | None = None):
        if condition not in ("night", "day"):
            raise ValueError(f"condition must be 'night' or 'day', got {condition!r}")
        _require_embree()
        self.scene = scene
        self.pattern = pattern or ScanPattern.mid360()
        self.condition = condition
        self.seed = int(seed)
        self.model = intensity_model or IntensityModel()
        self.noise = bool(noise)
        self.transmission = bool(transmission)
        self.sensor = sensor or SensorNoise()
        self.threads = max(1, int(threads))
        self._static = _Caster(scene.mesh)
        self._normals = np.asarray(scene.mesh.face_normals, np.float64)
        # one gather per hit: [u (3), u0, v (3), v0, normal (3)] of every static face (float32)
        fu, fv = np.asarray(scene.face_u, np.float64), np.asarray(scene.face_v, np.float64)
        fo = np.asarray(scene.face_origin, np.float64)
        self._face_tab = np.column_stack([fu, np.einsum("ij,ij->i", fo, fu), fv, np.einsum("ij,ij->i", fo, fv),
                                          self._normals]).astype(np.float32)
        self._face_mat = np.asarray(scene.face_material, np.int32)
        labels = scene.atlas.labels
        self._mat_class = np.array([_CLASS_OF_LABEL.get(lb, 8) for lb in labels], np.uint8)
        self._ground_id = scene.atlas.id("ground") if "ground" in scene.atlas else -1
        self._ground_lut = np.array([_CLASS_OF_LABEL[{0: "vegetation", 1: "road", 2: "paint", 3: "ground",
                                                      4: "ground"}[k]] for k in range(5)], np.uint8)
        self._jitter = scene.atlas.pack()["jitter"]

    # ------------------------------------------------------------------------------------------
    def _agents_at(self, t: float):
        """All agents placed at their pose at time ``t`` as one embree scene (None if no agents):
        ``(caster, face_agent, face_local, poses (A, 4, 4))``."""
        agents = self.scene.agents
        if not agents:
            return None
        poses = np.stack([a.at(t) for a in agents])
        V, F, fa, fl = [], [], [], []
        off = 0
        for i, (a, T) in enumerate(zip(agents, poses)):
            v = np.asarray(a.mesh.vertices) @ T[:3, :3].T + T[:3, 3]
            V.append(v)
            F.append(np.asarray(a.mesh.faces) + off)
            fa.append(np.full(len(a.mesh.faces), i, np.int32))
            fl.append(np.arange(len(a.mesh.faces)))
            off += len(v)
        import trimesh
        mesh = trimesh.Trimesh(np.concatenate(V), np.concatenate(F), process=False)
        return _Caster(mesh), np.concatenate(fa), np.concatenate(fl), poses

    def _first_hit(self, o, d, actx):
        """Nearest hit over the static mesh and the agents (placed at the sweep time):
        distance, source (-1 static, i agent), face (of the static mesh or of agent i)."""
        dist, face = self._static.cast(o, d)
        src = np.full(len(o), -1, np.int32)
        if actx is None or len(o) == 0:
            return dist, src, face
        caster, face_agent, face_local, _ = actx
        da, fa = caster.cast(o, d)
        closer = np.flatnonzero(da < dist)
        if len(closer):
            dist[closer] = da[closer]
            f = fa[closer]
            face[closer] = face_local[f]
            src[closer] = face_agent[f]
        return dist, src, face

    def _surface(self, src, face, p_world, actx):
        """(rho, transmit, material, normal_world) for hits (src/face from _first_hit)."""
        n = len(face)
        rho = np.zeros(n, np.float32)
        tr = np.zeros(n, np.float32)
        mat = np.zeros(n, np.int32)
        nrm = np.zeros((n, 3), np.float32)
        sc = self.scene
        st = np.flatnonzero(src < 0)
        if len(st) == n:
            st = slice(None)
        if n and (not isinstance(st, np.ndarray) or len(st)):
            f = face[st]
            tab = self._face_tab[f]
            p = p_world[st]
            m_ = self._face_mat[f]
            mat[st] = m_
            uu = np.einsum("ij,ij->i", p, tab[:, 0:3]) - tab[:, 3]
            vv = np.einsum("ij,ij->i", p, tab[:, 4:7]) - tab[:, 7]
            r_, t_ = sc.atlas.lookup(m_, uu, vv)
            rho[st], tr[st] = r_, t_
            nrm[st] = tab[:, 8:11]
        if actx is not None and isinstance(st, np.ndarray):
            poses = actx[3]
            for ai in np.unique(src[src >= 0]):
                a = sc.agents[ai]
                m = np.flatnonzero(src == ai)
                f = face[m]
                T = poses[ai]
                pl = (p_world[m] - T[:3, 3]) @ T[:3, :3]
                mat[m] = a.material[f]
                r_, t_, _ = sc.surface(mat[m], a.origin[f], a.u[f], a.v[f], pl)
                rho[m], tr[m] = r_, t_
                nrm[m] = a.face_normals[f] @ T[:3, :3].T
        return rho, tr, mat, nrm

    def trace(self, o, d, t, rng, actx=None):
        """Cast rays (world origins/dirs, per-ray times); returns per-ray arrays of the return:
        ``dist`` (inf = none), ``rho``, ``cos``, ``mat``, ``dynamic``, ``cls``. Beams that pass
        through a transmitting surface (leaves, glass) go on to the next surface (3 times at most)."""
        n = len(o)
        out_rho = np.zeros(n, np.float32)
        out_cos = np.zeros(n, np.float32)
        out_mat = np.full(n, -1, np.int32)
        out_src = np.full(n, -1, np.int32)
        out_dist = np.full(n, np.inf)
        cls = np.zeros(n, np.uint8)
        total = np.zeros(n)
        active = np.arange(n)
        cur_o = np.asarray(o, np.float32)
        sc = self.scene
        for it in range(4):
            dist, src, face = self._first_hit(cur_o, d if len(active) == n else d[active], actx)
            hit = np.isfinite(dist)
            active, cur_o, dist, src, face = active[hit], cur_o[hit], dist[hit], src[hit], face[hit]
            if len(active) == 0:
                break
            da = d if len(active) == n else d[active]
            pw = cur_o + da * dist.astype(np.float32)[:, None]
            total[active] += dist
            rho, tr, mat, nrm = self._surface(src, face, pw, actx)
            passes = np.zeros(len(active), bool)
            if self.transmission and it < 3:
                tp = np.flatnonzero(tr > 0)
                if len(tp):
                    passes[tp] = rng.random(len(tp)) < tr[tp]
            keep = np.flatnonzero(~passes)
            k = active[keep]
            out_dist[k] = total[k]
            out_rho[k] = rho[keep]
            out_cos[k] = np.abs(np.einsum("ij,ij->i", da[keep], nrm[keep]))
            out_mat[k] = mat[keep]
            out_src[k] = src[keep]
            cls[k] = self._mat_class[mat[keep]]
            if self._ground_id >= 0 and sc.ground_label is not None:
                g = keep[mat[keep] == self._ground_id]
                if len(g):
                    H, W = sc.ground_label.shape
                    ix = np.clip(((pw[g, 0] - sc.ground_origin[0]) / sc.ground_pixel).astype(np.int64), 0, W - 1)
                    iy = np.clip(((pw[g, 1] - sc.ground_origin[1]) / sc.ground_pixel).astype(np.int64), 0, H - 1)
                    cls[active[g]] = self._ground_lut[sc.ground_label[iy, ix]]
            if not passes.any():
                break
            eps = 2e-3
            sel = np.flatnonzero(passes)
            active = active[sel]
            cur_o = pw[sel] + da[sel] * eps
            total[active] += eps
        return dict(dist=out_dist, rho=out_rho, cos=out_cos, mat=out_mat, dynamic=out_src >= 0, cls=cls)

    # ------------------------------------------------------------------------------------------
    def _measure(self, i0: int, i1: int, R_ws, p_ws, pose_fn=None, t_lo=None, t_hi=None,
                 agents: bool = True):
        """Fire pattern rows [i0, i1) from a fixed pose (R_ws, p_ws) or a pose function."""
        pat = self.pattern
        idx = np.arange(i0, i1, dtype=np.int64)
        n = len(idx)
        az, el = pat.directions(idx)
        t = idx / pat.points_per_second
        d_s = pat.unit_vectors(az, el)
        rng = np.random.default_rng([self.seed, int(i0) & 0x7FFFFFFF, int(i0) >> 31])
        sn = self.sensor
        f32 = np.float32
        if self.noise and sn.angular_sigma_deg > 0:
            dc = d_s + rng.standard_normal((n, 3), dtype=f32) * f32(np.deg2rad(sn.angular_sigma_deg))
            dc /= np.linalg.norm(dc, axis=1, keepdims=True)
        else:
            dc = d_s
        if pose_fn is None:
            o = np.broadcast_to(np.asarray(p_ws, f32), (n, 3))
            dw = dc @ np.asarray(R_ws, f32).T
        else:
            Rr, pr = _interp_poses(pose_fn, t, t_lo, t_hi)
            o = pr.astype(f32)
            dw = np.einsum("nij,nj->ni", Rr.astype(f32), dc)
        t_mid = float(t[0] + t[-1]) / 2 if n else 0.0
        res = self.trace(o, dw, t, rng, self._agents_at(t_mid) if agents else None)
        dist = res["dist"]
        h = np.flatnonzero(np.isfinite(dist) & (dist >= sn.min_range))
        R = dist[h].astype(f32)
        rho = res["rho"][h]
        cos_a = res["cos"][h]
        # detection vs the reflectivity-dependent maximum range (weak returns drop out)
        rho_eff = np.maximum(rho, f32(1e-4)) * np.sqrt(np.clip(cos_a, f32(1e-4), f32(1.0)))
        r_max = np.minimum(f32(sn.range_at_10pct) * (rho_eff * f32(10.0)) ** f32(sn.range_exponent),
                           f32(sn.max_range_cap))
        if self.condition == "day":
            r_max *= f32(sn.day_range_factor)
        if self.noise:
            u = rng.random(len(h), dtype=f32)
            with np.errstate(divide="ignore"):
                thr = r_max * (f32(1.0) + f32(sn.range_softness) * np.log(u / (f32(1.0) - u)))
            det = R < thr   # logistic fall-off of detection around r_max
        else:
            det = R <= r_max
        h, R, rho, cos_a = h[det], R[det], rho[det], cos_a[det]
        inten = intensity_linear(R, cos_a, rho, self.model)
        if self.noise:
            mat_h = res["mat"][h]
            jit = self._jitter[mat_h]
            jj = np.flatnonzero(jit > 0)
            if len(jj):
                R[jj] += (rng.random(len(jj), dtype=f32) - f32(0.5)) * jit[jj]
            R += rng.standard_normal(len(R), dtype=f32) * (f32(sn.range_sigma0) + f32(sn.range_sigma_per_m) * R)
            inten *= f32(1.0) + f32(sn.intensity_rel_sigma) * rng.standard_normal(len(R), dtype=f32)
        raw = quantize_livox(inten, rho > 1.0)
        refl = np.minimum(rho, f32(1.0))
        cls = res["cls"][h]
        mat = res["mat"][h]
        dyn = res["dynamic"][h]
        if self.condition == "day" and self.noise:
            # solar background: false returns uniform in range (before the true one), weak
            sol = np.flatnonzero(rng.random(n, dtype=f32) < f32(sn.day_noise_rate))
            true_r = np.full(n, 40.0, f32)
            true_r[h] = np.minimum(R, 40.0)
            rs = f32(sn.min_range) + rng.random(len(sol), dtype=f32) * np.maximum(true_r[sol] - f32(sn.min_range), 0)
            pos = np.full(n, -1, np.int64)
            pos[h] = np.arange(len(h))
            replace = pos[sol] >= 0
            j = pos[sol[replace]]
            R[j] = rs[replace]
            raw[j] = np.floor(rng.random(len(j), dtype=f32) * f32(sn.day_noise_max_raw + 1))
            refl[j], cls[j], mat[j], dyn[j] = 0, 0, -1, False
            new = sol[~replace]
            if len(new):
                order = np.argsort(np.concatenate([h, new]), kind="stable")
                h = np.concatenate([h, new])[order]
                k = len(new)
                R = np.concatenate([R, rs[~replace]])[order]
                raw = np.concatenate([raw, np.floor(rng.random(k, dtype=f32) * f32(sn.day_noise_max_raw + 1))])[order]
                refl = np.concatenate([refl, np.zeros(k, f32)])[order]
                cls = np.concatenate([cls, np.zeros(k, np.uint8)])[order]
                mat = np.concatenate([mat, np.full(k, -1, np.int32)])[order]
                dyn = np.concatenate([dyn, np.zeros(k, bool)])[order]
        ok = R > 0
        if not ok.all():
            h, R, raw, refl, cls, mat, dyn = h[ok], R[ok], raw[ok], refl[ok], cls[ok], mat[ok], dyn[ok]
        xyz = d_s[h] * R[:, None]
        extra = {"reflectance": refl.astype(f32), "material": mat.astype(np.int16), "dynamic": dyn,
                 "class": cls, "row": idx[h]}
        return xyz, raw, t[h], extra

    # ------------------------------------------------------------------------------------------
    def sweep(self, pose, t0: float, duration: float = 0.1) -> Scan:
        """One sweep of the rays fired in ``[t0, t0 + duration)``.

        ``pose``: a 4x4 world_T_sensor, or a callable ``pose_at(t) -> 4x4`` for a moving sensor
        (each ray is cast from the pose at its own firing time and the point is expressed in the
        sensor frame at that time, so the sweep shows real motion distortion).
        """
        i0, i1 = self.pattern.index_range(t0, t0 + duration)
        if callable(pose):
            xyz, inten, t, extra = self._measure(i0, i1, None, None, pose, t0, t0 + duration)
        else:
            T = np.asarray(pose, np.float64)
            xyz, inten, t, extra = self._measure(i0, i1, T[:3, :3], T[:3, 3])
        extra["n_fired"] = i1 - i0
        extra.pop("row", None)
        return Scan(xyz, inten, t, float(t0), extra=extra)

    def accumulate(self, pose, n_sweeps: int, t0: float = 0.0, duration: float = 0.1,
                   progress: bool = False, dynamic: bool = True) -> Scan:
        """``n_sweeps`` consecutive sweeps from a static pose, merged (the 500-sweep ground truth).

        Batched by sweep over ``threads`` workers; ``extra["sweep"]`` holds each point's sweep
        index. Agents keep moving (each sweep sees them at its own time), as in a real recording;
        ``dynamic=False`` leaves them out (the static scene, complete behind them).
        """
        T = np.asarray(pose, np.float64)
        i0, _ = self.pattern.index_range(t0, t0)
        _, i1 = self.pattern.index_range(t0, t0 + n_sweeps * duration)
        # one batch per sweep: agents stand at their pose of that sweep
        edges = [self.pattern.index_range(t0 + k * duration, t0 + k * duration)[0] for k in range(n_sweeps)] + [i1]
        jobs = list(zip(edges[:-1], edges[1:]))
        sweep_of_job = np.arange(n_sweeps)

        def work(j):
            return self._measure(j[0], j[1], T[:3, :3], T[:3, 3], agents=dynamic)

        if self.threads > 1 and len(jobs) > 1:
            with ThreadPoolExecutor(self.threads) as ex:
                it = ex.map(work, jobs)
                if progress:
                    from tqdm import tqdm
                    it = tqdm(it, total=len(jobs), desc="rays", unit="batch")
                parts = list(it)
        else:
            parts = [work(j) for j in jobs]
        xyz = np.concatenate([p[0] for p in parts])
        inten = np.concatenate([p[1] for p in parts])
        t = np.concatenate([p[2] for p in parts])
        extra = {k: np.concatenate([p[3][k] for p in parts]) for k in parts[0][3]}
        extra.pop("row")
        extra["sweep"] = np.concatenate([np.full(len(p[0]), k, np.int32) for k, p in zip(sweep_of_job, parts)])
        extra["n_fired"] = i1 - i0
        return Scan(xyz, inten, t, float(t0), extra=extra)
