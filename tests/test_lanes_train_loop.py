"""The lane model through the shared training loop: a run killed after a checkpoint and resumed
ends with the uninterrupted run's weights and EMA bit for bit; a 2-process DDP run trains."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import torch

from test_lanes_pipeline import make_dataset

ROOT = Path(__file__).resolve().parents[1]


def _env():
    return dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
                OMP_NUM_THREADS="1")


def _args(data, out, *extra):
    return ["--data", str(data), "--out", str(out), "--set", "backbone=resnet18", "--set", "batch=2",
            "--set", "topk_anchors=200", "--set", "pretrain_source=dense",
            "--set", "finetune_source=reflectance", "--set", "val_limit=1", "--threads", "1",
            "--no-progress", "--precision", "fp32", *extra]


def _state(path):
    return torch.load(path, map_location="cpu", weights_only=True)


def test_resume_after_kill_gives_the_same_weights(tmp_path):
    """2 pretrain + 3 finetune steps of 3 batches an epoch, with an EMA: killed right after the
    step-3 checkpoint (inside the finetune stage and inside an epoch) and resumed, the weights,
    the average and the optimizer's moments equal an uninterrupted run's."""
    from superlidar.cli import main

    make_dataset(tmp_path / "ds")
    knobs = ["--set", "steps=5", "--set", "pretrain_share=0.4", "--set", "val_every=3",
             "--set", "ema=0.5"]
    full, part = tmp_path / "full", tmp_path / "part"
    assert main(["train", "lanes", *_args(tmp_path / "ds", full, *knobs)]) == 0
    code = ("import os, signal, sys\n"
            "from superlidar import checkpoint\n"
            "save = checkpoint.save_checkpoint\n"
            "def save_then_die(path, kind, ckpt):\n"
            "    save(path, kind, ckpt)\n"
            "    if path.name == 'last.pt' and ckpt['step'] >= 3:\n"
            "        os.kill(os.getpid(), signal.SIGKILL)\n"
            "checkpoint.save_checkpoint = save_then_die\n"
            "from superlidar.cli import main\n"
            "sys.exit(main(['train', 'lanes'] + sys.argv[1:]))\n")
    r = subprocess.run([sys.executable, "-c", code, *_args(tmp_path / "ds", part, *knobs)], env=_env(),
                       capture_output=True, text=True, timeout=300)
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    half = _state(part / "last.pt")
    assert half["step"] == 3 and half["stage"] == 1 and half["stage_step"] == 1
    assert main(["train", "lanes", *_args(tmp_path / "ds", part, *knobs, "--resume")]) == 0
    a, b = _state(full / "last.pt"), _state(part / "last.pt")
    assert a["step"] == b["step"] == 5
    assert [r["stage"] for r in b["log"] if "loss" in r] == ["pretrain"] * 2 + ["finetune"] * 3
    for key in ("state_dict", "ema_state_dict"):
        for k in a[key]:
            assert torch.equal(a[key][k], b[key][k]), (key, k)
    for i, s in a["optimizer"]["state"].items():
        assert torch.equal(s["exp_avg"], b["optimizer"]["state"][i]["exp_avg"]), i
    assert [r["loss"] for r in a["log"] if "loss" in r] == [r["loss"] for r in b["log"] if "loss" in r]


def test_two_process_ddp_run(tmp_path):
    make_dataset(tmp_path / "ds")
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port", "29541",
           "-m", "superlidar.cli", "train", "lanes",
           *_args(tmp_path / "ds", out, "--set", "steps=2", "--set", "pretrain_share=0", "--set", "val_every=2")]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    ck = _state(out / "last.pt")
    assert ck["step"] == 2 and ck["stage"] == 1
    # each rank trained on its half of the shuffled images: 2 steps, and the weights moved
    assert [r["step"] for r in ck["log"] if "loss" in r] == [1, 2]
    from apps.lanes.model import LaneATT, LaneATTConfig

    torch.manual_seed(0)
    init = LaneATT(LaneATTConfig(**ck["config"])).state_dict()
    assert any(not torch.equal(init[k], v) for k, v in ck["state_dict"].items()
               if k in init and v.is_floating_point() and "anchor" not in k)
    assert (out / "best.pt").exists() and "val_tuned" in _state(out / "best.pt")


def test_a_run_saved_before_the_shared_loop_keeps_its_best_score(tmp_path):
    """A lane ``last.pt`` of the lane model's own loop (its best F1 in ``best_score``) resumes
    with that best: a later, lower F1 does not replace best.pt (set here to an F1 of 2 that
    nothing reaches)."""
    from superlidar.checkpoint import save_checkpoint
    from superlidar.cli import main

    make_dataset(tmp_path / "ds")
    run = tmp_path / "run"
    knobs = ["--set", "pretrain_share=0", "--set", "val_every=1"]
    assert main(["train", "lanes", *_args(tmp_path / "ds", run, *knobs, "--set", "steps=1")]) == 0
    ck = _state(run / "last.pt")
    old = {k: v for k, v in ck.items() if k not in ("format", "kind", "best")}
    save_checkpoint(run / "last.pt", "lanes", {**old, "best_score": 2.0})
    before = _state(run / "best.pt")["state_dict"]
    assert main(["train", "lanes", *_args(tmp_path / "ds", run, *knobs, "--set", "steps=2", "--resume")]) == 0
    last = _state(run / "last.pt")
    assert last["step"] == 2 and last["best"] == 2.0
    assert [r["step"] for r in last["log"] if "val_f1" in r] == [1, 2]
    after = _state(run / "best.pt")["state_dict"]
    assert all(torch.equal(before[k], after[k]) for k in before)    # still the step-1 weights
