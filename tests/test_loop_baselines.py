"""The loop baselines as configured for this sensor and mount (apps/loop_closure/sensor.py), and
the one rule that chooses every method's acceptance threshold on val drives
(evaluation/loop_thresholds.py). Expected values are worked out by hand from the rules'
statements: heights keep their height above the ground (KITTI's HDL-64E is 1.73 m up), radii
their share of the reach (KITTI's 120 m)."""

from __future__ import annotations

import numpy as np
import pytest

from apps.loop_closure.iris import Iris, IrisConfig
from apps.loop_closure.isc import ISC, ISCConfig
from apps.loop_closure.scan_context import SCConfig, ScanContext
from apps.loop_closure.sensor import baseline_configs, sensor_max_range
from evaluation.loop_thresholds import choose_threshold, main, open_thresholds, pooled
from superlidar.errors import InputError


def test_the_robot_mount_band_and_radii_worked_out_by_hand():
    """0.45 m mount, 70 m reach. ISC: -0.9 + 1.73 - 0.45 = 0.38 and 30 + 1.28 = 31.28; 40 m x
    70 / 120 = 23.33. Scan Context: 2.0 - 1.73 + 0.45 = 0.72; 80 x 70 / 120 = 46.67. Iris: 5.0 -
    1.28 = 3.72; 1 m rings x 70 / 120 = 0.5833 (80 of them, 46.67 m)."""
    c = baseline_configs(0.45, 70.0)
    assert c["isc"].z_min == pytest.approx(0.38) and c["isc"].z_max == pytest.approx(31.28)
    assert c["isc"].max_dist == pytest.approx(23.3333, abs=1e-4)
    assert c["sc"].lidar_height == pytest.approx(0.72) and c["sc"].max_radius == pytest.approx(46.6667, abs=1e-4)
    assert c["iris"].z_offset == pytest.approx(3.72) and c["iris"].ring == pytest.approx(0.58333, abs=1e-5)
    assert (c["isc"].rings, c["isc"].sectors, c["sc"].rings, c["iris"].rows) == (20, 60, 20, 80)
    # KITTI's own mount and reach give back the published configs
    k = baseline_configs(1.73, 120.0)
    assert k["isc"] == ISCConfig() and k["sc"] == SCConfig() and k["iris"] == IrisConfig()
    # the simulated MID-360: 40 m at 10 % reflectivity, 40 x 8^0.269 = 69.98 m at 80 %
    assert sensor_max_range() == pytest.approx(69.98, abs=0.01)
    assert sensor_max_range(0.1) == pytest.approx(40.0)


def test_the_derived_band_sees_the_same_heights_above_the_ground_as_on_kitti():
    """ISC drops what is lower than 0.83 m above the ground: on the 0.45 m mount a point 0.5 m
    up (z = 0.05) is dropped and one 1.0 m up (z = 0.55) kept, where KITTI's -0.9 kept both.
    Iris puts the ground (z = -0.45 here, -1.73 on KITTI) in the same bit, ceil(3.27) = 4.
    Scan Context's cell of a 2 m high point (z = 1.55) holds 2 + 0.27 = 2.27, as on KITTI."""
    c = baseline_configs(0.45, 70.0)
    low, high = np.array([[5.0, 0.0, 0.05]]), np.array([[5.0, 0.0, 0.55]])
    ones = np.ones(1)
    assert ISC(c["isc"]).describe(low, ones).sum() == 0
    assert ISC(c["isc"]).describe(high, ones).sum() == 2.0        # intensity 1, +1 for occupied
    assert ISC().describe(low, ones).sum() == 2.0                 # KITTI's band keeps it
    ground_here = Iris(c["iris"]).image(np.array([[5.0, 0.0, -0.45]]))
    ground_kitti = Iris().image(np.array([[5.0, 0.0, -1.73]]))
    assert ground_here.max() == ground_kitti.max() == 1 << 4
    assert ScanContext(c["sc"]).describe(np.array([[5.0, 0.0, 1.55]])).max() == pytest.approx(2.27)
    assert ScanContext().describe(np.array([[5.0, 0.0, 0.27]])).max() == pytest.approx(2.27)


