"""Bags: round trips through real ROS1/ROS2 files, hand-built PointCloud2 layouts, bad input."""

from __future__ import annotations

import os

import numpy as np
import pytest
from rosbags.highlevel import AnyReader
from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

from superlidar.errors import InputError
from superlidar.io import ImuSample, read_imu, read_scans, write_scans
from superlidar.io.bags import _custom_bytes, _custom_fields_from_bytes
from superlidar.io.msgs import typestore
from superlidar.scan import Scan

STAMP0 = 1000  # whole seconds: float64 keeps ns exactly here


def hand_scans():
    """Two sweeps with hand-picked values (times as integer ns offsets from the stamp)."""
    xyz = np.array([[1.0, 2.0, 3.0], [-4.5, 0.25, 1.0], [10.0, -10.0, 0.5], [0.1, 0.0, -0.2]],
                   np.float32)
    intensity = np.array([12.4, 12.6, 300.0, -5.0], np.float32)
    offsets = np.array([0, 1, 49_999_999, 99_999_999], np.int64)  # ns
    scans = []
    for k in range(2):
        stamp_ns = STAMP0 * 10**9 + k * 100_000_000
        scans.append(Scan(xyz + k, intensity, (stamp_ns + offsets) * 1e-9, stamp_ns * 1e-9,
                          extra={"line": np.array([0, 1, 2, 3])}))
    return scans, offsets


CONFIGS = [  # (name, kwargs)
    ("ros1.bag", dict(ros=1, msg="custom")),
    ("sqlite", dict(ros=2, storage="sqlite3", msg="custom")),
    ("mcap", dict(ros=2, storage="mcap", msg="custom")),
    ("pc2_mcap", dict(ros=2, storage="mcap", msg="pointcloud2")),
    ("pc2_sqlite", dict(ros=2, storage="sqlite3", msg="pointcloud2")),
    ("pc2.bag", dict(ros=1, msg="pointcloud2")),
]


@pytest.mark.parametrize("name,kw", CONFIGS, ids=[c[0] for c in CONFIGS])
def test_round_trip(tmp_path, name, kw):
    scans, offsets = hand_scans()
    out = write_scans(tmp_path / name, scans, **kw)
    assert out.exists()
    back = list(read_scans(out))
    assert len(back) == 2
    quantised = np.array([12, 13, 255, 0], np.float32)  # round + clip to 0..255
    for k, s in enumerate(back):
        stamp_ns = STAMP0 * 10**9 + k * 100_000_000
        np.testing.assert_array_equal(s.xyz, scans[k].xyz)
        if kw["msg"] == "custom":
            np.testing.assert_array_equal(s.intensity, quantised)
        else:
            np.testing.assert_array_equal(s.intensity, scans[k].intensity)
        assert round((s.stamp - STAMP0) * 1e9) == stamp_ns - STAMP0 * 10**9
        ns = np.rint((s.time - STAMP0) * 1e9).astype(np.int64)
        np.testing.assert_array_equal(ns, stamp_ns - STAMP0 * 10**9 + offsets)
        np.testing.assert_array_equal(s.extra["line"], [0, 1, 2, 3])
        assert s.dropped == 0
    # nothing else left beside the bag (no temporary names)
    assert sorted(p.name for p in tmp_path.iterdir()) == [name]


def test_realistic_epoch_keeps_sub_microsecond_times(tmp_path):
    stamp = 1_700_000_000.25
    offs = np.array([0.0, 0.0123456, 0.0999999])
    scan = Scan(np.eye(3, dtype=np.float32) + 1, [1, 2, 3], stamp + offs, stamp)
    back = next(read_scans(write_scans(tmp_path / "e", [scan])))
    assert back.stamp == stamp
    np.testing.assert_allclose(back.time - stamp, offs, atol=5e-7)


