"""Leave-points-out test on real Livox frames: project each frame, hide a seeded share of the
pixels that hold a return, densify the rest, and score the methods on the hidden pixels only
(their true intensity is known; no dense ground truth exists for these frames).

Frames (in ``--real DIR``, default the checkout's ``../shared/data/real``): the Livox Detection
CSV frame, the G3Reg Livox pair (two PCDs) and the CatchmentSci Mid-40 LAZ block. These sensors
look forward with a narrower field of view than the MID-360, so each cloud is first pitched up
(a rigid rotation about y) until its 1st-percentile elevation sits 1 deg above the image's lower
edge; then it is projected with the MID-360 panorama (or front virtual camera) used in training.
Only the masked protocol applies (the hidden pixels); SSIM is not defined on scattered pixels.
"""

from __future__ import annotations

from pathlib import Path

NAME = "bench real"
REAL_FILES = ("livox_detection_frame/test_data.csv", "g3reg_livox_horizon_pair/source.pcd",
              "g3reg_livox_horizon_pair/target.pcd", "catchmentsci_mid40/test.laz")


def add_arguments(p) -> None:
    from evaluation.runner import DEFAULT_REAL, add_common

    add_common(p, "ip_fast,ip_multi,ours", data_required=False)
    p.add_argument("--real", type=Path, default=DEFAULT_REAL, help="folder of the real sample data")
    p.add_argument("--files", nargs="+", default=list(REAL_FILES), help="point files under --real")
    p.add_argument("--hide", type=float, default=0.2, help="share of the returned pixels hidden")
    p.add_argument("--seed", type=int, default=0, help="seed of the hidden-pixel draw")
    p.add_argument("--max-range", type=float, default=100.0, help="drop returns farther than this (m)")


def pitch_up(xyz, lowest_deg: float, margin_deg: float = 1.0):
    """Rotate points about y so that their 1st-percentile elevation is ``lowest_deg + margin``;
    returns (points, pitch in degrees). Never pitches down."""
    import numpy as np

    elev = np.degrees(np.arctan2(xyz[:, 2], np.hypot(xyz[:, 0], xyz[:, 1])))
    a = max(0.0, lowest_deg + margin_deg - float(np.percentile(elev, 1)))
    t = np.radians(a)
    c, s = np.cos(t), np.sin(t)
    R = np.array([[c, 0.0, -s], [0.0, 1.0, 0.0], [s, 0.0, c]])  # x forward tilts toward +z
    return (xyz @ R.T).astype(np.float32), a


def project_real(path: Path, mode: str, max_range: float):
    """(intensity [0,1], depth m, pitch deg, returns) of one real file in the training geometry."""
    import numpy as np

    from superlidar.errors import InputError
    from superlidar.io import read_point_file
    from superlidar.projection import PanoramicProjection, VirtualCameraRig

    scan = read_point_file(path).cleaned()
    xyz, inten = np.asarray(scan.xyz, np.float32), np.asarray(scan.intensity, np.float32)
    keep = np.linalg.norm(xyz, axis=1) < max_range
    xyz, inten = xyz[keep], inten[keep]
    if len(xyz) < 100:
        raise InputError(f"{path}: only {len(xyz)} returns")
    pano = PanoramicProjection()
    xyz, pitch = pitch_up(xyz, pano.fov_down_deg)
    if mode == "pano":
        proj = pano.project(xyz, inten)
    else:
        proj = VirtualCameraRig().project_view(xyz, inten, "front")
    return proj.intensity, proj.depth, pitch, len(xyz)


def run(args) -> int:
    import numpy as np

    from evaluation import metrics as M
    from evaluation import runner as R
    from evaluation import tables as T
    from superlidar.errors import InputError

    if not 0.0 < args.hide < 1.0:
        raise InputError("--hide must be in (0, 1)")
    keys = R.parse_methods(args.methods)
    cpu = R.set_threads(args.threads)
    notes: list[str] = []
    methods = R.make_methods(keys, args.weights, args.mode, args.device, cpu, notes, args.bf16,
                             args.int8)
    files = [Path(args.real) / f for f in args.files][: args.limit or None]
    per: dict[str, dict[str, list]] = {m.key: {"psnr": [], "rmse": [], "mae": [], "drmse": [], "ms": []}
                                       for m in methods}
    rows, pitches = [], {}
    from superlidar.viz import recording

    with recording(args.rrd, "superlidar-bench-real") as rec:
        for k, path in enumerate(files):
            inten, depth, pitch, n = project_real(path, args.mode, args.max_range)
            pitches[str(path.relative_to(args.real) if path.is_relative_to(args.real) else path)] = round(pitch, 2)
            valid = depth > 0
            rng = np.random.default_rng(args.seed + k)
            hidden = valid & (rng.random(valid.shape) < args.hide)
            if hidden.sum() < 10:
                raise InputError(f"{path}: too few returned pixels to hide")
            si = np.where(hidden, 0.0, inten).astype(np.float32)
            sd = np.where(hidden, 0.0, depth).astype(np.float32)
            imgs = {"full": inten, "input": si}
            for m in methods:
                if k == 0:
                    m.run(si, sd)  # warm-up: first call allocates
                out, ms = R.timed(m, si, sd)
                imgs[m.key] = out["intensity"]
                pi = np.clip(out["intensity"], 0.0, 1.0)
                for key, val in (("psnr", M.psnr(pi, inten, hidden)), ("rmse", M.rmse(pi, inten, hidden)),
                                 ("mae", M.mae(pi, inten, hidden)), ("drmse", M.rmse(out["depth"], depth, hidden)),
                                 ("ms", ms)):
                    per[m.key][key].append(val)
                rows.append({"method": m.name, "protocol": "masked", "psnr": per[m.key]["psnr"][-1], "ssim": None,
                             "rmse": per[m.key]["rmse"][-1], "mae": per[m.key]["mae"][-1], "ms": ms,
                             "device": m.device, "file": path.name, "returns": n,
                             "hidden_pixels": int(hidden.sum()), "hide": args.hide,
                             "depth_rmse_m": per[m.key]["drmse"][-1]})
            R.log_images(rec, k, f"real/{path.stem}", imgs)
    for m in methods:
        d = per[m.key]
        rows.append({"method": m.name, "protocol": "masked", "psnr": float(np.mean(d["psnr"])), "ssim": None,
                     "rmse": float(np.mean(d["rmse"])), "mae": float(np.mean(d["mae"])),
                     "ms": float(np.median(d["ms"])), "device": m.device, "file": "mean",
                     "hide": args.hide, "depth_rmse_m": float(np.mean(d["drmse"]))})
    notes.append("scored on the hidden pixels only (masked protocol); the 'paper' protocol and SSIM need a "
                 "dense ground truth, which these frames do not have")
    notes.append(f"clouds pitched up by (deg): {pitches}")
    cols = ["file"] + list(T.BASE_COLUMNS)
    import hashlib

    head = T.header(T.command_line(NAME, args), None, mode=args.mode, hide=args.hide, seed=args.seed,
                    files=[str(f) for f in args.files])
    # no manifest here: the hash of the files' own hashes stands for it
    head["manifest_sha256"] = hashlib.sha256("\n".join(T.file_sha256(f) or "" for f in files).encode()).hexdigest()
    T.emit("Real Livox frames: leave-points-out", head, rows, cols, args.md, args.json, notes,
           pitch_deg=pitches)
    return 0
