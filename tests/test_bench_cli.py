"""The bench commands end to end on a tiny dataset written here in the manifest contract."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
import torch

from superlidar.cli import main

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"


def _images(rng, h, w):
    r, c = np.mgrid[:h, :w]
    depth = (6.0 + 3.0 * np.cos(2 * np.pi * c / w) + 0.1 * r).astype(np.float32)
    depth[:3] = 0.0                                   # sky: no return in the top rows
    refl = np.where(((r // 4) + (c // 6)) % 2 == 0, 0.3, 0.8).astype(np.float32)
    inten = (refl * 0.6 * np.exp(-0.05 * depth)).astype(np.float32)
    inten[depth == 0], refl[depth == 0] = 0.0, 0.0
    out = {"dense_intensity": inten, "dense_depth": depth, "reflectance": refl}
    for n, keep in ((1, 0.1), (5, 0.3), (10, 0.5)):
        m = (rng.random((h, w)) < keep) & (depth > 0)
        out[f"sparse_{n}_intensity"] = np.where(m, inten, 0).astype(np.float32)
        out[f"sparse_{n}_depth"] = np.where(m, depth, 0).astype(np.float32)
    return out


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    root = tmp_path_factory.mktemp("tiny_ds")
    rng = np.random.default_rng(0)
    samples = []

    def add(sid, split, kind, view, h, w, speed=None):
        arr = _images(rng, h, w)
        if kind == "motion":
            arr = {k: v for k, v in arr.items() if not k.startswith("sparse")}
            m = (rng.random((h, w)) < 0.3) & (arr["dense_depth"] > 0)
            arr["fused_5_intensity"] = np.where(m, arr["dense_intensity"], 0).astype(np.float32)
            arr["fused_5_depth"] = np.where(m, arr["dense_depth"], 0).astype(np.float32)
        (root / "samples").mkdir(exist_ok=True)
        np.savez(root / "samples" / f"{sid}.npz", **arr)
        s = {"id": sid, "split": split, "scene": "plaza", "kind": kind, "view": view,
             "path": f"samples/{sid}.npz"}
        if speed is not None:
            s["speed"] = speed
        samples.append(s)

    add("p0", "test", "static", "pano", 32, 96)
    add("p1", "test", "static", "pano", 32, 96)
    add("p2", "train", "static", "pano", 32, 96)
    add("v0", "test", "static", "front", 24, 48)
    add("m0", "test", "motion", "pano", 32, 96, speed=0.7)
    add("m1", "test", "motion", "pano", 32, 96, speed=1.5)
    manifest = {"format": "superlidar-dataset/1", "sensor": "mid360",
                "projection": {"pano": {"width": 96, "height": 32}}, "seed": 0, "samples": samples}
    (root / "manifest.json").write_text(json.dumps(manifest))

    weights = tmp_path_factory.mktemp("weights")
    from densifier.baselines.released import ReleasedNet
    from densifier.baselines.s2d import SparseToDense

    torch.manual_seed(0)
    for arch, cls in (("s2d", SparseToDense), ("released", ReleasedNet)):
        kw = {"width": 4, "resnet": 18, "circular": True}
        torch.save({"arch": arch, "kwargs": kw, "state_dict": cls(**kw).state_dict(), "mode": "pano", "step": 0},
                   weights / f"densifier_{arch}_pano.pt")
    (weights / "densifier_lidarnet_pano.pt").write_bytes(b"not a checkpoint")
    return root, weights


def _run(argv, capsys):
    code = main(list(argv) + ["--threads", "1"])   # one thread: robust on a shared, loaded CPU
    cap = capsys.readouterr()
    return code, cap.out, cap.err


def _sparse_rmse_by_hand(root, ids, key):
    vals = []
    for sid in ids:
        z = np.load(root / "samples" / f"{sid}.npz")
        v = z["dense_depth"] > 0
        vals.append(np.sqrt(np.mean((z[f"{key}_intensity"][v] - z["dense_intensity"][v]) ** 2)))
    return float(np.mean(vals))


def test_bench_densify_end_to_end(tiny, tmp_path, capsys):
    root, weights = tiny
    js, md, fig = tmp_path / "t1.json", tmp_path / "t1.md", tmp_path / "fig"
    code, out, err = _run(["bench", "densify", "--data", str(root), "--weights", str(weights),
                           "--set", "methods=sparse,ip_fast,ip_multi,s2d,released,pncnn",
                           "--json", str(js), "--md", str(md), "--fig", str(fig)], capsys)
    assert code == 0, err
    res = json.loads(js.read_text())
    assert res["header"]["manifest_sha256"] == hashlib.sha256((root / "manifest.json").read_bytes()).hexdigest()
    assert res["header"]["command"].startswith("superlidar bench densify")
    assert res["header"]["machine"]["cores"] >= 1
    main_rows = [r for r in res["rows"] if r["target"] == "dense_intensity"]
    methods = {r["method"] for r in main_rows}
    assert methods == {"Sparse input (no fill)", "IP-basic (fast)", "IP-basic (multiscale)", "Sparse-to-Dense",
                       "Released (S2D + quadratic comp.)"}
    for m in methods:   # both protocols, always
        assert sorted(r["protocol"] for r in main_rows if r["method"] == m) == ["masked", "paper"]
    assert all(r["n"] == 2 for r in main_rows)          # the two static pano test samples, not train/view
    sparse = next(r for r in main_rows if r["method"].startswith("Sparse input") and r["protocol"] == "masked")
    assert sparse["rmse"] == pytest.approx(_sparse_rmse_by_hand(root, ["p0", "p1"], "sparse_5"), rel=1e-6)
    ipb = next(r for r in main_rows if r["method"] == "IP-basic (fast)" and r["protocol"] == "masked")
    assert ipb["rmse"] < sparse["rmse"] and ipb["ms"] > 0 and ipb["device"] == "cpu (1 thread)"
    # the released net has a compensated output: rows against the true reflectance
    assert any(r["target"] == "reflectance" and "L3" in r["method"] for r in res["rows"])
    assert any("pNCNN: skipped" in n for n in res["notes"])
    assert "Sparse-to-Dense: densifier_s2d_pano.pt, step 0" in res["notes"]   # what each row was trained for
    assert "| Method |" in md.read_text() and "IP-basic (fast)" in out
    import matplotlib.image as mpimg
    img = mpimg.imread(fig / "fig8_pano.png")
    assert img.shape[0] > 100 and img.shape[1] > 200
    assert (fig / "fig7_pano.png").is_file()


def test_bench_densify_views_and_bad_checkpoint(tiny, tmp_path, capsys):
    root, weights = tiny
    js = tmp_path / "v.json"
    rrd = tmp_path / "v.rrd"
    code, _, err = _run(["bench", "densify", "--data", str(root), "--weights", str(weights), "--set", "mode=views",
                         "--set", "methods=sparse,ip_fast,s2d", "--json", str(js), "--rrd", str(rrd)], capsys)
    assert code == 0, err
    assert rrd.stat().st_size > 1000
    res = json.loads(js.read_text())
    assert {r["n"] for r in res["rows"]} == {1}        # the single front view
    assert any("Sparse-to-Dense: skipped" in n for n in res["notes"])   # no views checkpoint
    code, _, err = _run(["bench", "densify", "--data", str(root), "--weights", str(weights),
                         "--set", "methods=lidarnet", "--json", str(tmp_path / "bad.json")], capsys)
    assert code == 2 and err.startswith("superlidar: error:") and err.count("\n") == 1
    assert not (tmp_path / "bad.json").exists()


def test_make_figures_and_bf16(tiny, tmp_path, capsys):
    from evaluation.figures import make_figures

    root, weights = tiny
    paths = make_figures(root, weights, tmp_path / "img", mode="pano", methods=["ip_fast", "released"])
    assert sorted(p.name for p in paths) == ["fig7_pano.png", "fig8_pano.png"]
    assert all(p.stat().st_size > 5000 for p in paths)
    js = tmp_path / "b.json"
    code, _, err = _run(["bench", "densify", "--data", str(root), "--weights", str(weights), "--bf16",
                         "--set", "methods=s2d", "--set", "limit=1", "--json", str(js)], capsys)
    assert code == 0, err
    row = json.loads(js.read_text())["rows"][0]
    assert row["device"] == "cpu (1 thread), bf16" and row["n"] == 1


def test_bench_densify_int8_rows(tiny, tmp_path, capsys):
    """--int8 runs our row's U-Net blocks in int8 from the calibration beside its weights (its
    scores near the fp32 row's); without a calibration the row runs fp32 and a note says so."""
    import shutil

    from densifier.int8 import ALL_BLOCKS, calibrate_densifier, save_calibration
    from densifier.infer import Densifier
    from test_densifier_infer import _ckpt

    root, weights = tiny
    mine = tmp_path / "w"
    shutil.copytree(weights, mine)
    _ckpt(mine / "densifier_pano.pt", width=4, mode="pano")
    rows = {}
    for tag in ("fp32", "int8-missing", "int8"):
        if tag == "int8":
            z = np.load(root / "samples" / "p2.npz")                        # the train panorama
            model = Densifier.load(mine / "densifier_pano.pt", precision="fp32").model
            save_calibration(mine / "densifier_pano.pt", calibrate_densifier(
                model, [(z["sparse_5_intensity"], z["sparse_5_depth"])], ALL_BLOCKS))
        js = tmp_path / f"{tag}.json"
        code, _, err = _run(["bench", "densify", "--data", str(root), "--weights", str(mine),
                             "--set", "methods=ours"] + ([] if tag == "fp32" else ["--int8"]) +
                            ["--json", str(js)], capsys)
        assert code == 0, err
        res = json.loads(js.read_text())
        rows[tag] = next(r for r in res["rows"] if r["target"] == "dense_intensity" and r["protocol"] == "masked")
        rows[tag]["notes"] = res["notes"]
    assert rows["fp32"]["device"] == "cpu (1 thread)" == rows["int8-missing"]["device"]
    assert any("no int8 calibration" in n for n in rows["int8-missing"]["notes"])
    assert rows["int8-missing"]["psnr"] == pytest.approx(rows["fp32"]["psnr"], abs=1e-4)
    assert rows["int8"]["device"] == "cpu (1 thread), int8"
    assert any("int8 blocks enc.0" in n for n in rows["int8"]["notes"])
    assert rows["int8"]["psnr"] != rows["fp32"]["psnr"]
    assert rows["int8"]["psnr"] == pytest.approx(rows["fp32"]["psnr"], abs=1.0)


