"""The intensity model (paper Eq. 6-8), its calibration fit and the `calibrate` command."""

import json
import math

import numpy as np
import pytest

from superlidar.intensity import (IntensityModel, compensate, eta, estimate_normals, fit_intensity_model,
                                  incidence_cos, raw_intensity, wall_samples)
from superlidar.sim.calibration import calibration_stations, simulate_calibration_session


def test_eta_by_hand():
    # Eq. 7 with r_d = 0.09 mm, d = 0.1 m, D = 25 mm, S_d = 30 mm
    for R in (0.5, 1.0, 3.0, 10.0, 40.0):
        expect = 1 - math.exp(-2 * (0.09e-3) ** 2 * (R + 0.1) ** 2 / ((25e-3) ** 2 * (30e-3) ** 2))
        assert eta(R) == pytest.approx(expect, rel=1e-12)
    assert eta(1.0) < 0.05 and eta(40.0) > 0.999         # small near, ~1 far


def test_raw_intensity_by_hand():
    R, a, rho = 7.0, 40.0, 0.35
    e = 1 - math.exp(-0.0288 * (R + 0.1) ** 2)
    expect = round(15000 * e * rho * math.cos(math.radians(a)) / R ** 2)
    assert raw_intensity(R, math.cos(math.radians(a)), rho) == expect
    assert raw_intensity(1.5, 1.0, 0.9) == 150          # diffuse saturates at 150
    assert 151 <= raw_intensity(10.0, 1.0, 3.0) <= 255  # retro-reflective range


def test_compensate_inverts_eq6():
    rng = np.random.default_rng(0)
    R = rng.uniform(2, 30, 500)
    ca = rng.uniform(0.3, 1.0, 500)
    rho = rng.uniform(0.1, 0.6, 500)
    raw = raw_intensity(R, ca, rho)
    ok = (raw > 20) & (raw < 150)
    est = compensate(raw[ok], R[ok], ca[ok])
    # one count of quantisation out of > 20
    np.testing.assert_allclose(est, rho[ok], rtol=0.03)


def test_fit_recovers_the_simulator_constants():
    """A wall session simulated with *other* constants than the defaults: the fit finds them."""
    true = IntensityModel(C=11000.0, r_d=0.12e-3, d=0.05)
    stations = calibration_stations(distances=(1, 1.5, 2, 3, 4, 6, 8, 12, 16, 25, 40), angles_deg=(0, 30, 60, 75))
    scans = simulate_calibration_session(rho=0.2, stations=stations, sweeps_per_station=1, seed=3, params=true)
    R, ca, raw = wall_samples(scans)
    assert R.min() < 1.5 and R.max() > 30
    fit = fit_intensity_model(R, ca, raw, rho=0.2)       # starts from the defaults
    assert fit.model.C == pytest.approx(true.C, rel=0.02)
    assert fit.model.r_d == pytest.approx(true.r_d, rel=0.03)
    assert fit.model.d == pytest.approx(true.d, abs=0.03)
    assert fit.rms < 3.0


def test_estimate_normals_of_known_planes():
    from superlidar.projection import PanoramicProjection
    proj = PanoramicProjection(width=360, height=90, fov_up_deg=50.0, fov_down_deg=-40.0)
    b = proj.pixel_bearings()
    # the ground plane z = -1 seen from the origin; and a wall x = 5 (pixels looking forward)
    t_ground = np.where(b[..., 2] < -0.02, -1.0 / np.minimum(b[..., 2], -1e-9), 0.0)
    t_wall = np.where(b[..., 0] > 0.05, 5.0 / np.maximum(b[..., 0], 1e-9), np.inf)
    t = np.where(t_ground > 0, np.minimum(t_ground, t_wall), np.where(np.isfinite(t_wall), t_wall, 0))
    pts = b * t[..., None]
    n = estimate_normals(pts, window=2, max_depth_jump=0.05)
    ground = (t_ground > 0) & (t_ground < t_wall - 0.5) & (t_ground < 8)
    wall = np.isfinite(t_wall) & ((t_ground == 0) | (t_wall < t_ground - 0.5)) & (b[..., 2] > 0.05)
    assert ground.sum() > 100 and wall.sum() > 100
    # interior pixels (away from the crease) must be exact up to float error
    sel_g = ground & (np.linalg.norm(n, axis=-1) > 0)
    assert np.median(np.abs(n[sel_g] @ np.array([0, 0, 1.0]))) > 0.999
    sel_w = wall & (np.linalg.norm(n, axis=-1) > 0)
    assert np.median(np.abs(n[sel_w] @ np.array([1.0, 0, 0]))) > 0.999
    # normals face the sensor, and incidence follows: |d . n|
    assert np.all(np.einsum("...c,...c->...", n[sel_g], pts[sel_g]) < 0)
    ca = incidence_cos(pts, n)
    good = sel_w & (np.abs(n[..., 0]) > 0.9999)
    assert good.sum() > 0.8 * sel_w.sum()
    np.testing.assert_allclose(ca[good], np.abs(b[good][:, 0]), atol=1e-3)


def test_calibrate_command(tmp_path, capsys):
    from superlidar.cli import main
    out = tmp_path / "params.json"
    assert main(["calibrate", "sim", "--out", str(out), "--rho", "0.2", "--sweeps-per-station", "1"]) == 0
    d = json.loads(out.read_text())
    assert d["model"]["C"] == pytest.approx(15000.0, rel=0.02)
    assert d["model"]["r_d"] == pytest.approx(0.09e-3, rel=0.03)
    assert (tmp_path / "params.png").stat().st_size > 10_000
    assert IntensityModel.load(out).C == pytest.approx(d["model"]["C"])


def test_calibrate_bad_input(tmp_path, capsys):
    from superlidar.cli import main
    assert main(["calibrate", str(tmp_path / "nope.bag"), "--out", str(tmp_path / "p.json")]) == 2
    assert main(["calibrate", "sim", "--out", str(tmp_path / "p.json"), "--rho", "2"]) == 2
    err = capsys.readouterr().err
    assert err.count("superlidar: error:") == 2
    assert not (tmp_path / "p.json").exists()


def test_calibrate_from_a_real_bag(tmp_path):
    """A simulated wall session written as a ROS2 bag and read back by `superlidar calibrate`."""
    from superlidar.cli import main
    from superlidar.io import write_scans
    scans = simulate_calibration_session(
        stations=calibration_stations(distances=(1, 2, 4, 8, 16, 32), angles_deg=(0, 45, 75)),
        sweeps_per_station=1, seed=5)
    write_scans(tmp_path / "wall_bag", scans)
    out = tmp_path / "p.json"
    assert main(["calibrate", str(tmp_path / "wall_bag"), "--out", str(out)]) == 0
    m = json.loads(out.read_text())["model"]
    assert m["C"] == pytest.approx(15000.0, rel=0.02)
    assert m["r_d"] == pytest.approx(0.09e-3, rel=0.03)
    assert m["d"] == pytest.approx(0.10, abs=0.03)
