"""evaluation/motion_cost.py: a moving sample's ground truth is re-rendered bit for bit, its
static twin is a real 5-sweep input at the ground truth's pose, and bad data is refused."""

import numpy as np
import pytest

from evaluation import motion_cost as MC
from superlidar.errors import InputError


@pytest.fixture(scope="module")
def moving(tmp_path_factory):
    from superlidar.sim.dataset import BuildConfig, build_dataset

    out = tmp_path_factory.mktemp("mc") / "ds"
    build_dataset(out, BuildConfig(scenes=["atrium_a"], stops_per_scene=0, sweeps_gt=20,
                                   motion_seqs=1, motion_sweeps=8, seed=5, compress=False),
                  progress=False)
    return out


class _Passthrough:
    """A method that returns its input: its PSNR is the input's own against the ground truth."""
    key, name = "sparse", "Sparse input"

    @staticmethod
    def run(i, d):
        return {"intensity": i, "depth": d}


def test_static_twin_is_the_first_sweeps_of_the_ground_truth(moving):
    from superlidar.sim.dataset import BuildConfig, Task
    import json

    man = json.loads((moving / "manifest.json").read_text())
    cfg = BuildConfig(**{**man["build"], "scenes": man["scenes"]})
    twin, gt = MC.static_twin(cfg, Task("atrium_a", "motion", 0))
    has = twin["depth"] > 0
    assert 0.05 < has.mean() < 0.9                         # a sparse 5-sweep input
    # the twin's sweeps are the ground truth's first 5 of its 20: the static scene's returns are
    # never nearer than the ground truth's winner (only a moving agent, which the ground truth
    # holds as its first sweep saw it, may be: 19 of 83,230 pixels here)
    both = has & (gt["depth"] > 0)
    assert both.sum() == has.sum()
    assert np.mean(gt["depth"][both] <= twin["depth"][both] + 1e-4) > 0.999


def test_rows_score_both_inputs_against_the_stored_ground_truth(moving):
    (row,) = MC.motion_cost(moving, "any", [_Passthrough()], progress=False)
    assert row["speed"] in (0.7, 1.5) and row["odometry_error_m"] is not None
    # the input alone scores low (empty pixels count as 0) but finitely, moving or not
    assert 5.0 < row["sparse_static"] < 40.0 and 5.0 < row["sparse_moving"] < 40.0


def test_a_ground_truth_from_elsewhere_is_refused(moving, tmp_path):
    import shutil

    copy = tmp_path / "ds"
    shutil.copytree(moving, copy)
    (f,) = (copy / "samples").rglob("*-pano.npz")
    z = dict(np.load(f))
    z["dense_depth"] = z["dense_depth"] + 0.01
    np.savez(f, **z)
    with pytest.raises(InputError, match="not what this simulator renders"):
        MC.motion_cost(copy, "any", [_Passthrough()], progress=False)