def test_bench_frames(tiny, tmp_path, capsys):
    root, weights = tiny
    js = tmp_path / "f.json"
    code, _, err = _run(["bench", "frames", "--data", str(root), "--weights", str(weights),
                         "--set", "methods=sparse,ip_fast", "--json", str(js)], capsys)
    assert code == 0, err
    rows = json.loads(js.read_text())["rows"]
    assert sorted({r["frames"] for r in rows}) == [1, 5, 10]
    for n in (1, 5, 10):
        r = next(r for r in rows if r["frames"] == n and r["method"].startswith("Sparse") and r["protocol"] == "masked")
        assert r["rmse"] == pytest.approx(_sparse_rmse_by_hand(root, ["p0", "p1"], f"sparse_{n}"), rel=1e-6)


def test_bench_motion(tiny, tmp_path, capsys):
    root, weights = tiny
    js = tmp_path / "m.json"
    code, out, err = _run(["bench", "motion", "--data", str(root), "--weights", str(weights),
                           "--json", str(js)], capsys)
    assert code == 0, err
    res = json.loads(js.read_text())
    assert sorted({r["speed"] for r in res["rows"]}) == [0.7, 1.5]
    assert all(r["n"] == 1 for r in res["rows"])
    assert any("Ours (no motion aug.): skipped" in n for n in res["notes"])
    assert any("Ours: skipped" in n for n in res["notes"])
    sp = next(r for r in res["rows"] if r["speed"] == 0.7 and r["method"].startswith("Sparse") and r["protocol"] == "masked")
    assert sp["rmse"] == pytest.approx(_sparse_rmse_by_hand(root, ["m0"], "fused_5"), rel=1e-6)