def test_the_threshold_rule_on_hand_made_lists():
    # 0.9 T, 0.8 T, 0.7 F, 0.6 T; 4 revisits: precision 1, 1, 2/3, 3/4 -> lowest at >= 99 %: 0.8
    c = choose_threshold([0.7, 0.9, 0.6, 0.8], [False, True, True, True], 4)
    assert (c["threshold"], c["rule"], c["tp"], c["fp"]) == (0.8, "precision", 2, 0)
    assert c["precision"] == 1.0 and c["recall"] == 0.5
    # every candidate true: the lowest score (all of them), recall 3 / 5
    c = choose_threshold([30, 45, 26], [True, True, True], 5)
    assert (c["threshold"], c["recall"]) == (26, 0.6)
    # none reaches 99 % (0.9 F, 0.8 T, 0.7 T, 0.6 F; 4 revisits): F1 0, 1/3, 4/7, 1/2 -> 0.7
    c = choose_threshold([0.9, 0.8, 0.7, 0.6], [False, True, True, False], 4)
    assert (c["threshold"], c["rule"], c["tp"], c["fp"]) == (0.7, "max F1", 2, 1)
    # a tie is one cut: 0.8 T and 0.8 F together are 1 / 2, below 99 %; above them 0.9 T alone
    c = choose_threshold([0.9, 0.8, 0.8], [True, True, False], 3)
    assert (c["threshold"], c["precision"]) == (0.9, 1.0)
    # equal F1 (2 revisits; F T F F F T: 2 TP / (k + 2) is 1/2 at 0.8 (k = 2) and at 0.4 (k = 6)):
    # the higher threshold
    c = choose_threshold([0.9, 0.8, 0.7, 0.6, 0.5, 0.4], [False, True, False, False, False, True], 2)
    assert (c["threshold"], c["rule"], c["tp"]) == (0.8, "max F1", 1)
    with pytest.raises(InputError):
        choose_threshold([], [], 3)


def test_candidates_are_pooled_over_drives_per_threshold_key():
    rows = [{"threshold_key": "isc", "candidates": [[0.9, True], [0.5, False]], "n_revisits": 3},
            {"threshold_key": "ours_none", "candidates": [[40.0, True]], "n_revisits": 2},
            {"threshold_key": "isc", "candidates": [[0.7, True]], "n_revisits": 4}]
    p = pooled(rows)
    assert p["isc"] == ([0.9, 0.5, 0.7], [True, False, True], 7)
    assert choose_threshold(*p["isc"])["threshold"] == 0.7        # 2 TP of 7 revisits at 100 %
    assert p["ours_none"] == ([40.0], [True], 2)


def test_the_val_run_opens_every_key_it_runs_and_refuses_reporting_seeds(tmp_path, capsys):
    assert open_thresholds(["methods=[ours,sc]", "sources=[none,pncnn]"]) == [
        "detect.thresholds.sc=0", "detect.thresholds.ours_none=0", "detect.thresholds.ours_pncnn=0"]
    for seed in ("91001", "1"):
        assert main(["--seeds", "2", seed, "--work", str(tmp_path / "w"), "--out", str(tmp_path / "t.yaml")]) == 2
        assert capsys.readouterr().err.startswith("superlidar: error: seed")
    assert not (tmp_path / "t.yaml").exists() and not (tmp_path / "w").exists()


def test_the_shipped_thresholds_come_from_the_file():
    import yaml

    from apps.loop_closure.detect import THRESHOLDS_FILE, DetectConfig

    with open(THRESHOLDS_FILE) as f:
        shipped = yaml.safe_load(f)["thresholds"]
    assert DetectConfig().thresholds == {k: float(v) for k, v in shipped.items()}
    assert {"isc", "iris", "sc", "ours_model", "ours_ip_basic", "ours_none"} <= set(shipped)


def test_pncnn_is_an_image_source_through_the_densifier_loader():
    """`keyframes.densifier=pncnn` loads the shipped pNCNN weights with the model's loader: a
    sparse image of one depth (5 m on every 4th pixel) comes back filled, near 5 m (a
    normalized convolution averages its inputs)."""
    from apps.loop_closure.keyframes import make_densify

    fn, what = make_densify("pncnn")
    assert what == "pncnn (densifier_pncnn_pano.pt)"
    i, d = np.zeros((32, 128), np.float32), np.zeros((32, 128), np.float32)
    i[::4, ::4], d[::4, ::4] = 0.5, 5.0
    oi, od = fn(i, d)
    assert oi.shape == od.shape == (32, 128)
    assert (od > 0).mean() > 0.9 > 0.1 > (d > 0).mean()
    assert abs(float(np.median(od)) - 5.0) < 0.5
    with pytest.raises(InputError, match="pncnn"):
        make_densify("pncnnn")


def test_bench_loops_refuses_a_source_whose_threshold_was_never_chosen(tmp_path, capsys):
    """The shipped file has no pNCNN threshold (not run on val): bench loops says so before any
    work and leaves nothing behind."""
    from superlidar.cli import main as superlidar

    out = tmp_path / "out"
    assert superlidar(["bench", "loops", "--out", str(out), "--set", "envs=[garden]",
                       "--set", "sources=[model,pncnn]"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("superlidar: error: detect.thresholds has no 'ours_pncnn'") and not out.exists()
