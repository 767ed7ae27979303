"""Motion augmentation (paper Eq. 5): identity when off, and each part does what it says."""

import numpy as np
import pytest

from densifier.augment import AugmentConfig, Sweeps, augment_points, flip_roll, rodrigues


def _sweeps(S=8, per=300, seed=0):
    rng = np.random.default_rng(seed)
    sweep = np.repeat(np.arange(S, dtype=np.int32), per)
    rng.shuffle(sweep)  # sweeps interleaved in storage: selection must not rely on order
    xyz = rng.uniform(-10, 10, (S * per, 3)).astype(np.float32)
    t = 50.0 + 0.1 * sweep + rng.uniform(0, 0.1, S * per)
    return Sweeps(xyz, rng.uniform(0, 150, S * per).astype(np.float32), sweep, t,
                  rng.uniform(0, 1, S * per).astype(np.float32))


def _only(**on):
    return AugmentConfig.off().with_(**on)


def test_all_off_is_identity():
    sw = _sweeps()
    xyz, inten, refl = augment_points(sw, AugmentConfig.off(n_sweeps=5), np.random.default_rng(1))
    keep = sw.sweep < 5
    want = np.lexsort((np.arange(len(keep)), sw.sweep))  # sweep 0's points first, in storage order
    want = want[keep[want]]
    assert np.array_equal(xyz, sw.xyz[want]) and xyz.dtype == np.float32
    assert np.array_equal(inten, sw.intensity[want]) and np.array_equal(refl, sw.reflectance[want])
    imgs = {"a": np.arange(12.0).reshape(3, 4)}
    assert flip_roll(imgs, "pano", np.random.default_rng(0), enabled=False) is imgs


def test_sampling_draws_n_distinct_sweeps():
    sw = _sweeps()
    seen = set()
    for s in range(6):
        xyz, _, _ = augment_points(sw, _only(sample=True), np.random.default_rng(s))
        assert len(xyz) == 5 * 300
        rows = {tuple(r) for r in sw.xyz[np.isin(sw.sweep, np.arange(8))]}
        assert all(tuple(r) in rows for r in xyz[:20])
        ids = np.unique(sw.sweep[np.flatnonzero(np.isin(sw.xyz[:, 0], xyz[:, 0]))])
        assert len(ids) == 5
        seen.add(tuple(ids))
    assert len(seen) > 1


def test_gaussian_noise_has_the_asked_sigma():
    sw = _sweeps(per=4000)
    xyz, _, _ = augment_points(sw, _only(noise=True, noise_sigma=0.05), np.random.default_rng(0))
    ref, _, _ = augment_points(sw, AugmentConfig.off(), np.random.default_rng(0))
    d = (xyz - ref).astype(np.float64)
    assert abs(d.std() - 0.05) < 0.002 and abs(d.mean()) < 0.002


def test_jitter_moves_each_sweep_rigidly_and_keeps_the_newest():
    sw = _sweeps()
    cfg = _only(motion=True, patterns=("jitter",), jitter_rad=0.05, jitter_m=0.1)
    xyz, _, _ = augment_points(sw, cfg, np.random.default_rng(3))
    ref, _, _ = augment_points(sw, AugmentConfig.off(), np.random.default_rng(3))
    per = 300
    for k in range(5):
        a, b = xyz[k * per:(k + 1) * per].astype(np.float64), ref[k * per:(k + 1) * per].astype(np.float64)
        da = np.linalg.norm(a[:, None] - a[None], axis=-1)
        db = np.linalg.norm(b[:, None] - b[None], axis=-1)
        assert np.abs(da - db).max() < 1e-4  # rigid
        moved = np.abs(a - b).max()
        assert (moved < 1e-5) if k == 4 else (moved > 1e-3)


def test_forward_drift_grows_with_age_and_is_zero_at_the_newest_sweep():
    """"forward": a velocity error v makes every point move by tau * v, tau its time relative to
    the newest sweep's start (sweeps laid back to back, 0.1 s apart)."""
    sw = _sweeps()
    cfg = _only(motion=True, patterns=("forward",), vel_sigma=0.5)
    xyz, _, _ = augment_points(sw, cfg, np.random.default_rng(5))
    ref, _, _ = augment_points(sw, AugmentConfig.off(), np.random.default_rng(5))
    d = (xyz - ref).astype(np.float64)
    idx = np.concatenate([sw.indices(s) for s in range(5)])
    rank = np.repeat(np.arange(5), 300)
    t0 = np.array([sw.time[sw.indices(s)].min() for s in range(5)])
    tau = (rank - 4) * 0.1 + (sw.time[idx] - t0[rank])
    v, *_ = np.linalg.lstsq(tau[:, None], d, rcond=None)
    assert np.abs(tau[:, None] * v - d).max() < 1e-5
    assert np.linalg.norm(v) > 0.01


def test_nonlinear_perturbation_leaves_the_reference_time_alone():
    sw = _sweeps()
    cfg = _only(nonlinear=True, jump_prob=1.0, sharp_turn_prob=1.0)
    xyz, _, _ = augment_points(sw, cfg, np.random.default_rng(2))
    ref, _, _ = augment_points(sw, AugmentConfig.off(), np.random.default_rng(2))
    moved = np.linalg.norm(xyz - ref, axis=1)
    assert moved[:300].mean() > moved[4 * 300:].mean()  # oldest sweep moved more than the newest
    assert moved.max() > 1e-3


def test_rodrigues_matches_hand_rotation():
    R = rodrigues(np.array([[0.0, 0.0, np.pi / 2]]))[0]
    assert np.allclose(R @ [1.0, 0.0, 0.0], [0.0, 1.0, 0.0], atol=1e-12)
    assert np.allclose(rodrigues(np.zeros((1, 3)))[0], np.eye(3))


@pytest.mark.parametrize("mode", ["pano", "view"])
def test_flip_roll_moves_input_and_target_together(mode):
    a = np.arange(24.0).reshape(4, 6)
    imgs = {"intensity": a, "dense_intensity": a.copy(), "reflectance": a.copy() * 2}
    for s in range(4):
        out = flip_roll(imgs, mode, np.random.default_rng(s))
        assert np.array_equal(out["intensity"], out["dense_intensity"])
        assert np.array_equal(out["reflectance"], 2 * out["intensity"])


def test_scaled_multiplies_the_pose_errors_only():
    """``scaled(k)`` (``--augment-scale``): the same draws give a "forward" drift k times as
    large (it is linear in the velocity error); the point noise and the probabilities stay."""
    sw = _sweeps()
    base = _only(motion=True, patterns=("forward",), vel_sigma=0.5)
    ref, _, _ = augment_points(sw, AugmentConfig.off(), np.random.default_rng(5))
    d1 = augment_points(sw, base, np.random.default_rng(5))[0] - ref
    d3 = augment_points(sw, base.scaled(3.0), np.random.default_rng(5))[0] - ref
    assert np.abs(d1).max() > 1e-3
    np.testing.assert_allclose(d3, 3.0 * d1, atol=2e-5)
    s = AugmentConfig().scaled(2.0)
    assert s.vel_sigma == pytest.approx(0.2) and s.sharp_turn_rate == pytest.approx(0.3)
    assert s.noise_sigma == AugmentConfig().noise_sigma and s.jump_prob == AugmentConfig().jump_prob
