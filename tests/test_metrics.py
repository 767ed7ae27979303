"""evaluation.metrics against hand-worked numbers and scikit-image."""

import numpy as np
import pytest
from skimage.metrics import structural_similarity

from evaluation import metrics as M


def test_known_mse_gives_known_psnr():
    gt = np.zeros((4, 6))
    pred = np.full((4, 6), 0.1)            # MSE = 0.01 -> PSNR = 10 log10(1 / 0.01) = 20 dB
    assert M.psnr(pred, gt) == pytest.approx(20.0, abs=1e-12)
    pred2 = np.full((4, 6), 0.01)          # MSE = 1e-4 -> 40 dB
    assert M.psnr(pred2, gt) == pytest.approx(40.0, abs=1e-12)
    assert M.psnr(gt, gt) == 100.0         # the authors' cap for a perfect image


def test_rmse_mae_and_mask_by_hand():
    gt = np.array([[0.2, 0.4], [0.6, 0.8]])
    pred = np.array([[0.3, 0.1], [0.6, 0.0]])
    mask = np.array([[True, True], [False, False]])
    # masked errors: +0.1, -0.3 -> RMSE sqrt(0.05), MAE 0.2
    assert M.rmse(pred, gt, mask) == pytest.approx(np.sqrt(0.05))
    assert M.mae(pred, gt, mask) == pytest.approx(0.2)
    # all pixels: errors 0.1, 0.3, 0, 0.8 -> MSE (0.01 + 0.09 + 0 + 0.64) / 4 = 0.185
    assert M.rmse(pred, gt) == pytest.approx(np.sqrt(0.185))
    assert M.mae(pred, gt) == pytest.approx(1.2 / 4)
    assert M.psnr(pred, gt, mask) == pytest.approx(10 * np.log10(1 / 0.05))


def test_ssim_of_constant_images_by_hand():
    # constant images: no variance, so SSIM = (2 a b + C1) / (a^2 + b^2 + C1)
    a, b, c1 = 0.5, 0.25, 0.01 ** 2
    x, y = np.full((20, 20), a), np.full((20, 20), b)
    assert M.ssim(x, y) == pytest.approx((2 * a * b + c1) / (a * a + b * b + c1), abs=1e-12)
    assert M.ssim(x, x) == pytest.approx(1.0, abs=1e-12)


@pytest.mark.parametrize("shape,seed", [((32, 96), 0), ((40, 57), 1), ((240, 160), 2)])
def test_ssim_matches_skimage(shape, seed):
    rng = np.random.default_rng(seed)
    gt = rng.random(shape)
    pred = np.clip(gt + 0.15 * rng.standard_normal(shape), 0, 1)
    ref, ref_map = structural_similarity(pred, gt, gaussian_weights=True, sigma=1.5,
                                         use_sample_covariance=False, data_range=1, full=True)
    assert abs(M.ssim(pred, gt) - ref) < 1e-6
    assert np.abs(M.ssim_map(pred, gt) - ref_map).max() < 1e-6
    mask = rng.random(shape) < 0.3
    assert abs(M.ssim(pred, gt, mask) - ref_map[mask].mean()) < 1e-6


def test_score_protocols_by_hand():
    # GT has returns (0.5) on the left half, nothing (0) on the right; prediction = GT + 0.05 on
    # the left and 0.1 on the right.
    gt = np.zeros((16, 16))
    gt[:, :8] = 0.5
    valid = gt > 0
    pred = np.where(valid, 0.55, 0.1)
    s = M.score(pred, gt, valid)
    assert s["masked"]["rmse"] == pytest.approx(0.05)
    assert s["masked"]["mae"] == pytest.approx(0.05)
    assert s["masked"]["psnr"] == pytest.approx(20 * np.log10(1 / 0.05))
    # paper: GT min-max -> /0.5, prediction mapped alike -> errors 0.1 (left) and 0.2 (right)
    assert s["paper"]["rmse"] == pytest.approx(np.sqrt((0.01 + 0.04) / 2))
    assert s["paper"]["mae"] == pytest.approx(0.15)
    assert s["paper"]["psnr"] == pytest.approx(-20 * np.log10(np.sqrt(0.025)))
    # masked clips the prediction to [0, 1]; paper does not
    over = np.where(valid, 1.5, 0.0)
    s2 = M.score(over, gt, valid)
    assert s2["masked"]["mae"] == pytest.approx(0.5)
    # paper: GT -> 1 (left) / 0, prediction 1.5 / 0.5 = 3 (left) / 0 -> |err| 2 on half the image
    assert s2["paper"]["mae"] == pytest.approx(1.0)


def test_mean_scores_averages_per_image():
    a = {p: {m: 1.0 for m in M.METRICS} for p in M.PROTOCOLS}
    b = {p: {m: 3.0 for m in M.METRICS} for p in M.PROTOCOLS}
    out = M.mean_scores([a, b])
    assert out["masked"]["psnr"] == 2.0 and out["paper"]["mae"] == 2.0