@pytest.mark.skipif(not (REAL / "livox_detection_frame" / "test_data.csv").is_file(), reason="no shared real data")
def test_bench_real(tmp_path, capsys):
    js = tmp_path / "r.json"
    code, _, err = _run(["bench", "real", "--set", "files=livox_detection_frame/test_data.csv",
                         "--set", "methods=ip_fast", "--weights", str(tmp_path), "--json", str(js)], capsys)
    assert code == 0, err
    res = json.loads(js.read_text())
    row = next(r for r in res["rows"] if r["file"] == "test_data.csv")
    assert row["hidden_pixels"] > 500 and row["protocol"] == "masked"
    # hiding 20 % of the ~14k returns: far fewer pixels than returns, all scored ones truly returned
    assert row["returns"] > 10000
    assert 0.0 < row["rmse"] < 0.3 and row["psnr"] > 10


def test_bench_bad_input(tmp_path, capsys):
    code, _, err = _run(["bench", "densify", "--data", str(tmp_path / "nope")], capsys)
    assert code == 2 and "no manifest.json" in err
    code, _, err = _run(["bench", "frames"], capsys)
    assert code == 2 and "--data DIR or --seed S" in err
    code, _, err = _run(["bench", "densify", "--data", str(tmp_path), "--set", "methods=magic"], capsys)
    assert code == 2 and "unknown method" in err


def test_bench_frames_from_seed_builds_fresh_test_data(tmp_path, capsys):
    js, cache = tmp_path / "s.json", tmp_path / "seed_data"
    code, _, err = _run(["bench", "frames", "--seed", "3", "--set", "seed_scenes=parking_lot_b",
                         "--set", "seed_sweeps_gt=10", "--cache", str(cache), "--set", "methods=sparse,ip_fast",
                         "--set", "frames=[1, 10]", "--json", str(js)], capsys)
    assert code == 0, err
    res = json.loads(js.read_text())
    # the results record the config they ran with, and the command line that repeats it
    assert res["config"]["frames"] == [1, 10] and res["config"]["methods"] == ["sparse", "ip_fast"]
    assert "--set 'frames=[1, 10]'" in res["header"]["command"]
    man = json.loads((cache / "manifest.json").read_text())
    assert man["build"]["world"] == 3                  # fresh layouts of the scenes (world 3)
    assert man["seed"] == 3 and res["header"]["manifest_sha256"] == \
        hashlib.sha256((cache / "manifest.json").read_bytes()).hexdigest()
    rows = [r for r in res["rows"] if r["protocol"] == "masked"]
    assert {r["n"] for r in rows} == {1}
    sp1 = next(r for r in rows if r["frames"] == 1 and r["method"].startswith("Sparse"))
    sp10 = next(r for r in rows if r["frames"] == 10 and r["method"].startswith("Sparse"))
    assert sp10["rmse"] < sp1["rmse"]       # ten sweeps cover more of the ground truth than one
