"""The scan-pattern model against the official MID-360 excerpt, the datasheet and the real files."""

import numpy as np
import pytest

from superlidar.errors import InputError
from superlidar.sim.pattern import ScanPattern


def test_mid360_reproduces_the_official_excerpt(real_data):
    rows = np.loadtxt(real_data / "livox_mid360_pattern_excerpt" / "mid360_first100rows.csv",
                      delimiter=",", skiprows=1)
    az, el, t = ScanPattern.mid360(seed=0).rays(0.0, 100 / 200_000)
    assert len(az) == 100
    d_az = (np.degrees(az) - rows[:, 1] + 180.0) % 360.0 - 180.0
    d_el = np.degrees(el) - (90.0 - rows[:, 2])
    assert np.abs(d_az).max() < 0.3 and np.abs(d_el).max() < 0.3
    # the four lasers fire in turn, 5 us apart (200k points/s)
    np.testing.assert_allclose(np.diff(t), 5e-6, rtol=1e-9)


@pytest.mark.parametrize("t0", [0.0, 0.1, 123.45, 3599.9])
def test_points_per_sweep_and_field_of_view(t0):
    p = ScanPattern.mid360(seed=3)
    az, el, t = p.rays(t0, t0 + 0.1)
    assert len(az) == 20_000                     # datasheet: 200,000 points/s, 10 Hz
    assert t.min() >= t0 - 1e-9 and t.max() < t0 + 0.1
    e = np.degrees(el)
    assert e.min() >= -7.0 - 1e-3 and e.max() <= 52.0 + 1e-3
    # every 10-deg azimuth sector and every 5-deg elevation band is visited within one sweep
    assert np.all(np.histogram(np.degrees(az), bins=36, range=(-180, 180))[0] > 0)
    assert np.all(np.histogram(e, bins=11, range=(-6.5, 51.5))[0] > 0)


def test_field_of_view_is_reached_within_a_second():
    az, el, _ = ScanPattern.mid360().rays(0.0, 1.0)
    e = np.degrees(el)
    assert e.min() < -6.5 and e.max() > 51.5


def test_pattern_never_repeats():
    p = ScanPattern.mid360()
    a0, e0, _ = p.rays(0.0, 0.1)
    for k in (1, 10, 100, 499):
        a1, e1, _ = p.rays(0.1 * k, 0.1 * (k + 1))
        n = min(len(a0), len(a1))
        assert np.median(np.abs(np.angle(np.exp(1j * (a1[:n] - a0[:n]))))) > 1e-3
    # consecutive windows are contiguous: [0, 0.05) + [0.05, 0.1) == [0, 0.1)
    a, _, t = p.rays(0.0, 0.1)
    b1, _, t1 = p.rays(0.0, 0.05)
    b2, _, t2 = p.rays(0.05, 0.1)
    np.testing.assert_array_equal(np.concatenate([t1, t2]), t)
    np.testing.assert_allclose(np.concatenate([b1, b2]), a)


def test_mid40_file_loads_as_that_sensor(real_data):
    p = ScanPattern.from_file(real_data / "livox_scan_patterns_mid40_mid70" / "mid40.npy")
    raw = np.load(real_data / "livox_scan_patterns_mid40_mid70" / "mid40.npy")
    az, el, t = p.rays(0.0, 0.1)
    assert len(az) == 10_000                      # 100,000 points/s (Mid-40 spec)
    np.testing.assert_allclose(az, raw[:10_000, 0], atol=1e-6)
    np.testing.assert_allclose(el, raw[:10_000, 1], atol=1e-6)
    # PROVENANCE: both columns within +-19.17 deg (38.4 deg circular field of view)
    full_az, full_el, _ = p.rays(0.0, 4.0)
    assert np.degrees(np.abs(full_az)).max() < 19.2 and np.degrees(np.abs(full_el)).max() < 19.2
    # the table (400,000 rows = 4 s) repeats after its end
    az2, el2, _ = p.rays(4.0, 4.1)
    np.testing.assert_allclose(az2, az)


def test_mid70_file(real_data):
    p = ScanPattern.from_file(real_data / "livox_scan_patterns_mid40_mid70" / "mid70.npy")
    lo, hi = p.fov_deg
    assert -35.3 < lo < -35.0 and 35.0 < hi < 35.3


def test_livox_scan_mode_csv(real_data, tmp_path):
    path = real_data / "livox_mid360_pattern_excerpt" / "mid360_first100rows.csv"
    p = ScanPattern.from_file(path)
    assert p.points_per_second == 200_000         # index column -> the MID-360 rate
    az, el, _ = p.rays(0.0, 100 / 200_000)
    assert len(az) == 100
    assert np.degrees(az[0]) == pytest.approx(268.99 - 360.0, abs=1e-9)
    assert np.degrees(el[0]) == pytest.approx(90.0 - 37.838, abs=1e-9)
    # a CSV with a real time column in seconds sets its own rate
    f = tmp_path / "p.csv"
    f.write_text("Time/s,Azimuth/deg,Zenith/deg\n0.0,0,90\n0.001,1,89\n0.002,2,88\n")
    assert ScanPattern.from_file(f).points_per_second == pytest.approx(1000.0)


def test_bad_pattern_files(tmp_path):
    with pytest.raises(InputError):
        ScanPattern.from_file(tmp_path / "missing.npy")
    bad = tmp_path / "bad.csv"
    bad.write_text("a,b\n1,2\n")
    with pytest.raises(InputError):
        ScanPattern.from_file(bad)
    np.save(tmp_path / "bad.npy", np.zeros(5))
    with pytest.raises(InputError):
        ScanPattern.from_file(tmp_path / "bad.npy")
