"""evaluation/gt_repeatability.py: the stored ground truth is rebuilt exactly, a second draw of
it from the same window is the same image, and the ceiling is half the draws' mean square."""

import math

import numpy as np
import pytest

from evaluation import gt_repeatability as G
from superlidar.errors import InputError


@pytest.fixture(scope="module")
def stop(tmp_path_factory):
    from superlidar.sim.dataset import BuildConfig, build_dataset

    out = tmp_path_factory.mktemp("gt") / "ds"
    build_dataset(out, BuildConfig(scenes=["atrium_a"], stops_per_scene=1, sweeps_gt=20,
                                   motion_seqs=0, seed=5, compress=False), progress=False)
    return out


def test_same_window_is_the_same_ground_truth(stop):
    (row,) = G.repeatability(stop, "any", offset_sweeps=G.INPUT_SWEEPS, progress=False)
    assert row["psnr_b"] == 100.0 and row["ceiling"] == 100.0 and row["b_share"] == 1.0


def test_other_sweeps_give_another_draw_and_its_ceiling(stop):
    (row,) = G.repeatability(stop, "any", offset_sweeps=40, progress=False)
    assert 10.0 < row["psnr_b"] < 60.0
    # PSNR of the full mean square, and of half of it: 10 log10(2) dB apart
    assert row["ceiling"] - row["psnr_b"] == pytest.approx(10 * math.log10(2), abs=1e-6)
    assert G.ceiling_db(0.02) == pytest.approx(10 * math.log10(100.0))


def test_a_stored_ground_truth_from_elsewhere_is_refused(stop, tmp_path):
    import shutil

    copy = tmp_path / "ds"
    shutil.copytree(stop, copy)
    (f,) = (copy / "samples").rglob("*-pano.npz")
    z = dict(np.load(f))
    z["dense_intensity"] = z["dense_intensity"] * 0.5
    np.savez(f, **z)
    with pytest.raises(InputError, match="not what this simulator builds"):
        G.repeatability(copy, "any", progress=False)


def test_missing_dataset_is_one_line_and_exit_2(tmp_path, capsys):
    assert G.main(["--data", str(tmp_path / "none"), "--methods", ""]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("gt_repeatability:") and "\n" not in err
