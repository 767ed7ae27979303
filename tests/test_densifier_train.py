"""Training: a tiny model overfits one sample; resume after a kill is exact; 2-process DDP runs."""

import os
import signal
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
import torch

from densifier.data import DensifierData, collate
from densifier.model import SuperDensifier
from densifier.synthetic import write_tiny_dataset
from densifier.train import losses

ROOT = Path(__file__).resolve().parents[1]
torch.set_num_threads(1)  # 2 threads stall badly when the shared cores are busy


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    return write_tiny_dataset(tmp_path_factory.mktemp("tiny") / "ds")


def _env():
    env = dict(os.environ, PYTHONPATH=str(ROOT) + os.pathsep + os.environ.get("PYTHONPATH", ""),
               OMP_NUM_THREADS="1")
    return env


def _train_cmd(data, out, *extra):
    return [sys.executable, "-m", "superlidar.cli", "train", "densifier", "--data", str(data),
            "--out", str(out), "--set", "width=4", "--set", "batch=1", "--precision", "fp32", "--threads", "1",
            "--no-progress", "--set", "val_samples=1", *extra]


def test_dataset_reader_and_augmented_input(tiny):
    d = DensifierData(tiny, "train", "pano", 5)
    assert len(d) == 2
    s = d.get(0)
    assert s["intensity"].shape == (32, 64) and s["dense_depth"].shape == (32, 64)
    assert 0 < (s["depth"] > 0).mean() < (s["dense_depth"] > 0).mean()
    from densifier.augment import AugmentConfig
    off = DensifierData(tiny, "train", "pano", 5, augment=AugmentConfig.off())
    s_off = off.get(0, np.random.default_rng(0))
    # sweeps 0..4 re-projected on the fly = the stored sparse_5 images (same projection)
    assert np.array_equal(s_off["intensity"], s["intensity"])
    assert np.array_equal(s_off["depth"], s["depth"])
    v = DensifierData(tiny, "val", "views", 5)
    assert len(v) == 4 and v.get(0)["intensity"].shape == (32, 48)


def test_tiny_model_overfits_one_sample(tiny):
    torch.manual_seed(0)
    d = DensifierData(tiny, "train", "pano", 5)
    b = collate([d.get(0)])
    m = SuperDensifier(width=8)
    opt = torch.optim.Adam(m.parameters(), lr=3e-3)
    first = None
    for step in range(250):
        ls = losses(m(b["intensity"], b["depth"]), b)
        opt.zero_grad()
        ls["total"].backward()
        opt.step()
        first = first if first is not None else {k: v.item() for k, v in ls.items()}
    with torch.no_grad():
        final = {k: v.item() for k, v in losses(m(b["intensity"], b["depth"]), b).items()}
    assert final["total"] < first["total"] / 10, (first, final)
    assert all(final[k] < first[k] / 3 for k in ("intensity", "depth", "compensated")), (first, final)


def test_losses_by_hand():
    """Masked L1 per term on a 1 x 1 x 2 x 2 batch, worked out by hand."""
    t = lambda *v: torch.tensor(v, dtype=torch.float32).reshape(1, 1, 2, 2)
    batch = {"dense_intensity": t(0.5, 0.2, 0.0, 0.0), "dense_depth": t(10.0, 20.0, 0.0, 0.0),
             "reflectance": t(0.4, 0.0, 0.0, 0.0)}
    out = {"intensity": t(0.6, 0.2, 0.3, 0.1), "depth": t(14.0, 20.0, 5.0, 5.0),
           "compensated": t(0.1, 0.9, 0.9, 0.9)}
    ls = losses(out, batch, depth_scale=40.0, w_depth=1.0, w_comp=1.0, w_empty=0.5)
    assert ls["intensity"].item() == pytest.approx((0.1 + 0.0) / 2)       # 2 valid pixels
    assert ls["depth"].item() == pytest.approx((4.0 / 40.0 + 0.0) / 2)
    assert ls["compensated"].item() == pytest.approx(0.3)                  # valid & reflectance > 0
    assert ls["empty"].item() == pytest.approx((0.3 + 0.1) / 2)            # the 2 pixels without return
    assert ls["total"].item() == pytest.approx(0.05 + 0.05 + 0.3 + 0.5 * 0.2)
    assert "empty" not in losses(out, batch)


