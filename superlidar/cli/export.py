"""`superlidar export-onnx`: the densifier as an ONNX graph, checked with onnxruntime."""

from __future__ import annotations

import argparse
from pathlib import Path

from superlidar.errors import InputError


def add_export_onnx_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--weights", default=None, help="checkpoint (default: weights/densifier_<mode>.pt)")
    p.add_argument("--mode", choices=("pano", "views"), default="pano")
    p.add_argument("--out", required=True, help="output .onnx file")
    p.add_argument("--height", type=int, default=240)
    p.add_argument("--width", type=int, default=None, help="default 1380 (pano) or 480 (views)")
    p.add_argument("--batch", type=int, default=None, help="default 1 (pano) or 4 (views)")
    p.add_argument("--no-check", action="store_true", help="skip the onnxruntime comparison")


def run_export_onnx(args) -> int:
    """Export a trained densifier to ONNX (fp32, fixed image size) and check it with onnxruntime."""
    from densifier.export import export_onnx
    from densifier.infer import SHIPPED, build_from_checkpoint, load_checkpoint

    path = args.weights or SHIPPED[args.mode]
    if args.weights is None and not Path(path).is_file():
        raise InputError(f"no shipped weights at {path}; pass --weights")
    ckpt = load_checkpoint(path)
    mode = ckpt.get("mode", args.mode)
    width = args.width or (1380 if mode == "pano" else 480)
    batch = args.batch or (1 if mode == "pano" else 4)
    model = build_from_checkpoint(ckpt, path)
    res = export_onnx(model, args.out, args.height, width, batch, check=not args.no_check)
    msg = f"wrote {args.out} ({ckpt['arch']}, {batch}x1x{args.height}x{width})"
    if "max_abs_diff" in res:
        msg += "; onnxruntime vs torch max |diff| " + ", ".join(f"{k} {v:.2e}" for k, v in res["max_abs_diff"].items())
    print(msg)
    return 0
