"""Median forward time of the densifier (U-Net + AFM + DCM) on one 1380x240 panorama and on the
four 240x480 views (on CPU one at a time, as densifier.Densifier runs them: a bf16 batch of 4
was ~10x slower per image here; on GPU as one batch), fp32 and bf16 autocast, on N CPU threads (and the GPU if any);
and int8 on the CPU (``densifier/int8.py``: the blocks of the calibration beside ``--weights``
where there is one, else the default inner blocks calibrated on 4 random inputs, which sets the
scales, not the speed).

    python -m evaluation.speed.densifier [--threads 2] [--width 16] [--reps 15] [--weights P]
                                         [--json FILE]

Random weights unless --weights (the time does not depend on the values). Inputs are 30 %-filled
sparse images. Every configuration runs ``--warmup`` times first; the reported figure is the
median of ``--reps`` runs (min and max too). The shared machine's other jobs inflate the times: run
it on a quiet machine and look at the minimum as well.
"""

from __future__ import annotations

import argparse
import platform
import time

import numpy as np
import torch


def _inputs(b, h, w, device):
    g = torch.Generator().manual_seed(0)
    mask = (torch.rand(b, 1, h, w, generator=g) < 0.3).float()
    I = torch.rand(b, 1, h, w, generator=g) * mask
    D = (1 + 30 * torch.rand(b, 1, h, w, generator=g)) * mask
    return I.to(device), D.to(device)


def time_model(model, b, h, w, device, bf16, reps, warmup):
    I, D = _inputs(b, h, w, device)
    ctx = (lambda: torch.autocast(device_type=device.type, dtype=torch.bfloat16)) if bf16 else \
        (lambda: torch.autocast(device_type=device.type, enabled=False))
    ts = []
    with torch.inference_mode():
        for i in range(warmup + reps):
            if device.type == "cuda":
                torch.cuda.synchronize()
            t = time.perf_counter()
            with ctx():
                if device.type == "cpu":  # as Densifier does: one image at a time on CPU
                    outs = [model(I[j:j + 1], D[j:j + 1]) for j in range(len(I))]
                else:
                    outs = [model(I, D)]
            _ = [o.get("compensated", o["intensity"]) for o in outs]
            if device.type == "cuda":
                torch.cuda.synchronize()
            if i >= warmup:
                ts.append(time.perf_counter() - t)
    ts = np.array(ts) * 1000
    return {"median_ms": float(np.median(ts)), "min_ms": float(ts.min()), "max_ms": float(ts.max())}


def int8_copy(model, weights, h, w):
    """A copy of ``model`` with its U-Net blocks in int8 (``densifier/int8.py``)."""
    import copy

    from densifier.int8 import calibrate_densifier, load_calibration, quantize_densifier

    q = copy.deepcopy(model).cpu()
    observers = load_calibration(weights) if weights else None
    if observers is None:
        I, D = _inputs(4, h, w, torch.device("cpu"))
        observers = calibrate_densifier(q, [(I[j, 0].numpy(), D[j, 0].numpy()) for j in range(4)])
    return quantize_densifier(q, observers).to(memory_format=torch.channels_last)


def pano_rows(weights=None, threads: int = 2, reps: int = 15, warmup: int = 3) -> list[dict]:
    """The panorama target's rows: ``Densifier.densify`` end to end (numpy in and out, batch 1,
    ``precision auto``) of ``weights`` (None: shipped) and IP-basic (fast) on the same 30 %-filled
    240 x 1380 input, median / min / max ms over ``reps`` runs after ``warmup``."""
    import cv2

    from densifier import Densifier
    from densifier.baselines import ip_basic
    from superlidar.precision import bf16_supported

    torch.set_num_threads(threads)
    cv2.setNumThreads(threads)
    I, D = (t[0, 0].numpy() for t in _inputs(1, 240, 1380, torch.device("cpu")))
    dn = Densifier.load(weights, mode="pano", precision="auto", threads=threads)
    rows = []
    for what, fn, prec in (("ours", lambda: dn.densify(I, D), dn.precision),
                           ("ip_fast", lambda: ip_basic(I, D, wrap=True, mode="fast"), "fp32")):
        ts = []
        for i in range(warmup + reps):
            t = time.perf_counter()
            fn()
            if i >= warmup:
                ts.append((time.perf_counter() - t) * 1e3)
        rows.append({"what": what, "input": "1x240x1380", "precision": prec, "threads": threads,
                     "bf16_native": bf16_supported("cpu"), "median_ms": float(np.median(ts)),
                     "min_ms": float(np.min(ts)), "max_ms": float(np.max(ts)), "reps": reps})
    return rows


def main(argv=None) -> int:
    from densifier.infer import build_from_checkpoint, load_checkpoint
    from densifier.model import SuperDensifier, count_parameters

    p = argparse.ArgumentParser(prog="python -m evaluation.speed.densifier",
                                description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--width", type=int, default=16)
    p.add_argument("--reps", type=int, default=15)
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--weights", default=None)
    p.add_argument("--no-afm", action="store_true")
    p.add_argument("--no-dcm", action="store_true")
    p.add_argument("--json", default=None)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    results = {"threads": args.threads, "cpu": platform.processor() or platform.machine(),
               "torch": torch.__version__, "runs": []}
    devices = [torch.device("cpu")] + ([torch.device("cuda")] if torch.cuda.is_available() else [])
    for view in ("pano", "views"):
        if args.weights:
            model = build_from_checkpoint(load_checkpoint(args.weights), args.weights)
        else:
            model = SuperDensifier(width=args.width, afm=not args.no_afm, dcm=not args.no_dcm,
                                   circular=view == "pano", geometry="pano" if view == "pano" else "view")
        model.eval()
        b, h, w = (1, 240, 1380) if view == "pano" else (4, 240, 480)
        for dev in devices:
            m = model.to(dev)
            if dev.type == "cpu":
                m = m.to(memory_format=torch.channels_last)
            precisions = ("fp32", "bf16") + (("int8",) if dev.type == "cpu" else ())
            for prec in precisions:
                run_m = int8_copy(m, args.weights, h, w) if prec == "int8" else m
                r = time_model(run_m, b, h, w, dev, prec == "bf16", args.reps, args.warmup)
                name = torch.cuda.get_device_name(0) if dev.type == "cuda" else f"cpu x{args.threads}"
                row = {"input": f"{b}x{h}x{w}", "view": view, "device": name, "precision": prec,
                       "params": count_parameters(m), **r}
                results["runs"].append(row)
                print(f"{view:5s} {row['input']:>11s} {name:12s} {prec}: median {r['median_ms']:7.1f} ms "
                      f"(min {r['min_ms']:.1f}, max {r['max_ms']:.1f}); {row['params']} params")
    if args.json:
        from superlidar.io.atomic import write_json
        write_json(args.json, results)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
