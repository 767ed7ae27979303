"""Loop closure on the real revisits in ``../shared/data/real`` (issue 6: "report what happens").

* BALM 2.0 real-world (Ouster OS0-64, with poses): the revisit of frames 113-115 by 174-176
  (about 2.3 m apart, about 100 deg of rotation), against a place the drive never revisits (frames
  0-2, the start). Each group of frames is fused with its ground-truth poses into one keyframe
  (as the pipeline fuses 5 odometry-registered sweeps), projected to the 1380 x 240 panorama
  (the MID-360's field of view, which the shipped densifier knows; the OS0's rows outside it are
  dropped), densified, and compared by every method.
* G3Reg Livox Horizon pair (same place, no ground truth): one keyframe each.

For each pair: ORB matches, PnP inliers, whether verification and the geometric check
(:mod:`apps.loop_closure.check`, registration test) pass, the PnP / ICP pose error against the
ground truth where there is one, and the ISC / IRIS / Scan Context similarities with their
acceptance thresholds. Run from the repository root::

    python benchmarks/loops_real.py [--densifier model|ip_basic] [--json FILE]
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
REAL = ROOT.parent / "shared" / "data" / "real"


def balm_poses(path: Path) -> np.ndarray:
    """(N, 4, 4) poses of ``alidarPose.csv`` (4 lines of ``a,b,c,d,`` each; [3][3] is the stamp)."""
    rows = [[float(v) for v in ln.strip().rstrip(",").split(",")] for ln in path.read_text().splitlines()
            if ln.strip()]
    M = np.asarray(rows, dtype=np.float64).reshape(-1, 4, 4)
    M[:, 3, :] = (0.0, 0.0, 0.0, 1.0)
    return M


def ouster_to_livox_scale(intensity: np.ndarray) -> np.ndarray:
    """Ouster counts (1..~3000) to the 0..255 range the pipeline expects: the 99th percentile
    maps to 255 (a linear rescale; the real calibration of an OS0 is unknown here)."""
    p99 = float(np.percentile(intensity, 99)) or 1.0
    return np.clip(intensity * (255.0 / p99), 0.0, 255.0).astype(np.float32)


def balm_group(frames, poses, base: Path):
    from superlidar.io import read_point_file
    from superlidar.scan import Scan

    scans = []
    for k, f in enumerate(frames):
        s = read_point_file(base / f"full{f}.pcd")
        keep = np.linalg.norm(s.xyz, axis=1) < 100.0          # a few far outliers (PROVENANCE)
        scans.append(Scan(s.xyz[keep], ouster_to_livox_scale(s.intensity[keep]), None, 0.1 * k))
    return scans, [poses[f] for f in frames]


def compare(kq, kc, gt_cand_T_query, baselines, thresholds):
    from apps.loop_closure.check import CheckConfig, register, rotation_deg
    from apps.loop_closure.verify import verify

    v = verify(kq.features, kc.features)
    row = {"matches": int(len(v.matches)), "inliers": int(v.n_inliers), "verified": bool(v.ok),
           "reason": v.reason}
    T_pnp = v.candidate_T_query
    if T_pnp is not None:
        T_icp, info = register(kq.cloud, kc.cloud, T_pnp, CheckConfig())
        row["icp"] = info
        row["registered"] = T_icp is not None
        for name, T in (("pnp", T_pnp), ("icp", T_icp)):
            if T is not None and gt_cand_T_query is not None:
                E = np.linalg.inv(gt_cand_T_query) @ T
                row[f"{name}_error_m"] = round(float(np.linalg.norm(E[:3, 3])), 3)
                row[f"{name}_error_deg"] = round(rotation_deg(E), 2)
    for name, m in baselines.items():
        s, _ = m.similarity(kq.descriptors[name], kc.descriptors[name])
        row[name] = round(float(s), 4)
        row[f"{name}_accepts"] = bool(s > thresholds[name])
    return row


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--densifier", default="model", choices=("model", "ip_basic", "none"))
    ap.add_argument("--json", default=None, help="write the rows here")
    args = ap.parse_args(argv)
    import cv2
    import torch

    cv2.setNumThreads(1)
    torch.set_num_threads(2)
    from apps.loop_closure.check import rotation_deg
    from apps.loop_closure.detect import DetectConfig
    from apps.loop_closure.experiment import make_baselines
    from apps.loop_closure.keyframes import KeyframeConfig, build_keyframes
    from superlidar.io import read_point_file
    from superlidar.scan import Scan

    baselines = make_baselines()
    thresholds = DetectConfig().thresholds
    methods = ("ours",) + tuple(baselines)

    def keyframe(scans, poses):
        rel = [np.linalg.inv(poses[0]) @ P for P in poses]
        cfg = KeyframeConfig(sweeps=len(scans), densifier=args.densifier, distance=1e9, angle_deg=1e9)
        ks = build_keyframes([scans], cfg, methods=methods, baselines=baselines,
                             odometry_poses=[np.asarray(rel)], progress=False)
        return ks.keyframes[-1]

    rows = []
    base = REAL / "balm_ouster_os0_realworld"
    poses = balm_poses(base / "alidarPose.csv")
    groups = {"113-115": (113, 114, 115), "174-176": (174, 175, 176), "0-2": (0, 1, 2)}
    kf, world = {}, {}
    for name, fr in groups.items():
        scans, P = balm_group(fr, poses, base)
        kf[name] = keyframe(scans, P)
        world[name] = P[-1]                                   # the keyframe is the last frame
    for q, c, what in (("174-176", "113-115", "revisit"), ("174-176", "0-2", "other place"),
                       ("113-115", "0-2", "other place")):
        gt = np.linalg.inv(world[c]) @ world[q]
        r = {"data": "BALM OS0-64", "query": q, "candidate": c, "pair": what,
             "gt_distance_m": round(float(np.linalg.norm(gt[:3, 3])), 2),
             "gt_rotation_deg": round(rotation_deg(gt), 1),
             **compare(kf[q], kf[c], gt, baselines, thresholds)}
        rows.append(r)

    lv = REAL / "g3reg_livox_horizon_pair"
    kl = {}
    for name in ("source", "target"):
        s = read_point_file(lv / f"{name}.pcd")
        kl[name] = keyframe([Scan(s.xyz, s.intensity, None, 0.0)], [np.eye(4)])
    rows.append({"data": "G3Reg Livox Horizon", "query": "source", "candidate": "target",
                 "pair": "same place (no ground truth)", "gt_distance_m": None, "gt_rotation_deg": None,
                 **compare(kl["source"], kl["target"], None, baselines, thresholds)})

    cols = ["data", "pair", "gt_distance_m", "gt_rotation_deg", "matches", "inliers", "verified",
            "registered", "pnp_error_m", "pnp_error_deg", "isc", "iris", "sc", "reason"]
    print(f"densifier: {args.densifier}; thresholds: isc > {thresholds['isc']}, iris > "
          f"{thresholds['iris']}, sc > {thresholds['sc']}")
    print("| " + " | ".join(cols) + " |")
    print("|" + "---|" * len(cols))
    for r in rows:
        print("| " + " | ".join("-" if r.get(k) is None else str(r.get(k)) for k in cols) + " |")
    if args.json:
        from superlidar.io.atomic import write_json

        write_json(args.json, {"densifier": args.densifier, "rows": rows})
    return 0


if __name__ == "__main__":
    sys.exit(main())