def test_rmse_intensity_loss_by_hand():
    """``intensity_loss="rmse"``: the root mean square of L2's error over the valid pixels only,
    worked out by hand (errors 0.3 and 0.4: sqrt((0.09 + 0.16) / 2)); depth and L3 stay L1."""
    t = lambda *v: torch.tensor(v, dtype=torch.float32).reshape(1, 1, 2, 2)
    batch = {"dense_intensity": t(0.5, 0.2, 0.0, 0.0), "dense_depth": t(10.0, 20.0, 0.0, 0.0),
             "reflectance": t(0.4, 0.0, 0.0, 0.0)}
    out = {"intensity": t(0.8, 0.6, 0.9, 0.9), "depth": t(14.0, 20.0, 5.0, 5.0),
           "compensated": t(0.1, 0.9, 0.9, 0.9)}
    ls = losses(out, batch, intensity_loss="rmse")
    assert ls["intensity"].item() == pytest.approx(0.125 ** 0.5, rel=1e-5)
    assert ls["depth"].item() == pytest.approx(0.05)
    assert ls["total"].item() == pytest.approx(0.125 ** 0.5 + 0.05 + 0.3, rel=1e-5)
    assert losses(out, batch)["intensity"].item() == pytest.approx(0.35)  # L1: (0.3 + 0.4) / 2


def _state(path):
    return torch.load(path, map_location="cpu", weights_only=True)


def _run_training(argv):
    from superlidar.cli import main

    return main(["train", "densifier", *argv])


def test_resume_after_kill_gives_the_same_weights(tiny, tmp_path):
    """Uninterrupted run vs a run SIGKILLed right after its step-12 checkpoint and resumed:
    identical weights. (A kill between two checkpoints leaves the same files; dying at a fixed
    step keeps the test independent of the machine's speed.) The killed run is a separate
    process; the other two run in this one through the same ``run_densifier``."""
    steps = "30"
    full, part = tmp_path / "full", tmp_path / "part"
    assert _run_training(_train_cmd(tiny, full, "--set", f"steps={steps}", "--set", "ckpt_every=3")[5:]) == 0
    code = ("import os, signal, sys\n"
            "from densifier import train\n"
            "save = train.save_checkpoint\n"
            "def save_then_die(path, ckpt):\n"
            "    save(path, ckpt)\n"
            "    if path.name == 'last.pt' and ckpt['step'] >= 12:\n"
            "        os.kill(os.getpid(), signal.SIGKILL)\n"
            "train.save_checkpoint = save_then_die\n"
            "from superlidar.cli import main\n"
            "sys.exit(main(['train', 'densifier'] + sys.argv[1:]))\n")
    cmd = [sys.executable, "-c", code] + _train_cmd(tiny, part, "--set", f"steps={steps}", "--set", "ckpt_every=3")[5:]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=300)
    assert r.returncode == -signal.SIGKILL, r.stderr[-2000:]
    assert int(_state(part / "last.pt")["step"]) == 12
    assert _run_training(_train_cmd(tiny, part, "--set", f"steps={steps}", "--set", "ckpt_every=3", "--resume")[5:]) == 0
    a, b = _state(full / "last.pt"), _state(part / "last.pt")
    assert a["step"] == b["step"] == int(steps)
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    assert (part / "best.pt").exists() and (part / "curve.png").stat().st_size > 1000


def test_stop_at_keeps_the_schedule_and_resumes_exactly(tiny, tmp_path):
    """``--stop-at 5`` of an 8-step schedule saves step 5 (not a checkpoint multiple) with the
    8-step learning rate; resuming it to step 8 gives the uninterrupted run's weights, with the
    run's own settings whatever the resuming command line says."""
    full, part = tmp_path / "full", tmp_path / "part"
    assert _run_training(_train_cmd(tiny, full, "--set", "steps=8", "--set", "ckpt_every=3")[5:]) == 0
    assert _run_training(_train_cmd(tiny, part, "--set", "steps=8", "--set", "stop_at=5", "--set", "ckpt_every=3")[5:]) == 0
    half = _state(part / "last.pt")
    assert half["step"] == 5 and half["train"]["steps"] == 8
    # the run's own seed and learning rate, not the command line's
    assert _run_training(_train_cmd(tiny, part, "--set", "steps=8", "--set", "ckpt_every=3", "--resume",
                                    "--set", "lr=0.5", "--seed", "9")[5:]) == 0
    a, b = _state(full / "last.pt"), _state(part / "last.pt")
    assert a["step"] == b["step"] == 8 and b["train"]["lr"] == 1e-3 and b["train"]["seed"] == 0
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k


