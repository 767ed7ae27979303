"""`superlidar project` end to end on real bags, and its bad-input behaviour."""

import subprocess
import sys

import numpy as np
import pytest

from superlidar.cli import main
from superlidar.io import write_scans
from superlidar.scan import Scan


def wall_sweeps(n=6):
    """A wall at x = 8 m seen by a static sensor, 2,000 points a sweep."""
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        pts = np.c_[np.full(2000, 8.0), rng.uniform(-6, 6, 2000), rng.uniform(-0.9, 8, 2000)]
        t0 = 100.0 + 0.1 * i
        out.append(Scan(pts, np.full(2000, 51.0), t0 + np.linspace(0, 0.099, 2000), t0))
    return out


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    path = tmp_path_factory.mktemp("bags") / "wall"
    write_scans(path, wall_sweeps(), msg="custom", ros=2, storage="mcap")
    return path


@pytest.mark.parametrize("mode,keys", [("pano", {"intensity", "depth", "stamp"}),
                                       ("views", {f"{v}_{k}" for v in ("front", "left", "back", "right")
                                                  for k in ("intensity", "depth")} | {"stamp"})])
def test_project_writes_one_npz_per_output_frame(bag, tmp_path, mode, keys):
    out = tmp_path / "out"
    assert main(["project", str(bag), "--set", "frames=5", "--set", "fusion.fuse=static",
                 "--mode", mode, "--out", str(out)]) == 0
    frames = sorted(out.glob("*.npz"))
    assert [f.stem for f in frames] == ["frame_000004", "frame_000005"]   # 6 sweeps, windows of 5
    data = np.load(frames[0])
    assert set(data.files) == keys
    depth = data["depth"] if mode == "pano" else data["front_depth"]
    inten = data["intensity"] if mode == "pano" else data["front_intensity"]
    valid = depth > 0
    assert valid.sum() > 1000
    # every return is on the wall x = 8: range >= 8, intensity 51/255
    assert depth[valid].min() >= 8.0 - 1e-4
    np.testing.assert_allclose(inten[valid], 51.0 / 255.0, atol=1e-6)
    assert len(list(out.glob("*.png"))) == 2 * (2 if mode == "pano" else 8)
    from superlidar.config import load
    from superlidar.fusion import FusionConfig, ProjectConfig

    assert load(out / "config.yaml", ProjectConfig) == ProjectConfig(fusion=FusionConfig(fuse="static"))


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "superlidar.cli", *args], capture_output=True, text=True)


def test_bad_inputs_give_one_line_and_exit_2(bag, tmp_path):
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "metadata.yaml").write_bytes(np.random.default_rng(0).bytes(300))
    (garbage / "x.mcap").write_bytes(np.random.default_rng(1).bytes(3000))
    cases = [[str(tmp_path / "missing.bag")], [str(garbage)], [str(bag), "--topic", "/nope"],
             [str(bag), "--set", "frames=50"], [str(bag), "--set", "fusion.fuse=imu"],
             [str(bag), "--set", "fusion.fuse=imu", "--set", "frames=1"],
             [str(bag), "--set", "fusion.steady=2"], [str(bag), "--set", "fusion.vertical=-1"]]
    for extra in cases:
        out = tmp_path / "never"
        r = run_cli("project", *extra, "--out", str(out))
        assert r.returncode == 2, (extra, r.stderr)
        lines = r.stderr.strip().splitlines()
        assert len(lines) == 1 and lines[0].startswith("superlidar: error:"), r.stderr
        assert not out.exists()
        assert not list(tmp_path.glob(".never*"))    # no temporary left behind


def test_unknown_command_exits_2():
    r = run_cli("frobnicate")
    assert r.returncode == 2 and "unknown command" in r.stderr
    assert run_cli("--help").returncode == 0


