"""Which densifier blocks to run in int8: time and scores of block sets against fp32.

For each ``--sets`` entry (a comma list of blocks of ``densifier/int8.py``, or ``shipped`` for the
calibration beside the weights), the observers are calibrated on ``--views`` sparse train images
of ``--data`` (as ``superlidar quantize densifier`` does), then the fp32 network and every int8
copy densify one test image in turn, alternated in one process (the order reversed every round,
so that the host's drift falls on all alike), and the masked L2 and L3 PSNR of each on the test
split are printed (the same masks as ``superlidar bench densify``'s masked protocol).

    python benchmarks/densifier_int8_blocks.py --data DATA [--mode pano] [--reps 12]
        [--sets shipped enc.1,enc.2,enc.3,dec.0,dec.1,dec.2 ...] [--weights W]
"""

from __future__ import annotations

import argparse
import copy
import time

import numpy as np
import torch


def _sets(args, model, weights):
    from densifier.int8 import calibrate_densifier, load_calibration, quantize_densifier, train_views

    views = None
    out = {}
    for spec in args.sets:
        if spec == "shipped":
            observers = load_calibration(weights)
            if observers is None:
                raise SystemExit(f"no calibration beside {weights}")
        else:
            if views is None:
                views, _ = train_views(args.data, args.views, 0, args.mode)
            observers = calibrate_densifier(model, views, tuple(spec.split(",")))   # restores model
        out[spec] = quantize_densifier(copy.deepcopy(model), observers).to(memory_format=torch.channels_last)
    return out


def _scores(model, samples, root):
    from evaluation import metrics as M

    l2, l3 = [], []
    with torch.inference_mode():
        for s in samples:
            z = np.load(root / s["path"])
            out = model(torch.from_numpy(z["sparse_5_intensity"])[None, None],
                        torch.from_numpy(z["sparse_5_depth"])[None, None])
            valid = z["dense_depth"] > 0
            l2.append(M.psnr(out["intensity"][0, 0].clamp(0, 1).numpy(), z["dense_intensity"], valid))
            if "compensated" in out:
                refl = z["reflectance"]
                l3.append(M.psnr(out["compensated"][0, 0].clamp(0, 1).numpy(), refl, refl > 0))
    return float(np.mean(l2)), (float(np.mean(l3)) if l3 else float("nan"))


def main(argv=None) -> int:
    from pathlib import Path

    from densifier.data import read_manifest
    from densifier.infer import SHIPPED, build_from_checkpoint, load_checkpoint

    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--data", required=True, help="a densifier dataset (superlidar dataset build)")
    p.add_argument("--mode", choices=("pano", "views"), default="pano")
    p.add_argument("--weights", default=None, help="densifier weights (default: the shipped ones)")
    p.add_argument("--sets", nargs="+", default=["shipped", "enc.1,enc.2,enc.3,dec.0,dec.1,dec.2"])
    p.add_argument("--views", type=int, default=32, help="train images the observers see")
    p.add_argument("--reps", type=int, default=12)
    p.add_argument("--threads", type=int, default=2)
    args = p.parse_args(argv)
    torch.set_num_threads(args.threads)
    root = Path(args.data)
    weights = Path(args.weights) if args.weights else SHIPPED[args.mode]
    model = build_from_checkpoint(load_checkpoint(weights), weights).eval()
    models = {"fp32": copy.deepcopy(model).to(memory_format=torch.channels_last), **_sets(args, model, weights)}
    test = [s for s in read_manifest(root)["samples"] if s["split"] == "test" and s["kind"] == "static"
            and (s["view"] == "pano") == (args.mode == "pano")]
    z = np.load(root / test[0]["path"])
    x = (torch.from_numpy(z["sparse_5_intensity"])[None, None], torch.from_numpy(z["sparse_5_depth"])[None, None])
    times = {k: [] for k in models}
    with torch.inference_mode():
        for m in models.values():
            for _ in range(2):
                m(*x)
        for r in range(args.reps):
            for k in (list(models) if r % 2 == 0 else list(models)[::-1]):
                t = time.perf_counter()
                models[k](*x)
                times[k].append(1000 * (time.perf_counter() - t))
    print(f"{args.mode}, {len(test)} static test images, {args.reps} alternated forwards each, "
          f"{args.threads} threads")
    print(f"{'blocks in int8':58s} {'median ms':>9s} {'min ms':>7s} {'L2 dB':>7s} {'L3 dB':>7s}")
    for k, m in models.items():
        l2, l3 = _scores(m, test, root)
        print(f"{k[:58]:58s} {np.median(times[k]):9.1f} {min(times[k]):7.1f} {l2:7.3f} {l3:7.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
