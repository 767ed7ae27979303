"""Stream a bag through odometry fusion and the densifier: dense L2, D2 and calibrated L3 images.

For every sweep from the N-th on, the last N sweeps are fused in the newest sweep's frame with
KISS-ICP poses (paper Eq. 4), projected (panorama or the four virtual cameras) and densified. Each
output frame is ``frame_NNNNNN.npz`` with float32 images ``sparse_intensity``, ``sparse_depth``,
``intensity`` (L3, compensated), ``raw_intensity`` (L2) and ``depth`` (D2, metres) (views: each key
prefixed ``front_``, ``left_``, ...), plus 8-bit PNG previews. The folder appears only when complete.
"""

from __future__ import annotations

import argparse
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from superlidar.errors import InputError
from superlidar.precision import add_precision_argument, use_bf16

WEIGHTS_DIR = Path(__file__).resolve().parents[1] / "weights"
SHIPPED = {"pano": WEIGHTS_DIR / "densifier_pano.pt", "views": WEIGHTS_DIR / "densifier_views.pt"}
VIEWS = ("front", "left", "back", "right")


@dataclass
class DensifyResult:
    """float32 images, shaped like the input: ``intensity`` L3 (compensated, in [0, 1]; equals L2
    for a model without DCM), ``raw_intensity`` L2 in [0, 1], ``depth`` D2 in metres."""

    intensity: np.ndarray
    raw_intensity: np.ndarray
    depth: np.ndarray


def load_checkpoint(path: str | Path) -> dict:
    """A checkpoint dict (``arch``, ``kwargs``, ``state_dict``, ``mode``...); InputError if it is
    not one."""
    import pickle
    import zipfile

    import torch

    path = Path(path)
    if not path.is_file():
        raise InputError(f"{path}: no such weights file")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except (RuntimeError, OSError, EOFError, ValueError, pickle.UnpicklingError,
            zipfile.BadZipFile, AttributeError, KeyError, IndexError, TypeError) as exc:
        raise InputError(f"{path}: not a readable densifier checkpoint "
                         f"({type(exc).__name__}: {str(exc).splitlines()[0][:120] if str(exc) else ''})") from None
    if not isinstance(ckpt, dict) or not {"arch", "kwargs", "state_dict"} <= set(ckpt):
        raise InputError(f"{path}: not a densifier checkpoint (needs arch, kwargs, state_dict)")
    return ckpt


def build_from_checkpoint(ckpt: dict, path: str | Path = "checkpoint"):
    """Rebuild the network of a checkpoint and load its weights (InputError on any mismatch)."""
    from densifier.model import V1_KWARGS
    from densifier.registry import build_model

    kwargs = dict(ckpt["kwargs"])
    if ckpt["arch"] == "ours" and int(ckpt.get("model_version", 1)) == 1:
        kwargs = {**V1_KWARGS, **kwargs}  # first shipped weights: their DCM variant
    try:
        model = build_model(ckpt["arch"], **kwargs)
    except (KeyError, TypeError, ValueError, ImportError) as exc:
        raise InputError(f"{path}: cannot build arch {ckpt.get('arch')!r} ({exc})") from None
    try:
        model.load_state_dict(ckpt["state_dict"], strict=True)
    except (RuntimeError, KeyError, TypeError, AttributeError) as exc:
        first = str(exc).strip().splitlines()
        raise InputError(f"{path}: weights do not fit arch {ckpt['arch']!r} "
                         f"({first[1].strip() if len(first) > 1 else first[0][:160]})") from None
    return model.eval()


def ship_weights(src: str | Path, dst: str | Path) -> None:
    """Copy a training checkpoint without its optimizer state (for ``weights/``)."""
    import torch

    from superlidar.io.atomic import atomic_path

    ckpt = load_checkpoint(src)
    keep = {k: v for k, v in ckpt.items() if k not in ("optimizer", "torch_rng")}
    with atomic_path(dst, suffix=".pt") as tmp:
        torch.save(keep, tmp)


