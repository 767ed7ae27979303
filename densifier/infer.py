"""Densifier inference: the shipped weights loaded, a sparse (I, D) pair densified into L2, D2 and the
calibrated L3 (``Densifier``); the checkpoint reader the other commands use.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from superlidar.errors import InputError
from superlidar.precision import use_bf16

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
    """A densifier checkpoint dict (``arch``, ``kwargs``, ``state_dict``, ``mode``...), read
    safely (:func:`superlidar.checkpoint.load_checkpoint`); InputError if it is not one."""
    from superlidar.checkpoint import load_checkpoint as load

    return load(path, "densifier")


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
    from superlidar.checkpoint import save_checkpoint

    ckpt = load_checkpoint(src)
    save_checkpoint(dst, "densifier", {k: v for k, v in ckpt.items() if k not in ("optimizer", "torch_rng")})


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