def test_log_file_gets_one_progress_line_per_check(tiny, tmp_path, capsys):
    """Without a terminal (nohup, CI) the progress bar is off; each validation prints one line."""
    argv = [a for a in _train_cmd(tiny, tmp_path / "run", "--set", "steps=4", "--set", "ckpt_every=2")[5:]
            if a != "--no-progress"]
    assert _run_training(argv) == 0
    lines = [ln for ln in capsys.readouterr().out.splitlines() if ln.startswith("step ")]
    assert [ln.split(":")[0] for ln in lines] == ["step 2/4", "step 4/4"], lines
    assert all("val PSNR(L2)" in ln and " dB" in ln for ln in lines)
    # the run records the config it trained with
    from densifier.config import TrainConfig
    from superlidar.config import load

    assert load(tmp_path / "run" / "config.yaml", TrainConfig) == TrainConfig(
        data=[str(tiny)], width=4, batch=1, val_samples=1, steps=4, ckpt_every=2)


def test_two_process_ddp_run(tiny, tmp_path):
    out = tmp_path / "ddp"
    cmd = [sys.executable, "-m", "torch.distributed.run", "--nproc_per_node", "2", "--master_port",
           "29533", "-m", "superlidar.cli", "train", "densifier"] + _train_cmd(tiny, out, "--set", "steps=4", "--set", "ckpt_every=2")[5:]
    r = subprocess.run(cmd, env=_env(), capture_output=True, text=True, timeout=600)
    assert r.returncode == 0, r.stderr[-3000:]
    ck = _state(out / "last.pt")
    assert ck["step"] == 4 and ck["train"]["world_size"] == 2
    init = SuperDensifier(**ck["kwargs"]).state_dict()
    assert any(not torch.equal(init[k], v) for k, v in ck["state_dict"].items() if k in init)


