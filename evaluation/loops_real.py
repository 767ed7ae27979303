"""Loop closure on the real revisits in the checkout's ``../shared/data/real`` (ours' verification
and the geometric check on real sensors, with ground truth where there is one).

* BALM 2.0 real-world (a 64-beam spinning LiDAR, Ouster OS0-64-like: +-45 deg, handheld): the
  revisit of frames 113-115 by 174-176 (2.4 m and 105 deg apart), and the two pairs of those with
  frames 0-2 (the start, 7-10 m away), which must be rejected. Each group of frames is fused with
  BALM's poses (as the pipeline fuses odometry-registered sweeps) into one keyframe, the newest
  frame's, by :func:`apps.loop_closure.keyframes.build_keyframes`, BALM's poses standing for the
  odometry.
* G3Reg Livox Horizon pair (one place, no ground truth): one keyframe per cloud.

The sensor's intensities reach the pipeline as it expects them (raw reflectivity 0..255):

* Ouster ``intensity`` is the return's signal, which falls as ``rho cos(alpha) / R^2`` (paper
  Eq. 6; the OS0's near field ends within a metre): ``--intensity range`` (default) multiplies it
  by ``R^2`` (ranges under 1 m as 1 m) and scales the dataset's 99th percentile to 255, a
  reflectivity up to one constant (what the sensor's own reflectivity channel reports); ``raw``
  only scales the counts (the 99th percentile of each frame to 255).
* Livox reflectivity is already 0..255 and calibrated: used as it is.

For each pair: ORB matches, how many of them the true pose confirms (within the inlier angle), how
many agree on one yaw, PnP inliers, whether the verification
passes, whether the geometric check's registration (:func:`apps.loop_closure.check.register`)
passes from the PnP pose, and the PnP and the registered pose's errors against BALM's poses;
``tilt_deg``: query / candidate keyframe's tilt from BALM's first frame (degrees).
Run from the repository root::

    python -m evaluation.loops_real [--densifier ip_basic|model|none] [--fov down,up]
                                    [--level-deg DEG] [--intensity range|raw] [--json FILE]
"""

from __future__ import annotations

import argparse
from pathlib import Path

import numpy as np

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"
BALM = "balm_ouster_os0_realworld"
G3REG = "g3reg_livox_horizon_pair"
OS0_FOV = (-45.0, 45.0)            # deg: 64 rings at 1.40 deg spacing (BALM's PROVENANCE.md)
GROUPS = {"113-115": (113, 114, 115), "174-176": (174, 175, 176), "0-2": (0, 1, 2)}
PAIRS = (("174-176", "113-115", "revisit"), ("174-176", "0-2", "other place"),
         ("113-115", "0-2", "other place"))


def balm_poses(path: Path) -> np.ndarray:
    """(N, 4, 4) poses of ``alidarPose.csv`` (4 lines of ``a,b,c,d,`` each; [3][3] is the stamp)."""
    rows = [[float(v) for v in ln.strip().rstrip(",").split(",")]
            for ln in Path(path).read_text().splitlines() if ln.strip()]
    M = np.asarray(rows, dtype=np.float64).reshape(-1, 4, 4)
    M[:, 3, :] = (0.0, 0.0, 0.0, 1.0)
    return M


def signal_to_reflectivity(signal: np.ndarray, rng: np.ndarray) -> np.ndarray:
    """Ouster signal counts to a reflectivity up to a constant: ``I R^2`` (Eq. 6 solved for
    ``rho cos(alpha)``; ranges under 1 m taken as 1 m)."""
    return np.asarray(signal, np.float64) * np.maximum(np.asarray(rng, np.float64), 1.0) ** 2


def balm_scans(base: Path, frames, intensity: str = "range", scale: float | None = None):
    """The frames as Scans (points beyond 100 m dropped: a few far outliers, PROVENANCE.md) with
    0..255 intensities (module docstring); ``scale`` maps the converted value to 255 (None: each
    frame's 99th percentile)."""
    from superlidar.io import read_point_file
    from superlidar.scan import Scan

    out = []
    for k, f in enumerate(frames):
        s = read_point_file(base / f"full{f}.pcd")
        r = np.linalg.norm(s.xyz, axis=1)
        keep = r < 100.0
        v = (signal_to_reflectivity(s.intensity[keep], r[keep]) if intensity == "range"
             else np.asarray(s.intensity[keep], np.float64))
        top = scale if scale is not None else float(np.percentile(v, 99)) or 1.0
        out.append(Scan(s.xyz[keep], np.clip(v * (255.0 / top), 0.0, 255.0).astype(np.float32),
                        None, 0.1 * k))
    return out


