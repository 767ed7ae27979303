"""python -m evaluation.learning_curve: every kept checkpoint of a run scored on a fresh seed's
test scenes (masked PSNR, 5-sweep input) at the CPU-seconds its log gives, beside IP-basic."""

import json
import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from densifier.synthetic import write_tiny_dataset
from evaluation import metrics as M

ROOT = Path(__file__).resolve().parents[1]
torch.set_num_threads(1)


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                OMP_NUM_THREADS="1")


@pytest.fixture(scope="module")
def run(tmp_path_factory):
    """A tiny run keeping a checkpoint every 2 steps (steps 2, 4, 6)."""
    from superlidar.cli import main

    tmp = tmp_path_factory.mktemp("lc")
    data = write_tiny_dataset(tmp / "ds")
    out = tmp / "run"
    assert main(["train", "densifier", "--data", str(data), "--out", str(out), "--set", "width=4",
                 "--set", "batch=1", "--precision", "fp32", "--threads", "1", "--no-progress",
                 "--set", "val_samples=1", "--set", "steps=6", "--set", "ckpt_every=2",
                 "--set", "keep_every=2"]) == 0
    return out


def test_learning_curve_scores_every_kept_checkpoint_at_its_cpu_seconds(run, tmp_path):
    from densifier.baselines import ip_basic
    from evaluation import runner as R

    cache = tmp_path / "cache"
    js, png = tmp_path / "lc.json", tmp_path / "lc.png"
    r = subprocess.run([sys.executable, "-m", "evaluation.learning_curve", str(run), "--seed", "77",
                        "--cache", str(cache), "--seed-sweeps-gt", "20", "--seed-scenes", "parking_lot_a",
                        "--threads", "1", "--json", str(js), "--png", str(png)],
                       env=_env(), capture_output=True, text=True, timeout=900)
    assert r.returncode == 0, r.stderr[-3000:]
    res = json.loads(js.read_text())
    assert png.stat().st_size > 5000 and res["seeds"] == [77] and res["protocol"] == "masked"
    (only,) = res["runs"]
    assert [p["step"] for p in only["points"]] == [2, 4, 6]
    samples = R.Dataset(cache / "world_77_gt20_static").select("any", "static", "pano")
    assert len(samples) == res["samples_per_seed"]["77"] >= 1
    arrs = [s.load() for s in samples]

    def masked(fn):
        return float(np.mean([M.score(fn(a["sparse_5_intensity"], a["sparse_5_depth"]), a["dense_intensity"],
                                      a["dense_depth"] > 0)["masked"]["psnr"] for a in arrs]))

    ip = masked(lambda i, d: ip_basic(i, d, wrap=True, mode="fast")[0])
    assert res["ip_basic"]["psnr"] == pytest.approx(ip, abs=1e-9)
    for p in only["points"]:
        ck = torch.load(run / "steps" / f"step_{p['step']:07d}.pt", map_location="cpu", weights_only=True)
        rec = next(h for h in ck["log"] if "val" in h and h["step"] == p["step"])
        assert p["cpu_s"] == rec["cpu_s"] > 0 and p["cpu_h"] == pytest.approx(rec["cpu_s"] / 3600)
        model, _ = R.load_checkpoint(run / "steps" / f"step_{p['step']:07d}.pt")
        fn = R.torch_runner(model, "cpu")
        assert p["psnr"] == pytest.approx(masked(lambda i, d: fn(i, d)["intensity"]), abs=1e-6)
    xs = [p["cpu_s"] for p in only["points"]]
    assert xs == sorted(xs) and len(set(xs)) == 3


def test_a_run_without_checkpoints_is_one_line_exit_2(tmp_path):
    (tmp_path / "empty").mkdir()
    r = subprocess.run([sys.executable, "-m", "evaluation.learning_curve", str(tmp_path / "empty"),
                        "--seed", "77", "--json", str(tmp_path / "x.json")],
                       env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2 and r.stderr.strip().startswith("superlidar: error:")
    assert len(r.stderr.strip().splitlines()) == 1 and not (tmp_path / "x.json").exists()
