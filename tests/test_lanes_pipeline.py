"""`superlidar train lanes` on a dataset in the builder's layout, and `superlidar lanes` on a bag."""

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from apps.lanes.data import load_split
from apps.lanes.synthetic import draw_lane_image, tusimple_record
from superlidar.cli import main

H, W = 96, 192


def make_dataset(root: Path, n_train=6, n_val=2) -> None:
    rng = np.random.default_rng(1)
    samples = {"train": [], "val": [], "test": []}
    lines = {"train": [], "val": [], "test": []}
    for split, n in (("train", n_train), ("val", n_val)):
        for i in range(n):
            inten, depth, lanes = draw_lane_image(rng, H, W)
            sid = f"{split}{i}-front"
            rel = f"samples/{sid}.npz"
            (root / "samples").mkdir(parents=True, exist_ok=True)
            np.savez(root / rel, dense_intensity=inten, dense_depth=depth, reflectance=inten,
                     fused_5_intensity=inten * (rng.random(inten.shape) < 0.2),
                     fused_5_depth=depth)
            samples[split].append({"id": sid, "split": split, "scene": f"s{split}", "kind": "motion",
                                   "view": "front", "path": rel})
            lines[split].append(tusimple_record(lanes, list(range(0, H, 2)), W, sid))
    man = {"format": "superlidar-dataset/1", "seed": 0,
           "projection": {"views": {"width": W, "height": H}},
           "samples": samples["train"] + samples["val"]}
    (root / "manifest.json").write_text(json.dumps(man))
    (root / "lanes").mkdir()
    for split in ("train", "val"):
        (root / "lanes" / f"{split}.json").write_text("".join(json.dumps(r) + "\n" for r in lines[split]))


def test_load_split_reads_images_and_lanes(tmp_path):
    make_dataset(tmp_path)
    inputs, lanes, recs = load_split(tmp_path, "train", "dense", progress=False)
    assert inputs.shape == (6, 2, H, W) and len(lanes) == len(recs) == 6
    z = np.load(tmp_path / "samples" / "train0-front.npz")
    assert np.allclose(inputs[0, 0], z["dense_intensity"], atol=1e-3)        # float16 storage
    assert np.allclose(inputs[0, 1], z["dense_depth"] / 40.0, atol=1e-3)
    # the lanes are the label points (x, y) of the valid h_samples
    r0 = recs[0]
    first = np.array(r0["lanes"][0])
    assert len(lanes[0][0]) == (first >= 0).sum()