def dataset_scale(base: Path, frames) -> float:
    """The 99th percentile of the range-compensated signal over ``frames`` (one constant)."""
    from superlidar.io import read_point_file

    vals = []
    for f in frames:
        s = read_point_file(base / f"full{f}.pcd")
        r = np.linalg.norm(s.xyz, axis=1)
        vals.append(signal_to_reflectivity(s.intensity[r < 100.0], r[r < 100.0]))
    return float(np.percentile(np.concatenate(vals), 99))


def keyframe(scans, poses, kcfg):
    """The keyframe of ``scans`` fused with ``poses`` (world_T_sensor), the newest one's."""
    from apps.loop_closure.keyframes import build_keyframes

    ks = build_keyframes([scans], kcfg, methods=("ours",), odometry_poses=[np.asarray(poses)],
                         progress=False)
    return ks.keyframes[-1]


def compare(kq, kc, gt_cand_T_query=None, vcfg=None, ccfg=None) -> dict:
    """Ours' verification and the check's registration of query ``kq`` against ``kc``."""
    from apps.loop_closure.check import CheckConfig, register, rotation_deg
    from apps.loop_closure.verify import (VerifyConfig, bearing_angles, match_descriptors, verify,
                                         yaw_consistent)

    vcfg = vcfg or VerifyConfig()
    mt = match_descriptors(kq.features.desc, kc.features.desc, vcfg)
    yaw = len(yaw_consistent(kq.features.levelled_bearings()[mt.query],
                             kc.features.levelled_bearings()[mt.candidate], vcfg.yaw_window))
    v = verify(kq.features, kc.features, vcfg)
    true = None
    if gt_cand_T_query is not None:      # the matches that the true pose confirms
        X, b = kq.features.points[mt.query], kc.features.bearings[mt.candidate]
        true = int((bearing_angles(gt_cand_T_query, X, b) < vcfg.inlier_angle).sum())
    row = {"features": [len(kq.features), len(kc.features)], "matches": len(mt),
           "true_matches": true, "yaw_agree": yaw, "inliers": v.n_inliers, "verified": bool(v.ok),
           "reason": v.reason, "registered": None}
    T_pnp = v.candidate_T_query
    T_icp = None
    if v.ok:
        T_icp, info = register(kq.cloud, kc.cloud, T_pnp, ccfg or CheckConfig())
        row["registered"], row["icp"] = T_icp is not None, info
    for name, T in (("pnp", T_pnp if v.ok else None), ("icp", T_icp)):
        if T is not None and gt_cand_T_query is not None:
            E = np.linalg.inv(gt_cand_T_query) @ T
            row[f"{name}_error_m"] = round(float(np.linalg.norm(E[:3, 3])), 3)
            row[f"{name}_error_deg"] = round(rotation_deg(E), 2)
    row["loop"] = bool(v.ok and T_icp is not None)
    return row


