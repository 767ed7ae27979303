"""evo's APE (Umeyama SE(3)-aligned translation RMSE) and RPE (per travelled distance) on
hand-made trajectories whose errors are worked out by hand."""

import math

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from apps.loop_closure.evaluate import ate_rmse, distance_pairs, rpe


def _poses(xyz, yaws_deg=None):
    T = np.tile(np.eye(4), (len(xyz), 1, 1))
    T[:, :3, 3] = xyz
    if yaws_deg is not None:
        T[:, :3, :3] = Rotation.from_euler("z", np.reshape(yaws_deg, (-1, 1)), degrees=True).as_matrix()
    return T


def _moved(T, yaw_deg=37.0, t=(4.0, -2.0, 1.5)):
    A = np.eye(4)
    A[:3, :3] = Rotation.from_euler("zyx", [yaw_deg, 10.0, -5.0], degrees=True).as_matrix()
    A[:3, 3] = t
    return A @ T


CUBE = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], float)


def test_ape_is_zero_for_a_rigidly_moved_trajectory_and_the_scale_error_otherwise():
    ref = _poses(CUBE)
    assert ate_rmse(_moved(ref), ref) == pytest.approx(0.0, abs=1e-9)
    # 10 % too large about the centroid, then moved: no rotation or shift undoes a scale, the
    # best SE(3) fit is the move's inverse and every corner is 0.1 * sqrt(3) m off
    assert ate_rmse(_moved(_poses(1.1 * CUBE)), ref) == pytest.approx(0.1 * math.sqrt(3), abs=1e-9)
    # unaligned, the move itself counts
    assert ate_rmse(_poses(CUBE + [3.0, 4.0, 0.0]), ref, align=False) == pytest.approx(5.0)


LINE = np.stack([np.arange(31.0), np.zeros(31), np.zeros(31)], 1)     # 1 m steps along x


def test_distance_pairs_follow_evo():
    ref = _poses(LINE)
    assert distance_pairs(ref, 10.0) == [(10, 20), (20, 30)]        # the first id lies 10 m on
    pairs = distance_pairs(ref, 10.0, all_pairs=True)
    # from 0..20 exactly 10 m on; from 21 the end lies 9 m on, within 10 % of 10 m; from 22 not
    assert pairs == [(i, i + 10) for i in range(21)] + [(21, 30)]


def test_rpe_of_a_scale_drift_is_the_drift_over_the_distance():
    ref, est = _poses(LINE), _poses(1.02 * LINE)
    r = rpe(_moved(est), ref, 10.0, all_pairs=False)
    assert r["pairs"] == 2 and r["rpe_t"] == pytest.approx(0.2) and r["rpe_r"] == pytest.approx(0.0, abs=1e-9)
    r = rpe(est, ref, 10.0)                       # 21 pairs 10 m long (0.2 m off), one 9 m (0.18 m)
    assert r["pairs"] == 22
    assert r["rpe_t"] == pytest.approx(math.sqrt((21 * 0.2 ** 2 + 0.18 ** 2) / 22))


def test_rpe_of_a_heading_drift():
    # the estimate turns 0.5 deg per metre on the spot of the reference: over a pair (i, i + 10)
    # its rotation errs by 5 deg and its 10 m step by 2 * 10 * sin(i * 0.5 deg / 2)
    ref, est = _poses(LINE), _poses(LINE, 0.5 * np.arange(31))
    r = rpe(est, ref, 10.0, all_pairs=False)
    assert r["rpe_r"] == pytest.approx(5.0)
    e10, e20 = 20 * math.sin(math.radians(2.5)), 20 * math.sin(math.radians(5.0))
    assert r["rpe_t"] == pytest.approx(math.sqrt((e10 ** 2 + e20 ** 2) / 2))


def test_rpe_pairs_stay_within_a_session():
    ref = _poses(np.concatenate([LINE, LINE + [0.0, 50.0, 0.0]]))
    est = ref.copy()
    est[31:, :3, 3] *= 1.02                     # the second session drifts in scale (its y too)
    r = rpe(est, ref, 10.0, all_pairs=False, sessions=np.repeat([0, 1], 31))
    assert r["pairs"] == 4
    assert r["rpe_t"] == pytest.approx(math.sqrt((0 + 0 + 0.2 ** 2 + 0.2 ** 2) / 4))


def test_the_odometry_sigma_fit_of_a_steady_drift():
    from evaluation.drift import fit_odometry_sigmas

    # each 1 m step 1 cm too long: over n steps the error is n cm, its square n^2 cm^2; the fit
    # of n sigma^2 over n = 1, 2 gives sigma^2 = (1 * 1 + 2 * 4) / (1 + 4) cm^2
    ref, est = _poses(LINE[:10]), _poses(1.01 * LINE[:10])
    s = fit_odometry_sigmas(est, ref, lags=2)
    assert s == pytest.approx([0, 0, 0, 0.01 * math.sqrt(9 / 5), 0, 0], abs=1e-12)