class Densifier:
    """Trained densifier for inference: ``Densifier.load().densify(intensity, depth)``."""

    def __init__(self, model, ckpt: dict, device: str = "cpu", precision: str = "auto",
                 path: str | Path | None = None):
        import torch

        self.model, self.path = model, path
        self.arch, self.kwargs = ckpt["arch"], dict(ckpt["kwargs"])
        self.mode = ckpt.get("mode", "pano")
        self.info = {k: ckpt.get(k) for k in ("step", "train", "val") if k in ckpt}
        self.device = torch.device(device)
        if self._int8_blocks(precision, path) is not None:   # the blocks calibrated beside the weights
            precision, self.bf16 = "int8", False
        elif precision == "int8":
            from densifier.int8 import calibration_path

            raise InputError(f"no int8 calibration for {Path(str(path)).name} on {self.device.type} "
                             f"(looked for {calibration_path(str(path))}); make one with "
                             f"`superlidar quantize densifier --data DIR --weights {path}`")
        else:
            self.bf16 = use_bf16(precision, self.device.type)
        self.precision = "int8" if precision == "int8" else ("bf16" if self.bf16 else "fp32")
        self.model.to(self.device)
        if self.device.type == "cpu":
            self.model.to(memory_format=torch.channels_last)

    def _int8_blocks(self, precision: str, path) -> list[str] | None:
        """Quantize the model from the calibration beside ``path`` where ``precision`` asks for
        int8, or is ``auto`` on a CPU without native bf16; the blocks now in int8, or None."""
        from superlidar.precision import bf16_supported

        if path is None or self.device.type != "cpu" or precision not in ("int8", "auto") or \
                (precision == "auto" and bf16_supported("cpu")):
            return None
        from densifier.int8 import apply_calibration

        return apply_calibration(self.model, path, say_stale=precision == "auto")

    @classmethod
    def load(cls, path: str | Path | None = None, mode: str = "pano", device: str = "cpu",
             precision: str = "auto", threads: int | None = None) -> "Densifier":
        """Load ``path`` (None = the shipped ``weights/densifier_{mode}.pt``)."""
        import torch

        if mode not in SHIPPED:
            raise InputError(f"mode {mode!r}: choose pano or views")
        if path is None:
            path = SHIPPED[mode]
            if not path.is_file():
                raise InputError(f"no shipped weights at {path}; train them with "
                                 f"`superlidar train densifier --mode {mode}` or pass a weights file")
        if threads:
            torch.set_num_threads(int(threads))
        ckpt = load_checkpoint(path)
        return cls(build_from_checkpoint(ckpt, path), ckpt, device, precision, path)

    def forward(self, intensity: np.ndarray, depth: np.ndarray) -> dict:
        import contextlib

        import torch

        I = torch.from_numpy(np.ascontiguousarray(intensity, np.float32))[:, None].to(self.device)
        D = torch.from_numpy(np.ascontiguousarray(depth, np.float32))[:, None].to(self.device)
        ctx = torch.autocast(device_type=self.device.type, dtype=torch.bfloat16) if self.bf16 \
            else contextlib.nullcontext()
        with torch.inference_mode(), ctx:
            if self.device.type != "cpu" or len(I) == 1:
                return self.model(I, D)
            # CPU: one image at a time; oneDNN's bf16 kernels were ~10x slower per image on a
            # batch of four 240 x 480 views than on single images (measured, this AMX CPU)
            outs = [self.model(I[i:i + 1], D[i:i + 1]) for i in range(len(I))]
            return {k: torch.cat([o[k] for o in outs]) for k in outs[0]}

    def densify(self, intensity: np.ndarray, depth: np.ndarray) -> DensifyResult:
        """Dense L3, L2, D2 of sparse images (H, W) or a batch (B, H, W): intensity in [0, 1],
        depth in metres, 0 where empty."""
        intensity = np.asarray(intensity, dtype=np.float32)
        depth = np.asarray(depth, dtype=np.float32)
        if intensity.shape != depth.shape or intensity.ndim not in (2, 3):
            raise InputError(f"intensity {intensity.shape} and depth {depth.shape} must be equal "
                             f"(H, W) or (B, H, W) images")
        if min(intensity.shape[-2:]) < 1 or not (np.isfinite(intensity).all() and np.isfinite(depth).all()):
            raise InputError("intensity/depth images must be non-empty and finite")
        single = intensity.ndim == 2
        if single:
            intensity, depth = intensity[None], depth[None]
        out = self.forward(intensity, depth)
        L2 = out["intensity"].float().cpu().numpy()[:, 0]
        D2 = out["depth"].float().cpu().numpy()[:, 0]
        L3 = out["compensated"].float().cpu().numpy()[:, 0] if "compensated" in out else L2
        res = [np.ascontiguousarray(np.clip(L3, 0.0, 1.0), np.float32),
               np.ascontiguousarray(np.clip(L2, 0.0, 1.0), np.float32),
               np.ascontiguousarray(np.maximum(D2, 0.0), np.float32)]
        if single:
            res = [r[0] for r in res]
        return DensifyResult(*res)


# ------------------------------------------------------------------------------------------ #
# `superlidar densify BAG`


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("bag", help="ROS1 .bag, ROS2 bag folder (sqlite3 or MCAP) or .mcap file")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--frames", type=int, default=5, help="sweeps fused into one input (N)")
    p.add_argument("--mode", choices=("pano", "views"), default="pano")
    p.add_argument("--weights", default=None, help="checkpoint (default: weights/densifier_<mode>.pt)")
    p.add_argument("--topic", default=None, help="point-cloud topic (default: the only one)")
    p.add_argument("--stride", type=int, default=1, help="densify every k-th frame")
    p.add_argument("--max-frames", type=int, default=None, help="stop after this many output frames")
    p.add_argument("--pitch", type=float, default=0.0, help="virtual cameras' pitch (deg, down > 0)")
    from superlidar.project_cmd import add_fuse_arguments

    add_fuse_arguments(p)
    add_precision_argument(p, "auto: bf16 autocast where the device multiplies bf16 "
                           "natively, else int8 where the weights have a calibration beside them, "
                           "else fp32; int8: the densifier's calibrated blocks in int8, "
                           "from the calibration beside the weights (superlidar quantize densifier)")
    p.add_argument("--no-previews", action="store_true", help="skip the PNG previews")
    p.add_argument("--rrd", default=None, help="write a Rerun recording here")