def rocking_room(n_sweeps=6, n=6000):
    """A sensor standing in a 16 x 12 x 5 m room and rocking 2 deg in pitch at 3 Hz (a robot on
    a rough floor), 6,000 points a sweep, with its ideal gyro at 200 Hz; and its pitch(t)."""
    from scipy.spatial.transform import Rotation

    from superlidar.io import ImuSample

    def pitch(t):
        return np.radians(2.0) * np.sin(2 * np.pi * 3.0 * np.asarray(t))

    rng = np.random.default_rng(3)
    scans = []
    for i in range(n_sweeps):
        t0 = 100.0 + 0.1 * i
        t = t0 + np.sort(rng.uniform(0, 0.1, n))
        d = rng.normal(size=(n, 3))
        d /= np.linalg.norm(d, axis=1, keepdims=True)
        # the ray from the origin to the box walls x = +-8, y = +-6, z = -1 / 4
        lim = np.where(d > 0, [8.0, 6.0, 4.0], [-8.0, -6.0, -1.0]) / np.where(d == 0, 1e-9, d)
        world = d * lim.min(axis=1, keepdims=True)
        R = Rotation.from_euler("y", pitch(t)[:, None])
        scans.append(Scan(R.inv().apply(world), np.full(n, 60.0), t, t0))
    ts = np.arange(99.95, 100.0 + 0.1 * n_sweeps + 0.05, 0.005)
    w = np.c_[np.zeros_like(ts), np.radians(2.0) * 2 * np.pi * 3.0 * np.cos(2 * np.pi * 3.0 * ts),
              np.zeros_like(ts)]
    imu = [ImuSample(float(t), wi, np.array([0.0, 0.0, 9.81])) for t, wi in zip(ts, w)]
    return scans, imu, pitch


def test_imu_fusion_holds_a_rocking_sensors_walls_where_whole_sweeps_blur_them(tmp_path):
    from scipy.spatial.transform import Rotation

    from superlidar.accumulate import fused_stamp
    from superlidar.io import read_imu, read_scans
    from superlidar.odometry import GyroAttitude
    from superlidar.fusion import fused_frames

    scans, imu, pitch = rocking_room()
    path = write_scans(tmp_path / "rocking", scans, imu=imu)
    gyro = GyroAttitude(read_imu(path))
    spread = {}
    for name, fuse, steady in (("odometry", "odometry", 0), ("imu, KISS-ICP's positions", "imu", 0),
                               ("imu", "imu", 12)):
        *_, (i, newest, fused, T) = fused_frames(read_scans(path), 5, fuse, steady=steady,
                                                 gyro=gyro if fuse == "imu" else None)
        # back to the room's frame by the true attitude at the fused instant (the sensor stands)
        room = Rotation.from_euler("y", [pitch(fused_stamp(newest))]).apply(fused.xyz)
        front = room[(room[:, 0] > 7.0) & (np.abs(room[:, 1]) < 5.0) & (room[:, 2] > -0.5) & (room[:, 2] < 3.5)]
        spread[name] = np.abs(front[:, 0] - 8.0)
    # measured: the wall x = 8 m 5.6 cm off on average by whole sweeps (24 cm at the 99th
    # percentile), 2.1 cm by the gyro with KISS-ICP's positions (6.5 cm), what is left being
    # KISS-ICP's translation error in this small rocking room, and 1.3 cm (2.9 cm) with those
    # positions refit to one velocity (the default, superlidar.odometry.steady_positions)
    odo, raw, imu_ = spread["odometry"], spread["imu, KISS-ICP's positions"], spread["imu"]
    assert raw.mean() < 0.5 * odo.mean() and raw.mean() < 0.03
    assert np.percentile(raw, 99) < 0.5 * np.percentile(odo, 99)
    assert imu_.mean() < 0.8 * raw.mean() and np.percentile(imu_, 99) < 0.6 * np.percentile(raw, 99)
    out = tmp_path / "frames"
    assert main(["project", str(path), "--set", "fusion.fuse=imu", "--out", str(out),
                 "--no-previews"]) == 0
    assert [f.stem for f in sorted(out.glob("*.npz"))] == ["frame_000004", "frame_000005"]
    # the default (auto) takes the bag's IMU: the same frames
    auto = tmp_path / "auto"
    assert main(["project", str(path), "--out", str(auto), "--no-previews"]) == 0
    for f in sorted(out.glob("*.npz")):
        np.testing.assert_array_equal(np.load(f)["depth"], np.load(auto / f.name)["depth"])
