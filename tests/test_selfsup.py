"""Self-supervised fine-tune (``train densifier --from-bags``): a returned pixel is never both
input and target, correspondences by hand, the fine-tune resumes exactly, a written bag trains."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from densifier.config import SelfSupConfig, TrainConfig
from densifier.selfsup import (SelfSupTask, consistency_loss, correspondences, fine_tune, hidden_loss,
                               hide_returns)
from superlidar.projection import PanoramicProjection

torch.set_num_threads(1)


def _tiny_init(path, width=4):
    from densifier.model import SuperDensifier
    from superlidar.checkpoint import save_checkpoint

    torch.manual_seed(0)
    m = SuperDensifier(width=width)
    save_checkpoint(path, "densifier", {"arch": "ours", "kwargs": {"width": width}, "mode": "pano",
                                        "model_version": 2, "state_dict": m.state_dict()})
    return path


def _frame(rng, H=32, W=64, fill=0.4):
    valid = rng.random((H, W)) < fill
    return (np.where(valid, rng.uniform(0.05, 0.6, (H, W)), 0).astype(np.float32),
            np.where(valid, rng.uniform(1.0, 30.0, (H, W)), 0).astype(np.float32))


def test_hidden_returns_are_never_fed_and_the_loss_ignores_fed_pixels():
    rng = np.random.default_rng(3)
    I, D = _frame(rng)
    si, sd, ti, td, hidden = hide_returns(I, D, 0.25, np.random.default_rng(1))
    fed = sd > 0
    assert not (fed & hidden).any()                       # never both
    assert ((D > 0) == (fed | hidden)).all()              # every return is one or the other
    assert np.array_equal(si[fed], I[fed]) and np.array_equal(sd[fed], D[fed])
    assert (si[hidden] == 0).all() and (sd[hidden] == 0).all()
    assert (ti[~hidden] == 0).all() and np.array_equal(ti[hidden], I[hidden])
    assert 0.15 < hidden.sum() / (D > 0).sum() < 0.35

    from densifier.model import SuperDensifier

    torch.manual_seed(0)
    net = SuperDensifier(width=4).eval()
    b = SelfSupTask._collate([(si, sd, ti, td, hidden)], None, "cpu")
    with torch.no_grad():
        out = net(b["intensity"], b["depth"])
    # by hand: mean over the hidden pixels of |L2 - I| + |D2 - D| / 40
    L2, D2 = out["intensity"][0, 0].numpy(), out["depth"][0, 0].numpy()
    want = np.abs(L2 - I)[hidden].mean() + (np.abs(D2 - D) / 40.0)[hidden].mean()
    loss, _, _ = hidden_loss(out, b)
    assert float(loss) == pytest.approx(want, rel=1e-5)

    # a fed pixel's (and an empty pixel's) target value does not change the loss
    r, c = np.argwhere(fed)[0]
    e = np.argwhere(D == 0)[0]
    for key, val in (("target_intensity", 0.9), ("target_depth", 25.0)):
        changed = dict(b)
        t = b[key].clone()
        t[0, 0, r, c] = val
        t[0, 0, e[0], e[1]] = val
        changed[key] = t
        assert float(hidden_loss(out, changed)[0]) == float(loss)
    # and its gradient w.r.t. the targets is zero at every fed pixel, non-zero at hidden ones
    ti_t = b["target_intensity"].clone().requires_grad_(True)
    td_t = b["target_depth"].clone().requires_grad_(True)
    g_i, g_d = torch.autograd.grad(hidden_loss(out, {**b, "target_intensity": ti_t, "target_depth": td_t})[0],
                                   [ti_t, td_t])
    for g in (g_i[0, 0].numpy(), g_d[0, 0].numpy()):
        assert (g[fed] == 0).all() and (g[D == 0] == 0).all()
        assert (g[hidden] != 0).mean() > 0.95


def test_correspondences_by_hand():
    """A return 6 m ahead (1 m up) seen from a sensor 2 m further on lands 4 m ahead: the pixel of
    (4, 0, 1) is row floor((52 - atan2(1, 4)) / 59 * 240) = 154, column 690."""
    pano = PanoramicProjection()
    xyz_b = np.array([[6.0, 0.0, 1.0]], np.float32)
    a_T_b = np.eye(4)
    a_T_b[0, 3] = -2.0                       # a stands 2 m ahead of b
    r_a = math.sqrt(16 + 1)
    depth_a = np.zeros((240, 1380), np.float32)
    depth_a[154, 690] = r_a
    fa, fb = correspondences(xyz_b, np.array([7]), a_T_b, depth_a, pano)
    assert fa.tolist() == [154 * 1380 + 690] and fb.tolist() == [7]
    depth_a[154, 690] = r_a + 0.5            # another surface in front: no pair
    assert len(correspondences(xyz_b, np.array([7]), a_T_b, depth_a, pano)[0]) == 0
    same = np.eye(4)                         # the same range from both: no information, no pair
    depth_a[:] = 0
    depth_a[int((52 - math.degrees(math.atan2(1, 6))) / 59 * 240), 690] = math.sqrt(37)
    assert len(correspondences(xyz_b, np.array([7]), same, depth_a, pano)[0]) == 0


def test_consistency_loss_by_hand():
    L3 = torch.zeros(2, 1, 2, 3)
    L3[0, 0, 0, 1] = 0.5
    L3[1, 0, 1, 2] = 0.2
    L3[1, 0, 0, 0] = 0.1
    pairs = torch.tensor([[0, 1, 1, 5], [0, 0, 1, 0]])
    assert float(consistency_loss(L3, pairs)) == pytest.approx((0.3 + 0.1) / 2)
    assert consistency_loss(L3, torch.zeros(0, 4, dtype=torch.long)) is None


def _synthetic_frames(n=5, H=32, W=64):
    rng = np.random.default_rng(0)
    I, D = zip(*[_frame(rng, H, W) for _ in range(n)])
    pose = np.stack([np.eye(4)] * n)
    pose[:, 0, 3] = np.arange(n) * 2.0
    fa = np.flatnonzero(np.asarray(D[0]).reshape(-1) > 0)[:40]
    fb = np.flatnonzero(np.asarray(D[1]).reshape(-1) > 0)[:40]
    return {"intensity": np.stack(I), "depth": np.stack(D), "pose": pose, "group": np.zeros(n, np.int64),
            "held": np.arange(n) == n - 1, "pair_a": np.array([0]), "pair_b": np.array([1]),
            "pair_count": np.array([40]), "flat_a": fa, "flat_b": fb}


def test_fine_tune_resumes_exactly(tmp_path):
    """2 steps, stop, resume to 4 == 4 steps straight, bit for bit (weights and optimizer)."""
    init = _tiny_init(tmp_path / "init.pt")
    frames = _synthetic_frames()
    cfg = TrainConfig(steps=4, batch=3, lr=1e-3, ckpt_every=2, val_samples=1,
                      selfsup=SelfSupConfig(crop_width=32))
    kw = dict(device="cpu", threads=1, precision="fp32", progress=False)
    fine_tune(cfg, frames, init, tmp_path / "full", seed=5, **kw)
    import dataclasses

    fine_tune(dataclasses.replace(cfg, stop_at=2), frames, init, tmp_path / "part", seed=5, **kw)
    from superlidar.checkpoint import load_checkpoint

    half = load_checkpoint(tmp_path / "part" / "last.pt", "densifier")
    assert half["step"] == 2
    # resumed with another seed and learning rate on the command line: the run's own are kept
    fine_tune(dataclasses.replace(cfg, lr=0.5), frames, init, tmp_path / "part", seed=9, resume=True, **kw)
    a = load_checkpoint(tmp_path / "full" / "last.pt", "densifier")
    b = load_checkpoint(tmp_path / "part" / "last.pt", "densifier")
    assert a["step"] == b["step"] == 4
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    changed = [k for k in a["state_dict"] if not torch.equal(a["state_dict"][k], half["state_dict"][k])]
    assert any(k.startswith("dcm.") for k in changed) and any(not k.startswith("dcm.") for k in changed)
    assert [h["step"] for h in a["log"] if "val" in h] == [h["step"] for h in b["log"] if "val" in h] == [2, 4]


def test_from_bags_trains_on_a_written_bag(tmp_path, capsys):
    from densifier.infer import Densifier
    from densifier.selfsup import load_frames
    from superlidar.checkpoint import load_checkpoint
    from superlidar.cli import main
    from superlidar.sim.drives import make_drive
    from superlidar.sim.simulate import resolve_scene, simulate_bag

    scene = resolve_scene("atrium_a")
    drive = make_drive(scene, seed=0, n_stops=0, speed=1.0)
    simulate_bag(scene, seed=0, duration=3.5, out=tmp_path / "mine", drive=drive, progress=False)
    init = _tiny_init(tmp_path / "init.pt")
    out = tmp_path / "run"
    args = ["train", "densifier", "--from-bags", str(tmp_path / "mine"), "--init", str(init),
            "--out", str(out), "--precision", "fp32", "--threads", "1", "--no-progress",
            "--set", "steps=2", "--set", "ckpt_every=2", "--set", "val_samples=1",
            "--set", "selfsup.keyframe_stride=5", "--set", "selfsup.val_every=3"]
    assert main(args) == 0
    fr = load_frames(out / "frames.npz")
    # fused frames at sweeps 4, 9, ..., 34: seven, two of them (every third) held out
    assert len(fr["intensity"]) == 7 and fr["held"].tolist() == [False, False, True] * 2 + [False]
    assert len(fr["pair_a"]) >= 1 and fr["pair_count"].min() > 50
    assert not (fr["held"][fr["pair_a"]].any() or fr["held"][fr["pair_b"]].any())
    ck = load_checkpoint(out / "last.pt", "densifier")
    assert ck["step"] == 2 and ck["train"]["selfsup"]["hide"] == 0.2
    res = Densifier.load(out / "best.pt", precision="fp32").densify(fr["intensity"][0], fr["depth"][0])
    assert res.intensity.shape == (240, 1380) and np.isfinite(res.depth).all()
    capsys.readouterr()
    # bad input: one line, exit 2, the run kept
    assert main(["train", "densifier", "--from-bags", str(init), "--out", str(tmp_path / "r2"),
                 "--no-progress"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("superlidar: error:")
    bad = [a if a != str(out) else str(tmp_path / "r3") for a in args]
    assert main(bad + ["--set", "selfsup.crop_width=100"]) == 2
    assert main(bad[:4] + ["--init", str(tmp_path / "mine"), *bad[6:]]) == 2
    assert not (tmp_path / "r2").exists() and not (tmp_path / "r3").exists()   # nothing half-written
    assert (out / "last.pt").is_file()