def test_cli_bad_dataset_is_one_line_exit_2(tmp_path):
    r = subprocess.run([sys.executable, "-m", "superlidar.cli", "train", "densifier", "--data",
                        str(tmp_path / "nope"), "--out", str(tmp_path / "run")],
                       env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2
    assert r.stderr.strip().startswith("superlidar: error:") and len(r.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "run").exists()


def test_init_widens_the_network_and_starts_where_the_old_one_ended(tiny, tmp_path):
    """``--init`` from a plain model into one with ``--prefill`` (the first convolution gains
    input channels, started at zero) gives the old model's outputs exactly; with
    ``--passthrough`` as well, the old outputs where the input has no return (the gate is 0
    there); the run records where it started; a network of another width is one InputError."""
    from densifier.infer import build_from_checkpoint, load_checkpoint
    from densifier.train import init_from
    from superlidar.errors import InputError

    old_run = tmp_path / "old"
    assert _run_training(_train_cmd(tiny, old_run, "--set", "steps=2", "--set", "ckpt_every=2")[5:]) == 0
    ckpt = load_checkpoint(old_run / "last.pt")
    old = build_from_checkpoint(ckpt)
    b = collate([DensifierData(tiny, "train", "pano", 5).get(0)])
    with torch.no_grad():
        ref = old(b["intensity"], b["depth"])
        kw = {**ckpt["kwargs"], "prefill": [3, 5]}
        wide = SuperDensifier(**kw)
        init_from(wide, old_run / "last.pt", "ours", kw)
        out = wide.eval()(b["intensity"], b["depth"])
        for k in ("intensity", "depth", "compensated"):
            assert torch.allclose(out[k], ref[k], atol=1e-5), k
        kw = {**ckpt["kwargs"], "prefill": [3], "passthrough": True}
        gated = SuperDensifier(**kw)
        init_from(gated, old_run / "last.pt", "ours", kw)
        out = gated.eval()(b["intensity"], b["depth"])
        empty = b["depth"] == 0
        assert empty.any() and (~empty).any()
        assert torch.allclose(out["intensity"][empty], ref["intensity"][empty], atol=1e-5)
        assert not torch.allclose(out["intensity"][~empty], ref["intensity"][~empty], atol=1e-3)
    kw = {**ckpt["kwargs"], "width": 8}
    with pytest.raises(InputError, match="--init: .* width differ"):
        init_from(SuperDensifier(**kw), old_run / "last.pt", "ours", kw)
    new_run = tmp_path / "new"
    assert _run_training(_train_cmd(tiny, new_run, "--set", "steps=1", "--set", "prefill=[3]",
                                    "--init", str(old_run / "last.pt"))[5:]) == 0
    assert _state(new_run / "last.pt")["train"]["init"] == str(old_run / "last.pt")


# -- many worlds, crops, kept checkpoints ------------------------------------------------------

@pytest.fixture(scope="module")
def worlds(tmp_path_factory):
    """Two tiny 'worlds' (different seeds) and a third for validation."""
    root = tmp_path_factory.mktemp("worlds")
    return [write_tiny_dataset(root / f"w{s}", seed=s) for s in (1, 2, 3)]


def _static_pano(root):
    import json

    return [s for s in json.loads((Path(root) / "manifest.json").read_text())["samples"]
            if s["kind"] == "static" and s["view"] == "pano"]


def test_many_worlds_train_on_every_sample_and_validate_on_whole_worlds(worlds, tmp_path):
    """--data A B --val-data C: every static panorama of A and B (all manifest splits) trains,
    every one of C validates; the checkpoint records each manifest's sha256."""
    import hashlib

    a, b, c = worlds
    n_train = len(_static_pano(a)) + len(_static_pano(b))
    assert n_train > sum(s["split"] == "train" for w in (a, b) for s in _static_pano(w))  # more than the splits
    out = tmp_path / "run"
    argv = _train_cmd(a, out, "--set", "steps=2", "--set", "ckpt_every=2")[5:]
    argv[argv.index("--data") + 1:argv.index("--data") + 2] = [str(a), str(b), "--val-data", str(c)]
    assert _run_training(argv) == 0
    info = _state(out / "last.pt")["train"]
    assert info["train_samples"] == n_train and info["val_samples"] == len(_static_pano(c))
    assert info["data"] == [str(a.resolve()), str(b.resolve())] and info["val_data"] == [str(c.resolve())]
    assert info["data_sha256"] == {str(w.resolve()): hashlib.sha256((w / "manifest.json").read_bytes()).hexdigest()
                                   for w in (a, b, c)}
    # one folder without --val-data: its manifest's train split, as before
    from densifier.data import training_sets

    tr, va = training_sets([a], [], "pano", 5, None)
    assert len(tr) == sum(s["split"] == "train" for s in _static_pano(a))
    assert len(va) == sum(s["split"] == "val" for s in _static_pano(a))
    # every sample of both folders is reachable, in order; the caches of two worlds hold what one's did
    both = training_sets([a, b], [c], "pano", 5, None)[0]
    one = DensifierData(a, None, "pano", 5)
    assert [(p._cache_samples, p._cache_stops) for p in both.parts] == \
        [(one._cache_samples // 2, one._cache_stops // 2)] * 2
    last = DensifierData(b, None, "pano", 5).get(len(_static_pano(b)) - 1)
    assert np.array_equal(both.get(n_train - 1)["dense_intensity"], last["dense_intensity"])


def test_a_world_still_being_built_is_one_line_exit_2(worlds, tmp_path):
    building = tmp_path / "w9"
    (building / "samples").mkdir(parents=True)   # the builder has started, no manifest yet
    r = subprocess.run([sys.executable, "-m", "superlidar.cli", "train", "densifier", "--data", str(worlds[0]),
                        str(building), "--out", str(tmp_path / "run")],
                       env=_env(), capture_output=True, text=True, timeout=120)
    assert r.returncode == 2, r.stderr
    err = r.stderr.strip()
    assert err.startswith("superlidar: error:") and len(err.splitlines()) == 1 and "w9" in err
    assert "manifest.json" in err and not (tmp_path / "run").exists()


def test_crops_run_across_the_azimuth_seam():
    """A crop that starts 5 columns before the panorama's last column goes on from column 0."""
    from densifier.data import crop_columns

    W = 64
    img = np.tile(np.arange(W, dtype=np.float32), (4, 1))         # column index as the pattern
    c = crop_columns({"a": img, "b": img * 2}, 10, W - 5)
    assert c["a"][0].tolist() == [59, 60, 61, 62, 63, 0, 1, 2, 3, 4]
    assert np.array_equal(c["b"], 2 * c["a"])
    assert np.array_equal(crop_columns({"a": img}, 16, 3 * W + 7)["a"], img[:, 7:23])   # start mod W


def test_a_crop_trains_as_that_part_of_the_panorama():
    """The network trained on crops zero-pads their side edges (they are 256 columns apart in the
    world, not neighbours) and its DCM sees the crop's true rays: a crop's bearings are the
    panorama's columns, and a crop's pixels far from its edges come out as the whole wrapped
    panorama's do there, also across the seam."""
    from densifier.data import crop_columns
    from densifier.model import unit_bearings

    torch.manual_seed(0)
    kw = dict(width=4, afm=False, dcm=True, fov_up_deg=52.0, fov_down_deg=-7.0)
    full = SuperDensifier(circular=True, **kw).eval()
    crop = SuperDensifier(circular=False, **kw).eval()
    crop.load_state_dict(full.state_dict())
    crop.pano_width = 256
    b = crop.bearings(32, 96, "cpu")[0].numpy()
    assert np.allclose(b, unit_bearings("pano", 32, 256)[..., :96])
    assert not np.allclose(b, unit_bearings("pano", 32, 96))          # not a 96-column panorama
    rng = np.random.default_rng(0)
    img = {"i": rng.random((32, 256), dtype=np.float32),
           "d": np.where(rng.random((32, 256)) < 0.3, rng.uniform(2, 30, (32, 256)), 0).astype(np.float32)}
    with torch.no_grad():
        t = lambda a: torch.from_numpy(a)[None, None]
        whole = full(t(img["i"]), t(img["d"]))["intensity"][0, 0].numpy()
        part = crop_columns({**img, "whole": whole}, 224, 256 - 48)        # across the seam
        out = crop(t(part["i"]), t(part["d"]))["intensity"][0, 0].numpy()
    # the crop starts on the 16-column pooling grid; pixels beyond the U-Net's reach of both
    # crop edges (four halvings of two 3x3 convs each way: under 100 columns) are exact
    mid = slice(104, 120)
    assert np.allclose(out[:, mid], part["whole"][:, mid], atol=1e-5)
    assert not np.allclose(out[:, :2], part["whole"][:, :2], atol=1e-3)   # the crop's edges are edges


def test_a_resumed_crop_run_with_loader_workers_equals_a_straight_one(worlds, tmp_path):
    """Crops, a loader worker, a stop and a resume: the weights of the straight run (batches are
    a function of the step, whoever makes them); kept checkpoints carry their CPU-seconds."""
    a, b, c = worlds
    common = ["--set", "steps=6", "--set", "ckpt_every=2", "--set", "crop=[32,32]", "--set", "batch=2"]

    def argv(out, *extra):
        v = _train_cmd(a, out, *common, *extra)[5:]
        v[v.index("--data") + 1:v.index("--data") + 2] = [str(a), str(b), "--val-data", str(c)]
        return v

    full, part = tmp_path / "full", tmp_path / "part"
    assert _run_training(argv(full, "--set", "keep_every=2")) == 0
    assert _run_training(argv(part, "--set", "stop_at=4", "--set", "workers=1")) == 0
    assert _run_training(argv(part, "--set", "workers=1", "--resume")) == 0
    x, y = _state(full / "last.pt"), _state(part / "last.pt")
    assert x["step"] == y["step"] == 6 and y["train"]["crop"] == [32, 32]
    for k in x["state_dict"]:
        assert torch.equal(x["state_dict"][k], y["state_dict"][k]), k
    kept = sorted(p.name for p in (full / "steps").glob("*.pt"))
    assert kept == ["step_0000002.pt", "step_0000004.pt", "step_0000006.pt"]
    vals = [h for h in _state(full / "steps" / "step_0000004.pt")["log"] if "val" in h]
    assert [h["step"] for h in vals] == [2, 4] and 0 < vals[0]["cpu_s"] < vals[1]["cpu_s"]


def test_pncnn_trains_with_its_own_probabilistic_loss_by_hand():
    """pNCNN's confidence term ``c (t - mu)^2 - log c``, meaned over the valid pixels, added with
    weight w_conf: on 2 valid pixels (2 * 0.1^2 - ln 2 + 0) / 2."""
    t = lambda *v: torch.tensor(v, dtype=torch.float32).reshape(1, 1, 2, 2)
    batch = {"dense_intensity": t(0.5, 0.2, 0.0, 0.0), "dense_depth": t(10.0, 20.0, 0.0, 0.0),
             "reflectance": t(0.0, 0.0, 0.0, 0.0)}
    out = {"intensity": t(0.6, 0.2, 0.3, 0.1), "depth": t(10.0, 20.0, 5.0, 5.0), "confidence": t(2.0, 1.0, 3.0, 3.0)}
    base = losses(out, batch)
    with_conf = losses(out, batch, w_conf=0.5)
    want = (2 * 0.01 - np.log(2.0)) / 2
    assert float(with_conf["confidence"]) == pytest.approx(want, abs=1e-6)
    assert float(with_conf["total"] - base["total"]) == pytest.approx(0.5 * want, abs=1e-6)
    assert "confidence" not in base


def test_ours_only_options_with_a_baseline_are_exit_2(tiny, tmp_path):
    argv = _train_cmd(tiny, tmp_path / "run", "--set", "arch=pncnn", "--set", "afm=false")[5:]
    assert _run_training(argv) == 2 and not (tmp_path / "run").exists()
