"""What the first call of the lane replay's networks costs (why ``LanePipeline.warm_up`` runs
them once before the stream): the views densifier and the lane network timed on four calls in a
row on one random sparse view, for each precision, in a fresh pipeline.

    python benchmarks/lanes_first_call.py [--threads 2] [--precisions int8 fp32]
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    p.add_argument("--threads", type=int, default=2)
    p.add_argument("--precisions", nargs="+", default=["int8", "fp32"])
    p.add_argument("--calls", type=int, default=4)
    args = p.parse_args(argv)

    import torch

    from apps.lanes.model import encode_input
    from apps.lanes.replay import LanePipeline

    torch.set_num_threads(args.threads)
    for precision in args.precisions:
        pipe = LanePipeline(precision=precision)
        H, W = pipe.model.cfg.img_h, pipe.model.cfg.img_w
        rng = np.random.default_rng(0)
        hit = rng.random((H, W)) < 0.1
        inten = (rng.random((H, W)) * hit).astype(np.float32)
        depth = (rng.uniform(2, 40, (H, W)) * hit).astype(np.float32)
        calls = []
        for _ in range(args.calls):
            t0 = time.perf_counter()
            d = pipe.densifier.densify(inten, depth)
            t1 = time.perf_counter()
            pipe.network(encode_input(d.intensity, d.depth))
            calls.append(f"{1000 * (t1 - t0):.0f} + {1000 * (time.perf_counter() - t1):.0f}")
        print(f"{pipe.precision}: densifier + lane network ms, calls 1..{args.calls}: {', '.join(calls)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
