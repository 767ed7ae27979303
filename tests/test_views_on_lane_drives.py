"""benchmarks/views_on_lane_drives.py on a two-view lane dataset whose scores are worked out by hand."""

import importlib.util
import json
from pathlib import Path

import numpy as np

_spec = importlib.util.spec_from_file_location(
    "views_on_lane_drives", Path(__file__).resolve().parents[1] / "benchmarks" / "views_on_lane_drives.py")
bench = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(bench)


def _dataset(root: Path) -> None:
    """Two front views: the dense truth 0.5 everywhere a ground-truth return lies (all but the top
    row), a densified L2 0.1 too bright there (masked MSE 0.01: PSNR 20 dB); the second view by
    night with L2 off by 0.01 (PSNR 40 dB)."""
    (root / "samples").mkdir(parents=True)
    H, W = 24, 48
    samples = []
    for k, (cond, err) in enumerate((("day", 0.1), ("night", 0.01))):
        dense_depth = np.full((H, W), 10.0, np.float32)
        dense_depth[0] = 0.0                                   # no return: outside the mask
        sparse = np.zeros((H, W), np.float32)
        depth = np.zeros((H, W), np.float32)
        sparse[::2, ::2], depth[::2, ::2] = 0.5, 10.0
        l2 = np.full((H, W), 0.5 + err, np.float32)
        l2[0] = 0.9                                            # wrong where nothing is scored
        path = f"samples/v{k}.npz"
        np.savez(root / path, dense_intensity=np.full((H, W), 0.5, np.float32), dense_depth=dense_depth,
                 fused_5_intensity=sparse, fused_5_depth=depth, densified_raw_intensity=l2,
                 densified_intensity=l2, reflectance=np.full((H, W), 0.5, np.float32))
        samples.append({"id": f"v{k}", "split": "test", "path": path, "condition": cond, "speed": 2.0})
    (root / "manifest.json").write_text(json.dumps({"format": "superlidar-dataset/1", "samples": samples}))


def test_masked_psnr_of_the_stored_views_per_condition(tmp_path):
    _dataset(tmp_path / "d")
    out = tmp_path / "r.json"
    assert bench.main(["--data", str(tmp_path / "d"), "--json", str(out)]) == 0
    rows = {(r["rows"], r["method"]): r for r in json.loads(out.read_text())["rows"]}
    assert abs(rows[("day", "ours")]["psnr"] - 20.0) < 1e-3
    assert abs(rows[("night", "ours")]["psnr"] - 40.0) < 1e-3
    assert abs(rows[("all", "ours")]["psnr"] - 30.0) < 1e-3             # the mean over views
    assert rows[("all", "ours")]["n"] == 2 and rows[("day", "ours")]["n"] == 1
    assert rows[("all", "ip_fast")]["psnr"] > rows[("all", "sparse")]["psnr"]   # filling helps


def test_no_dataset_is_one_line_exit_2(tmp_path, capsys):
    assert bench.main(["--data", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err
    assert err.strip().count("\n") == 0 and "manifest.json" in err
