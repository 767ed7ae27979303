"""A tiny dataset in the contract format (DESIGN.md "Dataset on disk"), for tests and smoke runs.

Each "scene" is a box room around the sensor with striped walls; rays of the MID-360's field of view
hit it analytically, the raw intensity follows the physical model (:mod:`superlidar.intensity`,
Eq. 6) and the reflectance is known exactly. Images are small (default 32 x 64 panorama and
32 x 48 views) so a training step takes milliseconds.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np

from superlidar.io.atomic import save_npz, write_json
from superlidar.projection import PanoramicProjection, VirtualCameraRig

VIEWS = ("front", "left", "back", "right")


def room_hits(directions: np.ndarray, half: tuple, floor: float, ceil: float):
    """Range, unit normal and reflectance where unit ``directions`` (N, 3) hit a box room."""
    d = directions
    ax, ay = half
    with np.errstate(divide="ignore", invalid="ignore"):
        cand = np.stack([np.where(d[:, 0] > 0, ax / d[:, 0], np.inf),
                         np.where(d[:, 0] < 0, -ax / d[:, 0], np.inf),
                         np.where(d[:, 1] > 0, ay / d[:, 1], np.inf),
                         np.where(d[:, 1] < 0, -ay / d[:, 1], np.inf),
                         np.where(d[:, 2] < 0, -floor / d[:, 2], np.inf),
                         np.where(d[:, 2] > 0, ceil / d[:, 2], np.inf)], 1)
    k = np.argmin(cand, 1)
    t = cand[np.arange(len(d)), k]
    normals = np.array([[-1, 0, 0], [1, 0, 0], [0, -1, 0], [0, 1, 0], [0, 0, 1], [0, 0, -1]], float)[k]
    p = d * t[:, None]
    u = np.where(k < 2, p[:, 1], np.where(k < 4, p[:, 0], p[:, 0] + p[:, 1]))
    v = np.where(k < 4, p[:, 2], p[:, 0] - p[:, 1])
    stripes = (np.floor(u / 0.7) + np.floor(v / 0.9)) % 2
    rho = np.where(k >= 4, 0.15 + 0.1 * stripes, 0.25 + 0.5 * stripes)
    return t, normals, rho


def sample_directions(n: int, rng: np.random.Generator, fov=(-7.0, 52.0)) -> np.ndarray:
    az = rng.uniform(-np.pi, np.pi, n)
    el = np.deg2rad(rng.uniform(fov[0], fov[1], n))
    return np.stack([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)], 1)


def room_points(n: int, rng: np.random.Generator, room: dict):
    """``(xyz float32, raw intensity float32, reflectance float32)`` of ``n`` returns."""
    from superlidar.intensity import raw_intensity

    d = sample_directions(n, rng)
    t, nrm, rho = room_hits(d, room["half"], room["floor"], room["ceil"])
    t = t + rng.normal(0.0, 0.005, n)
    cos = np.abs((d * nrm).sum(1))
    raw = raw_intensity(t, cos, rho)
    return (d * t[:, None]).astype(np.float32), np.asarray(raw, np.float32), rho.astype(np.float32)


def write_tiny_dataset(root: str | Path, seed: int = 0, pano_shape=(32, 64), view_shape=(32, 48),
                       points_per_sweep: int = 400, n_sweeps_raw: int = 20, dense_points: int = 60000,
                       stops=(("roomA", "train"), ("roomA", "train"), ("roomB", "val"),
                              ("roomC", "test"))) -> Path:
    """Write ``root/manifest.json`` + samples + raw sweeps; returns ``root``."""
    root = Path(root)
    rng = np.random.default_rng(seed)
    pano = PanoramicProjection(width=pano_shape[1], height=pano_shape[0])
    rig = VirtualCameraRig(width=view_shape[1], height=view_shape[0])
    samples = []
    for si, (scene, split) in enumerate(stops):
        room = {"half": (rng.uniform(3, 8), rng.uniform(3, 8)), "floor": rng.uniform(0.5, 1.5),
                "ceil": rng.uniform(2.0, 4.0)}
        xs, ins, rs, sw, ts = [], [], [], [], []
        for s in range(n_sweeps_raw):
            x, i, r = room_points(points_per_sweep, rng, room)
            xs.append(x), ins.append(i), rs.append(r)
            sw.append(np.full(len(x), s, np.int32))
            ts.append(100.0 + 0.1 * s + np.sort(rng.uniform(0, 0.1, len(x))))
        sw_rel = f"sweeps/{scene}/stop{si}.npz"
        xyz, inten, refl = np.concatenate(xs), np.concatenate(ins), np.concatenate(rs)
        sweep, time = np.concatenate(sw), np.concatenate(ts)
        save_npz(root / sw_rel, xyz=xyz, intensity=inten, reflectance=refl, sweep=sweep, time=time)
        dx, di, dr = room_points(dense_points, rng, room)
        for view in ("pano",) + VIEWS:
            def proj(p, i, _v=view):
                return pano.project(p, i) if _v == "pano" else rig.project_view(p, i, _v)
            arrays = {}
            for n in (1, 5, 10):
                m = sweep < n
                pr = proj(xyz[m], inten[m])
                arrays[f"sparse_{n}_intensity"], arrays[f"sparse_{n}_depth"] = pr.intensity, pr.depth
            pd = proj(dx, di)
            arrays["dense_intensity"], arrays["dense_depth"] = pd.intensity, pd.depth
            arrays["reflectance"] = np.where(pd.index >= 0, dr[np.maximum(pd.index, 0)], 0).astype(np.float32)
            rel = f"samples/{scene}/stop{si}-{view}.npz"
            save_npz(root / rel, **arrays)
            samples.append({"id": f"stop{si}-{view}", "split": split, "scene": scene, "kind": "static",
                            "view": view, "path": rel, "sweeps": sw_rel})
    write_json(root / "manifest.json", {
        "format": "superlidar-dataset/1", "source": "densifier.synthetic", "seed": seed,
        "sensor": {"model": "box-room toy"},
        "projection": {"pano": dataclasses.asdict(pano),
                       "views": {**dataclasses.asdict(rig), "yaws_deg": list(rig.yaws_deg)}},
        "samples": samples})
    return root