@pytest.mark.parametrize("ros", [1, 2])
def test_custom_bytes_match_rosbags_serializer(ros):
    """The numpy encoder/decoder against rosbags' own (de)serializer of the same message."""
    store = typestore(ros)
    pkg = "livox_ros_driver" if ros == 1 else "livox_ros_driver2"
    T = store.types
    CM, CP = T[f"{pkg}/msg/CustomMsg"], T[f"{pkg}/msg/CustomPoint"]
    stamp_ns = 1234 * 10**9 + 5678
    pts = [CP(offset_time=7, x=1.5, y=-2.0, z=3.25, reflectivity=200, tag=0, line=3),
           CP(offset_time=90, x=0.5, y=0.0, z=-1.0, reflectivity=0, tag=0, line=1)]
    hdr = dict(stamp=T["builtin_interfaces/msg/Time"](sec=1234, nanosec=5678), frame_id="abc")
    if ros == 1:
        hdr["seq"] = 4
    msg = CM(header=T["std_msgs/msg/Header"](**hdr), timebase=stamp_ns, point_num=2, lidar_id=0,
             rsvd=np.zeros(3, np.uint8), points=pts)
    ser = store.serialize_ros1 if ros == 1 else store.serialize_cdr
    theirs = bytes(ser(msg, CM.__msgtype__))
    scan = Scan([[1.5, -2.0, 3.25], [0.5, 0.0, -1.0]], [200, 0],
                [stamp_ns * 1e-9 + 7e-9, stamp_ns * 1e-9 + 90e-9], stamp_ns * 1e-9,
                extra={"line": [3, 1]})
    ours = _custom_bytes(scan, 4, "abc", ros, stamp_ns)
    assert ours == theirs
    st, frame, timebase, arr = _custom_fields_from_bytes(theirs, ros == 2)
    assert (st, frame, timebase) == (stamp_ns, "abc", stamp_ns)
    assert arr["offset_time"].tolist() == [7, 90]
    assert arr["reflectivity"].tolist() == [200, 0] and arr["line"].tolist() == [3, 1]
    np.testing.assert_array_equal(arr["z"], [3.25, -1.0])


def _write_pc2_bag(path, fields, point_step, rows, *, width, height=1, row_step=None,
                   bigendian=False, stamp=(50, 500_000_000), topic="/points", extra_topic=None):
    """A bag with one hand-built PointCloud2 (bytes assembled per point with numpy)."""
    store = typestore(2)
    T = store.types
    PF = T["sensor_msgs/msg/PointField"]
    codes = {"f4": 7, "f8": 8, "u4": 6, "u2": 4, "u1": 2}
    order = ">" if bigendian else "<"
    dt = np.dtype({"names": [f[0] for f in fields], "formats": [order + f[2] for f in fields],
                   "offsets": [f[1] for f in fields], "itemsize": point_step})
    arr = np.zeros(len(rows), dt)
    for i, row in enumerate(rows):
        arr[i] = tuple(row)
    raw = arr.tobytes()
    if row_step is not None:  # pad every row
        per = width * point_step
        raw = b"".join(raw[r * per:(r + 1) * per] + b"\xee" * (row_step - per)
                       for r in range(height))
    msg = T["sensor_msgs/msg/PointCloud2"](
        header=T["std_msgs/msg/Header"](stamp=T["builtin_interfaces/msg/Time"](
            sec=stamp[0], nanosec=stamp[1]), frame_id="os"),
        height=height, width=width,
        fields=[PF(name=n, offset=o, datatype=codes[f], count=1) for n, o, f in fields],
        is_bigendian=bigendian, point_step=point_step, row_step=row_step or width * point_step,
        data=np.frombuffer(raw, np.uint8), is_dense=False)
    with Writer2(path, version=9, storage_plugin=StoragePlugin.MCAP) as w:
        c = w.add_connection(topic, "sensor_msgs/msg/PointCloud2", typestore=store)
        w.write(c, 50 * 10**9, store.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))
        if extra_topic:
            c2 = w.add_connection(extra_topic, "sensor_msgs/msg/PointCloud2", typestore=store)
            w.write(c2, 50 * 10**9, store.serialize_cdr(msg, "sensor_msgs/msg/PointCloud2"))
    return path


def test_pointcloud2_nan_and_zero_points_dropped_ouster_layout(tmp_path):
    # Ouster-like: x y z at 0/4/8, 4 pad bytes, intensity f4 @16, t u4 @20, ring u2 @24
    fields = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 16, "f4"),
              ("t", 20, "u4"), ("ring", 24, "u2")]
    nan = float("nan")
    rows = [(1, 2, 3, 10, 0, 5), (nan, 0, 0, 11, 10, 6), (0, 0, 0, 12, 20, 7),
            (4, 5, 6, 13, 30, 8), (7, float("inf"), 1, 14, 40, 9), (-1, -1, -1, 15, 99, 10)]
    bag = _write_pc2_bag(tmp_path / "os", fields, 32, rows, width=6)
    (s,) = list(read_scans(bag))
    assert s.dropped == 3 and len(s) == 3
    np.testing.assert_array_equal(s.xyz, [[1, 2, 3], [4, 5, 6], [-1, -1, -1]])
    np.testing.assert_array_equal(s.intensity, [10, 13, 15])
    np.testing.assert_array_equal(np.rint((s.time - 50) * 1e9), [500_000_000, 500_000_030,
                                                                 500_000_099])
    np.testing.assert_array_equal(s.extra["line"], [5, 8, 10])
    assert s.stamp == 50.5