def test_train_two_stages_then_resume(tmp_path, capsys):
    make_dataset(tmp_path / "ds")
    run = tmp_path / "run"
    base = ["train", "lanes", "--data", str(tmp_path / "ds"), "--out", str(run),
            "--set", "backbone=resnet18", "--set", "batch=2", "--set", "pretrain_share=0.5",
            "--set", "pretrain_source=dense", "--set", "finetune_source=reflectance",
            "--set", "val_every=2", "--threads", "1", "--set", "topk_anchors=200", "--no-progress",
            "--precision", "fp32"]
    assert main(base + ["--set", "steps=4"]) == 0
    from apps.lanes.config import LaneTrainConfig
    from superlidar.config import load

    assert load(run / "config.yaml", LaneTrainConfig) == LaneTrainConfig(   # the run's record
        backbone="resnet18", batch=2, pretrain_share=0.5, pretrain_source="dense",
        finetune_source="reflectance", val_every=2, topk_anchors=200, steps=4)
    import torch

    last = torch.load(run / "last.pt", weights_only=True)
    assert last["step"] == 4 and last["stage"] == 2
    assert [r["stage"] for r in last["log"] if "loss" in r] == ["pretrain"] * 2 + ["finetune"] * 2
    assert (run / "best.pt").exists() and (run / "curve.png").exists()
    best = torch.load(run / "best.pt", weights_only=True)
    assert 0.1 <= best["config"]["conf_threshold"] <= 0.8 and "val_tuned" in best
    # resume: the finished stages are not repeated, a longer run continues the finetune stage
    assert main(base + ["--set", "steps=6", "--resume"]) == 0
    last = torch.load(run / "last.pt", weights_only=True)
    assert last["step"] == 5
    assert [r["stage"] for r in last["log"] if "loss" in r] == ["pretrain"] * 2 + ["finetune"] * 3
    assert main(base + ["--set", "steps=6", "--resume"]) == 0          # nothing left: no more steps
    assert torch.load(run / "last.pt", weights_only=True)["step"] == 5
    # --init: a new run starts from those weights and anchors (at lr 0 they stay as loaded; the
    # batch-norm statistics move with the one training batch)
    init_run = tmp_path / "init"
    args = base[:5] + [str(init_run)] + base[6:]
    assert main(args + ["--init", str(run / "best.pt"), "--set", "pretrain_share=0", "--set", "steps=1",
                        "--set", "lr=0"]) == 0
    started = torch.load(init_run / "last.pt", weights_only=True)
    assert started["step"] == 1 and started["init"] == str(run / "best.pt")
    assert started["state_dict"].keys() == best["state_dict"].keys()
    for k, v in best["state_dict"].items():
        if "running_" not in k and "num_batches" not in k:
            assert torch.equal(started["state_dict"][k], v), k
    # --ema (with a warm-up) at lr 0: the averaged weights are the initial ones, and the averaged
    # batch-norm statistics 0.9 * the initial + 0.1 * those after the one step; best.pt holds them
    ema_run = tmp_path / "ema"
    assert main(base[:5] + [str(ema_run)] + base[6:] + [
        "--init", str(run / "best.pt"), "--set", "pretrain_share=0", "--set", "steps=1", "--set", "lr=0",
        "--set", "ema=0.9", "--set", "warmup=3"]) == 0
    raw = torch.load(ema_run / "last.pt", weights_only=True)
    avg = torch.load(ema_run / "best.pt", weights_only=True)["state_dict"]
    assert raw["ema_state_dict"].keys() == avg.keys()
    n_stats = 0
    for k, v in best["state_dict"].items():
        if "running_" in k:
            assert torch.allclose(avg[k], 0.9 * v + 0.1 * raw["state_dict"][k], atol=1e-6), k
            n_stats += not torch.allclose(v, raw["state_dict"][k])
        elif "num_batches" not in k:
            assert torch.equal(avg[k], v), k
    assert n_stats > 0                          # the statistics did move, so the check bites


def test_train_without_a_terminal_prints_one_line_per_val_check(tmp_path, capsys):
    make_dataset(tmp_path / "ds")
    assert main(["train", "lanes", "--data", str(tmp_path / "ds"), "--out", str(tmp_path / "run"),
                 "--set", "backbone=resnet18", "--set", "batch=2", "--set", "pretrain_share=0",
                 "--set", "finetune_source=reflectance", "--set", "val_every=1", "--threads", "1",
                 "--set", "topk_anchors=200", "--precision", "fp32", "--set", "steps=2"]) == 0
    checks = [l for l in capsys.readouterr().out.splitlines() if l.startswith("step ")]
    assert [l.split()[1] for l in checks] == ["1", "2"]          # steps 1 and 2, one line each
    assert all("F1" in l and "loss" in l for l in checks)


def test_bad_training_options_exit_2_and_write_nothing(tmp_path, capsys):
    make_dataset(tmp_path / "ds")
    base = ["train", "lanes", "--data", str(tmp_path / "ds"), "--out", str(tmp_path / "run")]
    for bad in (["--set", "ema=1.5"], ["--set", "ema=-0.1"], ["--set", "warmup=-1"]):
        assert main(base + bad) == 2, bad
        err = capsys.readouterr().err
        assert bad[1].split("=")[0] in err and err.strip().count("\n") == 0
    assert not (tmp_path / "run").exists()


