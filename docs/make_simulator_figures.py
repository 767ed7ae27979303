"""Make the simulator's figures and measurements for docs/simulator.md.

    python docs/make_simulator_figures.py [--out docs/img] [--json docs/img/simulator_measurements.json]

* ``coverage.png``: panorama coverage (share of the pixels that see geometry) against the number of
  accumulated sweeps, 1..500, for the MID-360 model in a closed room and an open plaza.
* ``gallery_<scene>.png``: panoramas at 1 / 5 / 10 / 500 sweeps (night; one day row), the true
  reflectance, and the front virtual camera, for a few scenes.
* the real-vs-simulated comparison (reflectivity of road / walls / vegetation, points per
  steradian), printed and written as json.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def stop_pose(scene, height=0.5, frac=0.5, yaw=None):
    path = np.asarray(scene.drive_path, float)
    i = int(frac * (len(path) - 1))
    p = path[i]
    q = path[min(i + 1, len(path) - 1)] if i + 1 < len(path) else path[i - 1]
    a = np.arctan2(q[1] - p[1], q[0] - p[0]) if yaw is None else yaw
    T = np.eye(4)
    T[:2, :2] = [[np.cos(a), -np.sin(a)], [np.sin(a), np.cos(a)]]
    T[:2, 3] = p
    T[2, 3] = height
    return T


def coverage_curve(out: Path, results: dict):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from trimesh.ray.ray_pyembree import RayMeshIntersector

    from superlidar.projection import PanoramicProjection
    from superlidar.sim.lidar import LidarSimulator
    from superlidar.sim.scenes import make_scene

    proj = PanoramicProjection()
    ns = np.unique(np.round(np.logspace(0, np.log10(500), 25)).astype(int))
    fig, ax = plt.subplots(figsize=(6.5, 4))
    for name, label in (("atrium_a", "closed room (atrium_a)"), ("plaza_a", "open plaza (plaza_a)")):
        scene = make_scene(name)
        T = stop_pose(scene)
        acc = LidarSimulator(scene, seed=0).accumulate(T, 500, dynamic=False)
        dirs = proj.pixel_bearings().reshape(-1, 3) @ T[:3, :3].T
        sees = (RayMeshIntersector(scene.mesh).intersects_first(np.tile(T[:3, 3], (len(dirs), 1)), dirs) >= 0
                ).reshape(proj.shape)
        row, col = proj.pixel_coords(acc.xyz)
        pix = np.floor(row).astype(np.int64) * proj.width + np.floor(col).astype(np.int64)
        ok = (row >= 0) & (row < proj.height)
        first = np.full(proj.height * proj.width, 10**9, np.int64)
        np.minimum.at(first, pix[ok], acc.extra["sweep"][ok].astype(np.int64))
        first = first.reshape(proj.shape)[sees]
        cov = [(first < n).mean() for n in ns]
        ax.semilogx(ns, np.array(cov) * 100, "o-", ms=3, label=label)
        results.setdefault("coverage", {})[name] = {int(n): float(c) for n, c in zip(ns, cov)}
        results["coverage"][name]["sees_geometry"] = float(sees.mean())
    ax.set(xlabel="accumulated sweeps (0.1 s each)", ylabel="pixels with a return (% of those seeing geometry)",
           title="MID-360 model: panorama 1380 x 240 coverage", ylim=(0, 101))
    ax.grid(True, which="both", alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(out / "coverage.png", dpi=110)
    plt.close(fig)


def gallery(out: Path, name: str, height: float, pitch_deg: float, results: dict):
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from superlidar.projection import PanoramicProjection, VirtualCameraRig
    from superlidar.sim.lidar import LidarSimulator
    from superlidar.sim.scenes import make_scene

    scene = make_scene(name)
    T = stop_pose(scene, height=height)
    if pitch_deg:
        c, s = np.cos(np.deg2rad(pitch_deg)), np.sin(np.deg2rad(pitch_deg))
        T[:3, :3] = T[:3, :3] @ np.array([[c, 0, s], [0, 1, 0], [-s, 0, c]])
    proj = PanoramicProjection()
    rig = VirtualCameraRig()
    t0 = time.perf_counter()
    # the dense ground truth without moving agents (as the dataset keeps it), the sparse inputs with
    night = LidarSimulator(scene, condition="night", seed=1).accumulate(T, 500, dynamic=False)
    results.setdefault("gallery_seconds", {})[name] = time.perf_counter() - t0
    sparse = LidarSimulator(scene, condition="night", seed=1).accumulate(T, 10)
    day = LidarSimulator(scene, condition="day", seed=1).accumulate(T, 10)
    rows = []
    for n in (1, 5, 10, 500):
        src = sparse if n <= 10 else night
        m = src.extra["sweep"] < n
        rows.append((f"night, {n} sweep{'s' if n > 1 else ''}" + (" (static scene)" if n > 10 else ""),
                     proj.project(src.xyz[m], src.intensity[m]).intensity))
    rows.append(("day, 10 sweeps (solar noise)", proj.project(day.xyz, day.intensity).intensity))
    pr = proj.project(night.xyz, night.intensity)
    refl = np.where(pr.mask, night.extra["reflectance"][np.maximum(pr.index, 0)], 0)
    rows.append(("true reflectance (500 sweeps)", refl))
    gain = 4.0
    fig, axs = plt.subplots(len(rows) + 1, 1, figsize=(13.8, 2.45 * (len(rows) + 1)))
    for ax, (title, img) in zip(axs, rows):
        g = 1.0 if title.startswith("true") else gain
        ax.imshow(np.clip(img * g, 0, 1), cmap="gray", vmin=0, vmax=1, interpolation="nearest")
        ax.set_title(f"{name}: {title}" + (f" (raw/255 x {gain:g})" if g != 1 else ""), fontsize=9)
        ax.axis("off")
    # the front virtual camera at 1 / 10 / 500 sweeps side by side
    views = []
    for n in (1, 10, 500):
        src = sparse if n <= 10 else night
        m = src.extra["sweep"] < n
        views.append(rig.project_view(src.xyz[m], src.intensity[m], "front").intensity)
    axs[-1].imshow(np.clip(np.hstack(views) * gain, 0, 1), cmap="gray", interpolation="nearest")
    axs[-1].set_title(f"{name}: front virtual camera, 1 | 10 | 500 sweeps (x {gain:g})", fontsize=9)
    axs[-1].axis("off")
    fig.tight_layout()
    fig.savefig(out / f"gallery_{name}.png", dpi=100)
    plt.close(fig)


# --------------------------------------------------------------------------------------------------
# real vs simulated

def geometric_classes(xyz, ground_z, k=12):
    """Label points the same way in real and simulated frames: ground (near the ground plane with
    a vertical normal), planar (walls, cars: horizontal normal, flat), scatter (vegetation-like)."""
    from scipy.spatial import cKDTree
    tree = cKDTree(xyz)
    _, nn = tree.query(xyz, k=k)
    P = xyz[nn] - xyz[nn].mean(1, keepdims=True)
    cov = np.einsum("nki,nkj->nij", P, P) / k
    w, v = np.linalg.eigh(cov)
    normal = v[:, :, 0]
    planarity = (w[:, 1] - w[:, 0]) / np.maximum(w[:, 2], 1e-12)
    scatter = w[:, 0] / np.maximum(w[:, 2], 1e-12)
    lab = np.full(len(xyz), "other", dtype=object)
    ground = (np.abs(xyz[:, 2] - ground_z) < 0.25) & (np.abs(normal[:, 2]) > 0.9)
    wall = ~ground & (np.abs(normal[:, 2]) < 0.3) & (planarity > 0.5) & (xyz[:, 2] > ground_z + 0.5)
    veg = ~ground & ~wall & (scatter > 0.08) & (xyz[:, 2] > ground_z + 0.3)
    lab[ground], lab[wall], lab[veg] = "ground", "planar", "scatter"
    return lab


def solid_angle(az_span_rad, el_lo_rad, el_hi_rad):
    return az_span_rad * (np.sin(el_hi_rad) - np.sin(el_lo_rad))


def compare_real(results: dict):
    from superlidar.sim.lidar import CLASSES, LidarSimulator
    from superlidar.sim.pattern import ScanPattern
    from superlidar.sim.scenes import make_scene

    out = {}
    # real Livox frame (Horizon-like; sensor ~1.9 m above the road per its test.py)
    a = np.loadtxt(REAL / "livox_detection_frame" / "test_data.csv", delimiter=",", usecols=(0, 1, 2, 3))
    ph = np.all(np.abs(a[:, :3] - [-0.089, 0.433, 0.15]) < 1e-3, axis=1)
    real = a[~ph]
    az = np.arctan2(real[:, 1], real[:, 0])
    el = np.arctan2(real[:, 2], np.hypot(real[:, 0], real[:, 1]))
    om = solid_angle(np.ptp(az), el.min(), el.max())
    lab = geometric_classes(real[:, :3], -1.9)
    out["real_horizon_frame"] = dict(
        fired=int(len(a)), returns=int(len(real)), solid_angle_sr=float(om),
        returns_per_sr=float(len(real) / om), fired_per_sr=float(len(a) / om),
        classes={c: _stats(real[lab == c, 3]) for c in ("ground", "planar", "scatter")})
    # real Mid-40 block
    import laspy
    las = laspy.read(REAL / "catchmentsci_mid40" / "test.laz")
    xyz = np.column_stack([las.x, las.y, las.z])
    nz = np.linalg.norm(xyz, axis=1) > 1e-3   # (0, 0, 0) = no return
    out["real_mid40_block"] = dict(fired=int(len(xyz)), returns=int(nz.sum()),
                                   solid_angle_sr=float(2 * np.pi * (1 - np.cos(np.deg2rad(19.2)))),
                                   intensity=_stats(np.asarray(las.intensity)[nz].astype(float)))
    out["real_mid40_block"]["returns_per_sr"] = out["real_mid40_block"]["returns"] / out["real_mid40_block"]["solid_angle_sr"]
    # simulated: one MID-360 sweep on a street from 1.9 m (a car roof, like the real frame)
    sims = {}
    for name in ("street_2lane_straight", "campus_road_a"):
        scene = make_scene(name)
        T = stop_pose(scene, height=1.9)
        sim = LidarSimulator(scene, seed=4)
        s = sim.accumulate(T, 1)
        xyz = s.xyz.astype(np.float64)
        glab = geometric_classes(xyz, -1.9)
        cls = np.array(CLASSES, dtype=object)[s.extra["class"]]
        azs = np.arctan2(xyz[:, 1], xyz[:, 0])
        front = np.abs(azs) < np.deg2rad(41)   # the real frame's horizontal field of view
        sims[name] = dict(
            fired=int(s.extra["n_fired"]), returns=int(len(s)), solid_angle_sr=float(solid_angle(2 * np.pi, np.deg2rad(-7), np.deg2rad(52))),
            classes_geometric={c: _stats(s.intensity[glab == c]) for c in ("ground", "planar", "scatter")},
            classes_true={c: _stats(s.intensity[cls == c]) for c in ("road", "paint", "wall", "vegetation")},
            front_returns=int(front.sum()))
        sims[name]["returns_per_sr"] = sims[name]["returns"] / sims[name]["solid_angle_sr"]
        sims[name]["fired_per_sr"] = sims[name]["fired"] / sims[name]["solid_angle_sr"]
    out["sim_mid360"] = sims
    # the Mid-40 file through the simulator: its points per steradian by construction
    p40 = ScanPattern.from_file(REAL / "livox_scan_patterns_mid40_mid70" / "mid40.npy")
    out["sim_mid40_fired_per_sweep"] = int(len(p40.rays(0, 0.1)[0]))
    results["real_vs_sim"] = out


def _stats(v):
    v = np.asarray(v, float)
    if len(v) == 0:
        return dict(n=0)
    return dict(n=int(len(v)), p10=float(np.percentile(v, 10)), median=float(np.median(v)),
                p90=float(np.percentile(v, 90)), zero_share=float((v == 0).mean()),
                retro_share=float((v > 150).mean()))


def main(argv=None):
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--out", default=str(Path(__file__).parent / "img"))
    ap.add_argument("--json", default=None)
    ap.add_argument("--skip", nargs="*", default=[], choices=["coverage", "gallery", "real"])
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {}
    if "real" not in args.skip:
        compare_real(results)
        print(json.dumps(results["real_vs_sim"], indent=1))
    if "coverage" not in args.skip:
        coverage_curve(out, results)
        print(json.dumps(results["coverage"], indent=1))
    if "gallery" not in args.skip:
        for name, h, pitch in (("street_2lane_straight", 1.6, 0.0), ("plaza_a", 0.5, 0.0),
                               ("library_a", 0.5, 0.0), ("garden_a", 0.5, 0.0)):
            gallery(out, name, h, pitch, results)
    js = Path(args.json) if args.json else out / "simulator_measurements.json"
    from superlidar.io.atomic import write_json
    write_json(js, results)
    print("wrote", js)


if __name__ == "__main__":
    main()