def test_missing_dataset_is_one_line_and_exit_2(tmp_path, capsys):
    assert MC.main(["--data", str(tmp_path / "none"), "--methods", "ip_fast"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("motion_cost:") and "\n" not in err


def test_re_recorded_whole_sweep_fusion_is_the_stored_input_and_imu_fusion_differs(moving):
    import json

    from superlidar.sim.dataset import BuildConfig, Task

    man = json.loads((moving / "manifest.json").read_text())
    cfg = BuildConfig(**{**man["build"], "scenes": man["scenes"]})
    (meta,) = [s for s in man["samples"] if s["view"] == "pano"]
    stored = np.load(moving / meta["path"])
    task = Task("atrium_a", "motion", 0)
    sweeps, err = MC.refused_input(cfg, task, "sweeps", None, moving.parent / "work_sweeps")
    # the sequence's bag recorded again is the builder's, bit for bit, and so is its odometry
    np.testing.assert_array_equal(sweeps["intensity"], stored["fused_5_intensity"])
    np.testing.assert_array_equal(sweeps["depth"], stored["fused_5_depth"])
    assert err == pytest.approx((meta["odometry_error_m"], meta["odometry_error_deg"]), abs=1e-5)
    imu, _ = MC.refused_input(cfg, task, "imu", None, moving.parent / "work_imu")
    has = imu["depth"] > 0
    assert abs(has.mean() - (sweeps["depth"] > 0).mean()) < 0.02     # the same returns, moved
    assert not np.array_equal(imu["depth"], sweeps["depth"])
    (row,) = MC.motion_cost(moving, "any", [_Passthrough()], progress=False, fusion="imu")
    assert 5.0 < row["sparse_moving"] < 40.0


def test_a_voxel_without_re_recording_is_refused(moving, capsys):
    assert MC.main(["--data", str(moving), "--methods", "ip_fast", "--odometry-voxel", "0.3"]) == 2
    assert "--odometry-voxel needs --fusion" in capsys.readouterr().err


def test_a_vertical_history_under_three_sweeps_is_refused(moving, capsys):
    assert MC.main(["--data", str(moving), "--methods", "ip_fast", "--fusion", "imu",
                    "--vertical", "2"]) == 2
    assert "--vertical 2: 0 (off) or 3 sweeps or more" in capsys.readouterr().err


def test_window_error_measures_the_windows_translation_against_the_drive(moving):
    from evaluation import window_error as WE
    from scipy.spatial.transform import Rotation

    # a 5-pose window whose oldest position is 3 cm / 4 cm off in the newest pose's frame: 5 cm
    truth = np.repeat(np.eye(4)[None], 6, 0)
    truth[:, :3, 3] = np.c_[np.arange(6) * 0.15, np.zeros(6), np.zeros(6)]
    truth[-1, :3, :3] = Rotation.from_euler("z", 30, degrees=True).as_matrix()
    off = truth.copy()
    off[-5, :3, 3] += truth[-1, :3, :3] @ np.array([0.03, 0.04, 0.0])
    assert WE.window_translation_error(off, truth) == pytest.approx(0.05)
    # a straight drive at constant speed lies on the world line: the refit keeps it
    np.testing.assert_allclose(WE.world_line(truth, np.arange(6) * 0.1, 6)[:, :3, 3], truth[:, :3, 3],
                               atol=1e-12)
    # the dataset's moving sequence re-recorded: KISS-ICP, 2 lines, 2 steady refits without and
    # 2 with the accelerometer's height
    (row,) = WE.run(moving, "any", [3, 8], None)
    assert row[0].startswith("atrium_a-motion00") and len(row[2]) == 7
    assert all(0.0 <= e < 0.3 for e in row[2])
    assert WE.main(["--data", str(moving), "--history", "2"]) == 2


def test_bench_motion_with_the_imu_fusion_scores_the_sequence_fused_again(moving, tmp_path):
    """``superlidar bench motion --fusion imu`` scores the input that refused_input makes with
    superlidar's defaults (checked through the sparse row: the input's own RMSE against the
    stored ground truth, worked out here from that input); views are refused."""
    import json

    from evaluation.runner import Dataset
    from superlidar.cli import main
    from superlidar.odometry import STEADY_HISTORY, VERTICAL_HISTORY

    js = tmp_path / "m.json"
    assert main(["bench", "motion", "--data", str(moving), "--set", "split=any", "--set", "methods=sparse",
                 "--set", "speeds=[0.7, 1.5]", "--set", "fusion=imu", "--threads", "1",
                 "--json", str(js)]) == 0
    res = json.loads(js.read_text())
    row = next(r for r in res["rows"] if r["protocol"] == "masked")
    cfg, ((sample, task),) = MC.moving_sequences(moving, "any")
    img, _ = MC.refused_input(cfg, task, "imu", None, tmp_path / "work", STEADY_HISTORY, VERTICAL_HISTORY)
    arr = sample.load()
    valid = arr["dense_depth"] > 0
    rmse = float(np.sqrt(np.mean((np.clip(img["intensity"], 0, 1) - arr["dense_intensity"])[valid] ** 2)))
    assert row["rmse"] == pytest.approx(rmse, rel=1e-6)
    assert not np.array_equal(img["intensity"], arr["fused_5_intensity"])   # not the stored input
    assert any("--set fusion=imu" in n for n in res["notes"])
    assert main(["bench", "motion", "--data", str(moving), "--set", "split=any", "--set", "mode=views",
                 "--set", "methods=sparse", "--set", "fusion=imu"]) == 2