def test_pointcloud2_velodyne_relative_float_time_big_endian(tmp_path):
    # Velodyne-like: time float32 seconds relative to an end-of-sweep header stamp
    fields = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 12, "f4"),
              ("ring", 16, "u2"), ("time", 18, "f4")]
    rows = [(1, 0, 0, 1, 0, -0.1), (2, 0, 0, 2, 1, -0.05), (3, 0, 0, 3, 2, 0.0)]
    bag = _write_pc2_bag(tmp_path / "vel", fields, 22, rows, width=3, bigendian=True,
                         stamp=(50, 0))
    (s,) = list(read_scans(bag))
    np.testing.assert_array_equal(s.xyz[:, 0], [1, 2, 3])
    np.testing.assert_allclose(s.time, [49.9, 49.95, 50.0], atol=1e-6)
    assert s.stamp == pytest.approx(49.9, abs=1e-6)  # sweep start, not the end stamp


def test_pointcloud2_hesai_absolute_time_organised_padded_rows(tmp_path):
    # 2 x 2 organised cloud, reflectivity u1, absolute float64 timestamp, rows padded to 40 bytes
    fields = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("reflectivity", 12, "u1"),
              ("timestamp", 16, "f8")]
    rows = [(1, 1, 1, 7, 50.25), (2, 2, 2, 8, 50.26), (3, 3, 3, 9, 50.27), (4, 4, 4, 10, 50.28)]
    bag = _write_pc2_bag(tmp_path / "hs", fields, 24, rows, width=2, height=2, row_step=56,
                         stamp=(50, 250_000_000))
    (s,) = list(read_scans(bag))
    np.testing.assert_array_equal(s.xyz[:, 2], [1, 2, 3, 4])
    np.testing.assert_array_equal(s.intensity, [7, 8, 9, 10])
    np.testing.assert_allclose(s.time, [50.25, 50.26, 50.27, 50.28], atol=1e-9)


def test_pointcloud2_without_time_field_uses_header_stamp(tmp_path):
    fields = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 12, "f4")]
    bag = _write_pc2_bag(tmp_path / "nt", fields, 16, [(1, 2, 3, 4), (5, 6, 7, 8)], width=2,
                         stamp=(12, 5))
    (s,) = list(read_scans(bag))
    assert s.stamp == 12 + 5e-9
    np.testing.assert_array_equal(s.time, [12 + 5e-9] * 2)


def test_topic_selection_and_errors(tmp_path):
    fields = [("x", 0, "f4"), ("y", 4, "f4"), ("z", 8, "f4"), ("intensity", 12, "f4")]
    bag = _write_pc2_bag(tmp_path / "two", fields, 16, [(1, 2, 3, 4)], width=1,
                         topic="/a", extra_topic="/b")
    with pytest.raises(InputError, match=r"several point-cloud topics.*/a, /b"):
        read_scans(bag)
    assert len(next(read_scans(bag, topic="/b"))) == 1
    assert len(next(read_scans(bag, topic="a"))) == 1  # leading slash optional
    with pytest.raises(InputError, match=r"no topic '/c'; its topics: /a .*/b "):
        read_scans(bag, topic="/c")