def test_bad_input_is_one_line_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "superlidar.cli", "train", "lanes", "--data",
                        str(tmp_path / "nothing"), "--out", str(tmp_path / "r")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0
    assert "superlidar: error:" in r.stderr and "manifest.json" in r.stderr
    r = subprocess.run([sys.executable, "-m", "superlidar.cli", "lanes", str(tmp_path / "nobag"),
                        "--out", str(tmp_path / "o"), "--weights", str(tmp_path / "none.pt")],
                       capture_output=True, text=True)
    assert r.returncode == 2 and "superlidar: error:" in r.stderr
    assert not (tmp_path / "o").exists()
    r = subprocess.run([sys.executable, "-m", "superlidar.cli", "bench", "lanes", "--data",
                        str(tmp_path / "nothing"), "--set", "detect.conf=1.5"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "conf must be" in r.stderr
    r = subprocess.run([sys.executable, "-m", "superlidar.cli", "bench", "lanes", "--data",
                        str(tmp_path / "nothing"), "--set", "detect.nms=0"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "nms must be" in r.stderr
    r = subprocess.run([sys.executable, "-m", "superlidar.cli", "lanes", str(tmp_path / "nobag"),
                        "--out", str(tmp_path / "o"), "--set", "detect.far_end=nan"],
                       capture_output=True, text=True)
    assert r.returncode == 2 and r.stderr.strip().count("\n") == 0 and "far_end must be" in r.stderr
    assert not (tmp_path / "o").exists()


def test_replay_a_simulated_street_bag(tmp_path):
    import torch

    from apps.lanes.model import LaneATT, LaneATTConfig, save_checkpoint
    from superlidar.sim.simulate import simulate_bag

    torch.manual_seed(0)
    save_checkpoint(tmp_path / "lanes.pt", LaneATT(LaneATTConfig(backbone="resnet18", topk_anchors=200)))
    res = simulate_bag("street", seed=1001, duration=0.7, out=tmp_path / "bag", condition="night",
                       kind="car", speed=1.5, n_stops=0, mount_height=1.7, mount_pitch_deg=15,
                       progress=False)
    out = tmp_path / "out"
    code = main(["lanes", str(res.bag), "--out", str(out), "--weights", str(tmp_path / "lanes.pt"),
                 "--set", "detect.source=sparse", "--labels", str(res.lanes_json), "--threads", "1",
                 "--rrd", str(tmp_path / "lanes.rrd")])
    assert code == 0
    preds = [json.loads(l) for l in (out / "predictions.json").read_text().splitlines()]
    labels = [json.loads(l) for l in (out / "labels.json").read_text().splitlines()]
    # 7 sweeps, 5 fused per frame -> frames at sweeps 4, 5, 6
    assert [p["raw_file"] for p in preds] == ["frame_000004", "frame_000005", "frame_000006"]
    assert [l["raw_file"] for l in labels] == [p["raw_file"] for p in preds]
    # the 2-lane street: its 3 painted lines ahead of the car are labelled in the front view
    assert all(len(l["lanes"]) >= 2 for l in labels)
    m = json.loads((out / "metrics.json").read_text())
    assert set(m) >= {"accuracy", "fdr", "fnr"}
    summary = json.loads((out / "replay.json").read_text())
    assert summary["frames"] == 3 and summary["warm_up_s"] > 0   # the networks ran before the stream
    assert summary["seconds"] >= summary["first_frame_s"] > 0
    assert (tmp_path / "lanes.rrd").stat().st_size > 10_000
    from superlidar.viz import describe

    rec = describe(tmp_path / "lanes.rrd")
    assert rec["recordings"] == [("superlidar-lanes", "lanes")] and rec["timeline"] == "frame"
    assert rec["timelines"] == {"frame": "int64", "sensor_time": "timestamp[ns]"}
    assert rec["entities"]["/lanes/front/image"] == ["Image"] and rec["entities"]["/lanes/world"] == ["ViewCoordinates"]
    assert {"/lanes/front/labels/left", "/lanes/front/labels/right", "/lanes/world/sensor",
            "/lanes/world/points", "/lanes/summary"} <= set(rec["entities"])
    assert {v[1] for v in rec["views"]} >= {"front view: predicted lanes", "front view: labels"}
    assert len((out / "lanes_world.json").read_text().splitlines()) == 3
    from apps.lanes.config import LaneDetectConfig, LanesConfig
    from superlidar.config import load

    assert load(out / "config.yaml", LanesConfig) == LanesConfig(detect=LaneDetectConfig(source="sparse"))
    # without the prefetching thread: the same frames, lanes and 3D lanes
    out2 = tmp_path / "out2"
    assert main(["lanes", str(res.bag), "--out", str(out2), "--weights", str(tmp_path / "lanes.pt"),
                 "--set", "detect.source=sparse", "--labels", str(res.lanes_json), "--threads", "1",
                 "--set", "prefetch=false"]) == 0
    for f in ("predictions.json", "lanes_world.json"):
        a = [json.loads(l) for l in (out / f).read_text().splitlines()]
        b = [json.loads(l) for l in (out2 / f).read_text().splitlines()]
        for x, y in zip(a, b):
            x.pop("run_time", None), y.pop("run_time", None)
        assert a == b
    # fused point by point with the bag's gyro: the same frames, scored, and the same labels (their
    # visibility comes from the scene's ray-cast geometry, not from the input's depth)
    out3 = tmp_path / "out3"
    assert main(["lanes", str(res.bag), "--out", str(out3), "--weights", str(tmp_path / "lanes.pt"),
                 "--set", "detect.source=sparse", "--labels", str(res.lanes_json), "--threads", "1",
                 "--set", "fusion.fuse=imu"]) == 0
    p3 = [json.loads(l) for l in (out3 / "predictions.json").read_text().splitlines()]
    assert [p["raw_file"] for p in p3] == [p["raw_file"] for p in preds]
    l3 = [json.loads(l) for l in (out3 / "labels.json").read_text().splitlines()]
    assert l3 == labels
    # the lane model fed the densified view: the densifier's depth changes no label
    out4 = tmp_path / "out4"
    assert main(["lanes", str(res.bag), "--out", str(out4), "--weights", str(tmp_path / "lanes.pt"),
                 "--set", "detect.source=densified", "--labels", str(res.lanes_json),
                 "--threads", "1"]) == 0
    assert [json.loads(l) for l in (out4 / "labels.json").read_text().splitlines()] == labels
    assert set(json.loads((out3 / "metrics.json").read_text())) >= {"accuracy", "fdr", "fnr"}


def test_the_pipeline_extends_each_lane_far_end_by_its_rows():
    import torch

    from apps.lanes.replay import PIPELINE_FAR_END, LanePipeline

    pipe = LanePipeline(source="sparse", refine=False, precision="fp32")
    assert pipe.far_end == PIPELINE_FAR_END
    cfg = pipe.model.cfg
    x = np.zeros((2, cfg.img_h, cfg.img_w), np.float32)
    out = {k: v.clone() for k, v in pipe.network(x).items()}
    # one confident vertical lane at x = 200 from the bottom row (strip 0) up to strip 30.2
    out["logits"][..., 0], out["logits"][..., 1] = 5.0, -5.0
    out["logits"][0, 0] = torch.tensor([-5.0, 5.0])
    out["start"][0, 0], out["length"][0, 0], out["xs"][0, 0] = 0.0, 30.2, 200.0
    top = {}
    for rows in (0.0, 1.5):
        pipe.far_end = rows
        (lane,) = pipe.after_network(out, x)
        assert np.allclose(lane["points"][:, 0], 200.0)
        top[rows] = lane["points"][:, 1].min()
    # strip k lies at y = 239 (1 - k / 71): strip 30.2 at y = 137.34; 1.5 rows above it, 135.84
    assert top[0.0] == pytest.approx(239 * (1 - 30.2 / 71), abs=1e-4)
    assert top[1.5] == pytest.approx(top[0.0] - 1.5, abs=1e-4)