def _preview(path: Path, rows: list[np.ndarray]) -> None:
    from superlidar.io.atomic import write_png

    img = np.concatenate([np.clip(r, 0, 1) for r in rows], 0)
    write_png(path, (img * 255 + 0.5).astype(np.uint8))


def run(args) -> int:
    from tqdm import tqdm

    from superlidar import viz
    from superlidar.io import read_scans
    from superlidar.io.atomic import atomic_path, save_npz
    from superlidar.accumulate import fused_stamp
    from superlidar.project_cmd import check_steady, fused_frames, project_images, resolve_fusion

    if args.frames < 1:
        raise InputError(f"--frames must be at least 1, got {args.frames}")
    if args.stride < 1:
        raise InputError(f"--stride must be at least 1, got {args.stride}")
    if not Path(args.bag).exists():
        raise InputError(f"{args.bag}: no such bag")
    dens = Densifier.load(args.weights, mode=args.mode, precision=args.precision)
    if dens.mode != args.mode:
        raise InputError(f"{dens.path}: weights were trained for mode {dens.mode!r}, not {args.mode!r}")
    names = ("",) if args.mode == "pano" else tuple(f"{v}_" for v in VIEWS)
    out = Path(args.out)
    steady, vertical = check_steady(args.steady), check_steady(args.vertical, "--vertical")
    written, t_net, poses = 0, [], []
    with viz.recording(args.rrd, "superlidar-densify") as rec, atomic_path(out, suffix="") as tmp:
        tmp.mkdir(parents=True)
        fuse, gyro = resolve_fusion(args.bag, args.fuse, args.frames, args.imu_topic)
        scans = tqdm(read_scans(args.bag, topic=args.topic), desc="densify", unit="sweep")
        for k, (i, scan, fused, T) in enumerate(fused_frames(scans, args.frames, fuse, gyro=gyro,
                                                                 steady=steady, vertical=vertical)):
            poses.append(T)
            if k % args.stride:
                continue
            imgs = project_images(fused, args.mode, args.pitch)
            I = np.stack([imgs[f"{n}intensity"] for n in names])
            D = np.stack([imgs[f"{n}depth"] for n in names])
            t0 = time.perf_counter()
            r = dens.densify(I, D)
            t_net.append(time.perf_counter() - t0)
            # ``pose`` holds at ``pose_stamp``, the instant the fused images show (mid newest sweep)
            arrays = {"stamp": np.float64(scan.stamp), "pose_stamp": np.float64(fused_stamp(scan)),
                      "pose": np.asarray(T, np.float64)}
            for j, n in enumerate(names):
                arrays.update({f"{n}sparse_intensity": I[j], f"{n}sparse_depth": D[j],
                               f"{n}intensity": r.intensity[j], f"{n}raw_intensity": r.raw_intensity[j],
                               f"{n}depth": r.depth[j]})
            stem = f"frame_{i:06d}"
            save_npz(tmp / f"{stem}.npz", **arrays)
            if not args.no_previews:
                for j, n in enumerate(names):
                    _preview(tmp / f"{stem}_{n or 'pano_'}preview.png",
                             [I[j], r.raw_intensity[j], r.intensity[j], r.depth[j] / 40.0])
            viz.set_frame(rec, i, scan.stamp)
            viz.log_pose(rec, f"{viz.WORLD}/sensor", T)
            viz.log_trajectory(rec, f"{viz.WORLD}/trajectory", poses)
            for j, n in enumerate(names):
                ent = f"densify/{n[:-1] or 'pano'}"
                viz.log_image(rec, f"{ent}/sparse", I[j])
                viz.log_image(rec, f"{ent}/L2", r.raw_intensity[j])
                viz.log_image(rec, f"{ent}/L3", r.intensity[j])
                viz.log_depth(rec, f"{ent}/D2", r.depth[j])
            written += 1
            if args.max_frames is not None and written >= args.max_frames:
                break
        if written == 0:
            raise InputError(f"{args.bag}: fewer than {args.frames} sweeps, no frame to densify")
    ms = 1000 * float(np.median(t_net))
    print(f"densified {written} frame(s) ({args.mode}, {args.frames} sweeps each, {fuse} fusion; network median "
          f"{ms:.0f} ms/frame, {dens.precision}) to {out}"
          + (f"; recording {args.rrd}" if args.rrd else ""))
    return 0