def test_bad_inputs_raise_input_error(tmp_path):
    scans, _ = hand_scans()
    ros1 = write_scans(tmp_path / "full.bag", scans, ros=1)
    data = ros1.read_bytes()
    (tmp_path / "half.bag").write_bytes(data[: len(data) // 2])
    mcap = write_scans(tmp_path / "m", scans)
    data = (mcap / "m.mcap").read_bytes()
    (mcap / "m.mcap").write_bytes(data[: len(data) // 2])
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "metadata.yaml").write_bytes(np.random.default_rng(1).bytes(3000))
    (garbage / "x.db3").write_bytes(np.random.default_rng(2).bytes(3000))
    imu_only = write_scans(tmp_path / "imu", [], imu=[ImuSample(1.0, [0, 0, 0], [0, 0, 9.8])])
    cases = {tmp_path / "half.bag": "cannot read bag", mcap: "cannot read bag",
             garbage: "cannot read bag", tmp_path / "missing": "no such bag",
             imu_only: "no point-cloud topic"}
    for path, words in cases.items():
        with pytest.raises(InputError, match=words) as err:
            list(read_scans(path))
        assert "\n" not in str(err.value)
    with pytest.raises(InputError, match="no IMU topic"):
        read_imu(ros1)


def test_write_is_atomic_on_failure(tmp_path):
    bad = Scan([[1, 0, 0]], [1], [0.5], 1.0)  # a point before its stamp cannot be encoded
    with pytest.raises(ValueError):
        write_scans(tmp_path / "x", [bad])
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize("ros", [1, 2])
def test_imu_round_trip_and_interleaving(tmp_path, ros):
    scans, _ = hand_scans()  # stamps 1000.0, 1000.1
    imu = [ImuSample(1000.0 + 0.04 * i, [0.1 * i, -0.2, 0.3], [0.0, 1.0 * i, 9.81],
                     None if i % 2 else [0.0, 0.0, np.sin(0.1 * i), np.cos(0.1 * i)])
           for i in range(5)]  # 1000.00 .. 1000.16
    bag = write_scans(tmp_path / ("b.bag" if ros == 1 else "b"), scans, imu=imu, ros=ros)
    back = list(read_imu(bag))
    assert len(back) == 5
    for a, b in zip(imu, back):
        assert b.stamp == pytest.approx(a.stamp, abs=1e-9)
        np.testing.assert_array_equal(b.angular_velocity, a.angular_velocity)
        np.testing.assert_array_equal(b.linear_acceleration, a.linear_acceleration)
        if a.orientation_xyzw is None:
            assert b.orientation_xyzw is None
        else:
            np.testing.assert_allclose(b.orientation_xyzw, a.orientation_xyzw)
    with AnyReader([bag]) as r:
        order = [(c.topic, t) for c, t, _ in r.messages()]
    stamps = [t for _, t in order]
    assert stamps == sorted(stamps)
    topics = [t for t, _ in order]  # lidar at .00 and .10, IMU every 40 ms from .00
    assert set(topics[:2]) == {"/livox/lidar", "/livox/imu"}
    assert topics[2:] == ["/livox/imu", "/livox/imu", "/livox/lidar", "/livox/imu", "/livox/imu"]


def test_custom_msg_bag_without_embedded_definition_reads(tmp_path):
    """A ROS2 sqlite3 bag as Humble records it (no type definitions) still decodes CustomMsg."""
    import sqlite3

    scans, _ = hand_scans()
    bag = write_scans(tmp_path / "humble", scans, storage="sqlite3")
    db = sqlite3.connect(bag / "humble.db3")
    db.execute("DELETE FROM message_definitions")
    db.execute("UPDATE topics SET type_description_hash = ''")
    db.commit()
    db.close()
    with pytest.raises(Exception, match="no type definitions"):  # really none left
        AnyReader([bag]).open()
    back = list(read_scans(bag))
    np.testing.assert_array_equal(back[1].xyz, scans[1].xyz)


def test_sweep_of_20000_points_decodes_fast(tmp_path):
    import time

    rng = np.random.default_rng(0)
    n = 20_000
    scans = [Scan(rng.uniform(1, 20, (n, 3)), rng.uniform(0, 255, n),
                  10.0 + k * 0.1 + np.sort(rng.uniform(0, 0.1, n)), 10.0 + k * 0.1)
             for k in range(10)]
    bag = write_scans(tmp_path / "fast", scans)
    t0 = time.perf_counter()
    total = sum(len(s) for s in read_scans(bag))
    per = (time.perf_counter() - t0) / 10
    assert total == 10 * n
    assert per < 0.05, f"{per * 1e3:.1f} ms per sweep"
    assert not [p for p in os.listdir(tmp_path) if p.startswith(".")]


@pytest.mark.parametrize("ros", [1, 2])
def test_byte_decoder_agrees_with_rosbags_deserializer(tmp_path, monkeypatch, ros):
    """The same CustomMsg bag read by the numpy byte decoder and by rosbags' deserializer."""
    import superlidar.io.bags as bags

    rng = np.random.default_rng(3)
    scans = [Scan(rng.uniform(-5, 5, (50, 3)), rng.integers(0, 256, 50), 7.0 + k * 0.1
                  + np.sort(rng.integers(0, 10**8, 50)) * 1e-9, 7.0 + k * 0.1,
                  extra={"line": rng.integers(0, 4, 50)}) for k in range(3)]
    scans.append(Scan(np.zeros((0, 3)), [], [], 7.3))  # an empty sweep too
    bag = write_scans(tmp_path / ("c.bag" if ros == 1 else "c"), scans, ros=ros)
    fast = list(read_scans(bag))
    monkeypatch.setattr(bags, "_standard_custom", lambda reader, msgtype: False)
    slow = list(read_scans(bag))
    assert [len(s) for s in fast] == [len(s) for s in slow] == [50, 50, 50, 0]
    for a, b in zip(fast, slow):
        np.testing.assert_array_equal(a.xyz, b.xyz)
        np.testing.assert_array_equal(a.intensity, b.intensity)
        np.testing.assert_array_equal(a.time, b.time)
        np.testing.assert_array_equal(a.extra["line"], b.extra["line"])
        assert a.stamp == b.stamp