def run(real: Path = REAL, densifier: str = "ip_basic", fov=OS0_FOV, level_deg: float | None = None,
        intensity: str = "range", g3reg: bool = True) -> list[dict]:
    """The rows of the table (module docstring); ``level_deg`` None: the keyframes' default."""
    from apps.loop_closure.check import rotation_deg
    from apps.loop_closure.keyframes import KeyframeConfig, level_rotation
    from superlidar.io import read_point_file
    from superlidar.scan import Scan

    extra = {} if level_deg is None else {"level_deg": float(level_deg)}
    base = Path(real) / BALM
    poses = balm_poses(base / "alidarPose.csv")
    frames = sorted({f for g in GROUPS.values() for f in g})
    scale = dataset_scale(base, frames) if intensity == "range" else None
    kf, world = {}, {}
    for name, fr in GROUPS.items():
        kcfg = KeyframeConfig(sweeps=len(fr), densifier=densifier, distance=1e9, angle_deg=1e9,
                              fov_down_deg=fov[0], fov_up_deg=fov[1], **extra)
        kf[name] = keyframe(balm_scans(base, fr, intensity, scale), poses[list(fr)], kcfg)
        world[name] = kf[name].odom_pose
    rows = []
    for q, c, what in PAIRS:
        gt = np.linalg.inv(world[c]) @ world[q]
        tilt = "/".join(f"{level_rotation(world[k])[1]:.0f}" for k in (q, c))
        rows.append({"data": "BALM OS0-64", "query": q, "candidate": c, "pair": what,
                     "gt_distance_m": round(float(np.linalg.norm(gt[:3, 3])), 2),
                     "gt_rotation_deg": round(rotation_deg(gt), 1), "tilt_deg": tilt,
                     **compare(kf[q], kf[c], gt)})
    if g3reg:
        lv = Path(real) / G3REG
        kl = {}
        for name in ("source", "target"):
            s = read_point_file(lv / f"{name}.pcd")
            kcfg = KeyframeConfig(sweeps=1, densifier=densifier, distance=1e9, angle_deg=1e9, **extra)
            kl[name] = keyframe([Scan(s.xyz, s.intensity, None, 0.0)], [np.eye(4)], kcfg)
        rows.append({"data": "G3Reg Livox Horizon", "query": "source", "candidate": "target",
                     "pair": "same place (no ground truth)", "gt_distance_m": None,
                     "gt_rotation_deg": None, **compare(kl["source"], kl["target"])})
    return rows


COLUMNS = ["data", "pair", "gt_distance_m", "gt_rotation_deg", "tilt_deg", "matches", "true_matches", "yaw_agree",
           "inliers", "verified", "registered", "pnp_error_m", "pnp_error_deg", "icp_error_m", "icp_error_deg",
           "reason"]


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m evaluation.loops_real",
                                 description=__doc__.splitlines()[0],
                                 formatter_class=argparse.ArgumentDefaultsHelpFormatter)
    ap.add_argument("--real", default=str(REAL), help="the real-data folder")
    ap.add_argument("--densifier", default="ip_basic", choices=("ip_basic", "model", "none"))
    ap.add_argument("--fov", default="%g,%g" % OS0_FOV,
                    help="the BALM keyframes' vertical field of view, DOWN,UP deg (the MID-360's: -7,52)")
    ap.add_argument("--level-deg", type=float, default=None,
                    help="keyframes.level_deg (negative: never levelled; default: the config's)")
    ap.add_argument("--intensity", default="range", choices=("range", "raw"))
    ap.add_argument("--threads", type=int, default=2)
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args(argv)
    import cv2
    import torch

    from superlidar.errors import InputError

    cv2.setNumThreads(1)
    torch.set_num_threads(args.threads)
    try:
        fov = tuple(float(v) for v in args.fov.split(","))
        if len(fov) != 2:
            raise ValueError
    except ValueError:
        raise InputError(f"--fov must be DOWN,UP in degrees, not {args.fov!r}") from None
    if not (Path(args.real) / BALM).is_dir():
        raise InputError(f"{Path(args.real) / BALM}: no such folder")
    rows = run(Path(args.real), args.densifier, fov, args.level_deg, args.intensity)
    print(f"densifier {args.densifier}; BALM fov {fov[0]:g}..{fov[1]:g} deg; intensity "
          f"{args.intensity}; level_deg {args.level_deg if args.level_deg is not None else 'default'}")
    print("| " + " | ".join(COLUMNS) + " |")
    print("|" + "---|" * len(COLUMNS))
    for r in rows:
        print("| " + " | ".join("-" if r.get(k) is None else str(r.get(k)) for k in COLUMNS) + " |")
    if args.json:
        from superlidar.io.atomic import write_json

        write_json(args.json, {"densifier": args.densifier, "fov": list(fov),
                               "intensity": args.intensity, "level_deg": args.level_deg, "rows": rows})
    return 0


if __name__ == "__main__":
    import sys

    from superlidar.errors import InputError

    try:
        raise SystemExit(main())
    except InputError as exc:
        print(f"superlidar: error: {exc}", file=sys.stderr)
        raise SystemExit(2)
