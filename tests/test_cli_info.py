"""`superlidar info`: the report on good bags, one error line and exit 2 on bad ones."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

from superlidar.cli import main
from superlidar.io import ImuSample, write_scans
from superlidar.scan import Scan


def sweeps(counts, stamp0=100.0, bad_per_sweep=0):
    """Sweeps of given sizes at 10 Hz; ``bad_per_sweep`` extra points at the origin each."""
    out = []
    for k, n in enumerate(counts):
        rng = np.random.default_rng(k)
        xyz = rng.uniform(1, 10, (n + bad_per_sweep, 3))
        xyz[n:] = 0.0
        st = stamp0 + 0.1 * k
        out.append(Scan(xyz, np.full(n + bad_per_sweep, 50.0),
                        st + np.linspace(0, 0.099, n + bad_per_sweep), st))
    return out


@pytest.fixture(scope="module")
def bags(tmp_path_factory):
    d = tmp_path_factory.mktemp("bags")
    imu = [ImuSample(100.0 + 0.01 * i, [0, 0, 0], [0, 0, 9.81]) for i in range(31)]  # 100.0..100.3
    good = write_scans(d / "good", sweeps([100, 300, 200, 250]), imu=imu)  # stamps 100.0..100.3
    ros1 = write_scans(d / "good.bag", sweeps([5, 7, 9]), ros=1, msg="pointcloud2")
    data = ros1.read_bytes()
    (d / "half.bag").write_bytes(data[: len(data) // 2])
    garbage = d / "garbage"
    garbage.mkdir()
    for i in range(3):
        (garbage / f"f{i}").write_bytes(np.random.default_rng(i).bytes(2000))
    imu_only = write_scans(d / "imu_only", [], imu=imu)
    return {"good": good, "ros1": ros1, "half": d / "half.bag", "garbage": garbage,
            "imu_only": imu_only, "dir": d}


def test_info_report_and_json(bags, capsys):
    out_json = bags["dir"] / "info.json"
    assert main(["info", str(bags["good"]), "--json", str(out_json)]) == 0
    text = capsys.readouterr().out
    assert "/livox/lidar" in text and "livox_ros_driver2/msg/CustomMsg" in text
    assert "points per sweep: min 100, median 225, max 300" in text
    info = json.loads(out_json.read_text())
    assert {t["topic"]: t["count"] for t in info["topics"]} == {"/livox/imu": 31,
                                                              "/livox/lidar": 4}
    assert info["duration_s"] == pytest.approx(0.3, abs=1e-9)
    pc = info["point_clouds"]["/livox/lidar"]
    assert pc["points_per_sweep"] == {"min": 100, "median": 225.0, "max": 300}
    assert pc["sweeps"] == 4 and pc["points_total"] == 850 and pc["dropped"] == 0
    assert pc["rate_hz"] == pytest.approx(10.0, rel=1e-6)


def test_info_counts_dropped_points_ros1_pointcloud2(bags, capsys, tmp_path):
    bag = write_scans(tmp_path / "z.bag", sweeps([10, 20], bad_per_sweep=3), ros=1,
                      msg="pointcloud2")
    assert main(["info", str(bag), "--topic", "livox/lidar"]) == 0
    text = capsys.readouterr().out
    assert "2 sweeps, 30 points, 6 dropped" in text
    assert "(ROS1)" in text and "sensor_msgs/msg/PointCloud2" in text


@pytest.mark.parametrize("case,words", [("half", "truncated or corrupt"),
                                        ("garbage", "not a ROS2 bag"),
                                        ("imu_only", "no point-cloud topic"),
                                        ("unknown_topic", "no topic '/nope'"),
                                        ("missing", "no such bag")])
def test_info_bad_input_one_line_exit_2(bags, case, words):
    if case == "unknown_topic":
        argv = [str(bags["good"]), "--topic", "/nope"]
    elif case == "missing":
        argv = [str(bags["dir"] / "does_not_exist")]
    else:
        argv = [str(bags[case])]
    json_out = bags["dir"] / f"{case}.json"
    proc = subprocess.run([sys.executable, "-m", "superlidar.cli", "info", *argv,
                           "--json", str(json_out)], capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.splitlines()
    assert len(lines) == 1, proc.stderr
    assert lines[0].startswith("superlidar: error:") and words in lines[0]
    assert not json_out.exists()  # nothing half-written
