"""ROS1 / ROS2 bags in and out: point clouds (PointCloud2, Livox CustomMsg) and IMU.

Reading goes through ``rosbags.highlevel.AnyReader`` (ROS1 ``.bag``, ROS2 sqlite3 or MCAP folders,
bare ``.mcap``/``.db3`` files). Point payloads are decoded with numpy structured dtypes, never a
Python loop over points: PointCloud2 ``data`` honours the field offsets, ``point_step``,
``row_step`` and endianness; Livox CustomMsg is decoded straight from its serialised bytes (CDR or
ROS1) after checking that the bag's definition is the standard one.

Every problem a user can cause (missing path, garbage, truncated bag, no or unknown topic) is
raised as :class:`superlidar.errors.InputError` with one line.
"""

from __future__ import annotations

import heapq
import os
import shutil
import struct
from collections.abc import Iterable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from superlidar.errors import InputError, one_line
from superlidar.io.atomic import atomic_path, tmp_name
from superlidar.io.msgs import (IMU, POINT_CLOUD_TYPES, POINTCLOUD2,
                                custom_msgtype, typestore)
from superlidar.scan import Scan

__all__ = ["ImuSample", "read_scans", "read_imu", "imu_topics", "write_scans", "bag_summary",
           "point_cloud_topic", "pointcloud2_to_scan", "custom_to_scan"]


@dataclass
class ImuSample:
    """One ``sensor_msgs/Imu`` reading. Angular velocity rad/s, acceleration m/s^2 (sensor frame);
    ``orientation_xyzw`` None when the IMU reports none (ROS: orientation_covariance[0] = -1)."""

    stamp: float
    angular_velocity: np.ndarray
    linear_acceleration: np.ndarray
    orientation_xyzw: np.ndarray | None = None

    def __post_init__(self):
        self.stamp = float(self.stamp)
        self.angular_velocity = np.asarray(self.angular_velocity, dtype=np.float64).reshape(3)
        self.linear_acceleration = np.asarray(self.linear_acceleration, dtype=np.float64).reshape(3)
        if self.orientation_xyzw is not None:
            self.orientation_xyzw = np.asarray(self.orientation_xyzw, dtype=np.float64).reshape(4)


# --------------------------------------------------------------------------- opening bags

def _one_line(exc: BaseException) -> str:
    """A short one-line description of a library exception."""
    if isinstance(exc, UnicodeError):
        return "binary garbage where text was expected"
    text = " ".join(str(a) for a in exc.args) if exc.args else type(exc).__name__
    return one_line(text) or type(exc).__name__


def _open(path) -> "AnyReader":  # noqa: F821
    """An opened AnyReader on ``path``, or InputError with one line saying why not."""
    from rosbags.highlevel import AnyReader

    p = Path(path)
    if not p.exists():
        raise InputError(f"no such bag: {p}")
    if p.is_dir() and not (p / "metadata.yaml").exists():
        raise InputError(f"{p} is not a ROS2 bag folder (no metadata.yaml)")
    magic = b""
    if p.is_file():
        with open(p, "rb") as fh:
            magic = fh.read(13)
    if p.suffix == ".bag" and p.is_file() and not magic.startswith(b"#ROSBAG V2.0"):
        raise InputError(f"{p} is not a ROS1 bag (no '#ROSBAG V2.0' header)")
    if p.is_file() and p.suffix not in (".bag", ".mcap", ".db3"):
        hint = " (a ROS1 bag: name it *.bag)" if magic.startswith(b"#ROSBAG") else ""
        raise InputError(f"{p} is not a ROS bag (expected a .bag file, a ROS2 bag folder, "
                         f"or a .mcap/.db3 file){hint}")
    try:
        reader = AnyReader([p], default_typestore=typestore(2))
        reader.open()
    except InputError:
        raise
    except Exception as exc:  # rosbags raises many kinds on corrupt input
        raise InputError(f"cannot read bag {p} (truncated or corrupt?): {_one_line(exc)}") \
            from None
    _complete_types(reader)
    return reader


def _complete_types(reader) -> None:
    """Register our definitions of the point-cloud/IMU types a bag uses but does not carry."""
    have = reader.typestore.fielddefs
    wanted = {c.msgtype for c in reader.connections} & {*POINT_CLOUD_TYPES, IMU}
    if all(t in have for t in wanted):
        return
    ours = typestore(1 if not reader.is2 else 2).fielddefs
    try:
        reader.typestore.register({k: v for k, v in ours.items() if k not in have})
    except Exception as exc:
        raise InputError(f"cannot use the message definitions of this bag: {_one_line(exc)}") \
            from None


def _messages(reader, connections, path) -> Iterator[tuple[object, int, bytes]]:
    """reader.messages(), with rosbags' errors on corrupt data turned into InputError."""
    it = reader.messages(connections=connections)
    while True:
        try:
            item = next(it)
        except StopIteration:
            return
        except Exception as exc:
            raise InputError(f"corrupt or truncated bag {path}: {_one_line(exc)}") from None
        yield item


def _choose_topic(reader, topic: str | None, kinds, what: str, path) -> str:
    topics = {name: info.msgtype for name, info in reader.topics.items()}
    listing = ", ".join(f"{t} ({ty})" for t, ty in sorted(topics.items())) or "none"
    if topic is None:
        found = sorted(t for t, ty in topics.items() if ty in kinds)
        if len(found) == 1:
            return found[0]
        if not found:
            raise InputError(f"{path} has no {what} topic; its topics: {listing}")
        raise InputError(f"{path} has several {what} topics, choose one with --topic: "
                         + ", ".join(found))
    if topic not in topics and "/" + topic.lstrip("/") in topics:
        topic = "/" + topic.lstrip("/")
    if topic not in topics:
        raise InputError(f"{path} has no topic '{topic}'; its topics: {listing}")
    if topics[topic] not in kinds:
        raise InputError(f"topic '{topic}' of {path} is {topics[topic]}, not a {what} topic")
    return topic


# --------------------------------------------------------------------------- decoding

_PF_DTYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
_TIME_FIELDS = ("t", "time", "timestamp", "offset_time")
_LINE_FIELDS = ("line", "ring")


def _make_scan(xyz, intensity, time, stamp, extra) -> Scan:
    """Scan without NaN/inf (position, intensity or time) or zero-range points; their number
    goes to ``dropped``."""
    xyz = np.asarray(xyz, dtype=np.float32)
    intensity = np.asarray(intensity, dtype=np.float32)
    time = np.asarray(time, dtype=np.float64)
    with np.errstate(over="ignore"):
        keep = (np.isfinite(xyz).all(axis=1) & np.isfinite(intensity) & np.isfinite(time)
                & (np.einsum("ij,ij->i", xyz, xyz) > 0))
    dropped = int(len(keep) - np.count_nonzero(keep))
    if dropped:
        xyz, intensity, time = xyz[keep], intensity[keep], time[keep]
        extra = {k: v[keep] for k, v in extra.items()}
    return Scan(xyz, intensity, time, stamp, dropped=dropped, extra=extra)


def _point_times(name: str, values: np.ndarray, stamp_ns: int) -> np.ndarray:
    """Absolute seconds from a per-point time field, whatever its driver's convention.

    Integers: ns offsets from the header stamp (Ouster ``t``, Livox ``offset_time``), or
    absolute ns when larger than 1e15. Floats: absolute ns (> 1e15, Livox ROS2 ``timestamp``);
    absolute seconds when nearer the header stamp than zero (Hesai); otherwise offsets from the
    stamp, in ns when larger than 10 and in seconds else (Velodyne ``time``).
    """
    sec, nsec = divmod(int(stamp_ns), 10**9)
    if values.size == 0:
        return np.zeros(0, np.float64)
    if values.dtype.kind in "iu":
        v = values.astype(np.int64)
        if int(np.abs(v).max()) > 10**15:
            s, ns = np.divmod(v, 10**9)
            return s.astype(np.float64) + ns * 1e-9
        return sec + (nsec + v) * 1e-9
    v = values.astype(np.float64)
    finite = v[np.isfinite(v)]
    if finite.size == 0:
        return np.full(v.shape, sec + nsec * 1e-9)
    m, med = float(np.abs(finite).max()), float(np.median(finite))
    if m > 1e15:
        return v * 1e-9
    if abs(med - (sec + nsec * 1e-9)) < abs(med):
        return v
    if m > 10.0:
        return sec + (nsec + v) * 1e-9
    return sec + (nsec * 1e-9 + v)


def pointcloud2_to_scan(msg) -> Scan:
    """Decode a ``sensor_msgs/PointCloud2`` (any object with its fields) into a Scan.

    Needs fields x, y, z; intensity from ``intensity`` or ``reflectivity`` (0 if neither);
    per-point time from ``t``/``time``/``timestamp``/``offset_time`` (else the header stamp).
    """
    fields = {f.name: f for f in msg.fields}
    missing = [n for n in "xyz" if n not in fields]
    if missing:
        raise InputError(f"PointCloud2 without field(s) {', '.join(missing)}; has: "
                         + ", ".join(fields))
    want = ["x", "y", "z"]
    inten = next((n for n in ("intensity", "reflectivity") if n in fields), None)
    tname = next((n for n in _TIME_FIELDS if n in fields), None)
    lname = next((n for n in _LINE_FIELDS if n in fields), None)
    want += [n for n in (inten, tname, lname) if n is not None]
    order = ">" if msg.is_bigendian else "<"
    for n in want:
        if fields[n].datatype not in _PF_DTYPES:
            raise InputError(f"PointCloud2 field '{n}' has unknown datatype {fields[n].datatype}")
    dtype = np.dtype({"names": want,
                      "formats": [order + _PF_DTYPES[fields[n].datatype] for n in want],
                      "offsets": [fields[n].offset for n in want],
                      "itemsize": int(msg.point_step)})
    width, height = int(msg.width), int(msg.height)
    n = width * height
    data = np.asarray(msg.data, dtype=np.uint8).reshape(-1)
    row = int(msg.row_step) if msg.row_step else width * int(msg.point_step)
    if n and (msg.point_step <= 0 or len(data) < (height - 1) * row + width * msg.point_step
              or max(fields[k].offset + dtype[k].itemsize for k in want) > msg.point_step):
        raise InputError(f"PointCloud2 data too short: {len(data)} bytes for {width}x{height} "
                         f"points of {msg.point_step} bytes")
    if n == 0:
        pts = np.zeros(0, dtype)
    elif height == 1 or row == width * msg.point_step:
        pts = np.frombuffer(data, dtype=dtype, count=n)
    else:  # organised cloud with padded rows
        rows = np.lib.stride_tricks.as_strided(data, (height, width * msg.point_step), (row, 1))
        pts = np.ascontiguousarray(rows).view(dtype).reshape(-1)
    stamp_ns = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float32)
    intensity = pts[inten].astype(np.float32) if inten else np.zeros(n, np.float32)
    if tname is not None:
        time = _point_times(tname, pts[tname], stamp_ns)
    else:
        time = np.full(n, stamp_ns // 10**9 + (stamp_ns % 10**9) * 1e-9)
    extra = {"line": pts[lname].astype(np.int16)} if lname else {}
    scan = _make_scan(xyz, intensity, time, stamp_ns // 10**9 + (stamp_ns % 10**9) * 1e-9, extra)
    if len(scan) and tname is not None:
        scan.stamp = min(scan.stamp, float(scan.time.min()))  # sweep start (end-stamped drivers)
    return scan


_CUSTOM_POINT = {"names": ["offset_time", "x", "y", "z", "reflectivity", "tag", "line"],
                 "formats": ["u4", "f4", "f4", "f4", "u1", "u1", "u1"],
                 "offsets": [0, 4, 8, 12, 16, 17, 18], "itemsize": 19}


def _custom_dtype(order: str) -> np.dtype:
    d = dict(_CUSTOM_POINT)
    d["formats"] = [order + f for f in d["formats"]]
    return np.dtype(d)


def _custom_fields_from_bytes(raw: bytes, is2: bool):
    """(stamp_ns, frame_id, timebase, points structured array) from serialised CustomMsg bytes.

    CDR (ROS2): 4-byte encapsulation header, members aligned to their size from its end, points
    on a 20-byte stride (19 bytes + 1 pad). ROS1: packed little-endian, 19-byte points, Header
    with ``seq``.
    """
    buf = memoryview(raw)
    if is2:
        order = ">" if raw[1] == 0 else "<"
        base, pos = 4, 0

        def take(fmt, size):
            nonlocal pos
            pos += (-pos) % size
            (val,) = struct.unpack_from(order + fmt, buf, base + pos)
            pos += size
            return val
        sec, nsec, slen = take("i", 4), take("I", 4), take("I", 4)
        frame = bytes(buf[base + pos: base + pos + max(slen - 1, 0)]).decode("utf-8", "replace")
        pos += slen
        timebase = take("Q", 8)
        take("I", 4)  # point_num
        pos += 4  # lidar_id, rsvd[3]
        count = take("I", 4)
        start, stride = base + pos, 20
    else:
        order = "<"
        _, sec, nsec, slen = struct.unpack_from("<IIII", buf, 0)
        frame = bytes(buf[16:16 + slen]).decode("utf-8", "replace")
        pos = 16 + slen
        timebase, _, _, count = struct.unpack_from("<QIII", buf, pos)
        start, stride = pos + 20, 19
    if count and start + (count - 1) * stride + 19 > len(raw):
        raise InputError(f"truncated Livox CustomMsg: {count} points announced, "
                         f"{max(len(raw) - start, 0)} bytes of points")
    arr = np.frombuffer(raw, dtype=np.uint8)
    pts = np.ndarray((count,), dtype=_custom_dtype(order), buffer=arr, offset=start,
                     strides=(stride,))
    return int(sec) * 10**9 + int(nsec), frame, int(timebase), pts


def custom_to_scan(stamp_ns: int, timebase: int, pts) -> Scan:
    """Scan from Livox CustomMsg points (structured array or records with its fields).

    time = timebase + offset_time (ns), in absolute seconds; stamp = timebase (sweep start), the
    header stamp when timebase is 0. ``extra["line"]``, ``extra["tag"]`` are kept.
    """
    tb = int(timebase) if timebase else int(stamp_ns)
    sec, nsec = divmod(tb, 10**9)
    off = np.asarray(pts["offset_time"], dtype=np.int64)
    time = sec + (nsec + off) * 1e-9
    xyz = np.stack([pts["x"], pts["y"], pts["z"]], axis=1).astype(np.float32)
    extra = {"line": np.asarray(pts["line"], np.int16), "tag": np.asarray(pts["tag"], np.uint8)}
    return _make_scan(xyz, np.asarray(pts["reflectivity"], np.float32), time,
                      sec + nsec * 1e-9, extra)


def _records_to_struct(points) -> np.ndarray:
    arr = np.zeros(len(points), _custom_dtype("<"))
    for name in arr.dtype.names:
        arr[name] = [getattr(p, name) for p in points]
    return arr


def _standard_custom(reader, msgtype: str) -> bool:
    """Does the bag's CustomMsg definition match the standard one (so the byte decoder applies)?"""
    ours = typestore(2 if reader.is2 else 1).fielddefs
    have = reader.typestore.fielddefs
    pkg = msgtype.split("/")[0]
    point = f"{pkg}/msg/CustomPoint"
    try:
        return (have[msgtype][1] == ours[msgtype][1]) and (have[point][1] == ours[point][1])
    except KeyError:
        return False


def _fieldnames(fd) -> list[str]:
    return [f[0] for f in fd[1]]


def _decoder(reader, msgtype: str, path):
    """Function raw bytes -> Scan for one connection's message type."""
    if msgtype == POINTCLOUD2:
        def decode(raw):
            return pointcloud2_to_scan(reader.deserialize(raw, msgtype))
        return decode
    if _standard_custom(reader, msgtype):
        def decode(raw):
            try:
                stamp_ns, _, timebase, pts = _custom_fields_from_bytes(raw, reader.is2)
            except (struct.error, IndexError, ValueError) as exc:
                raise InputError(f"corrupt Livox CustomMsg in {path}: {_one_line(exc)}") from None
            return custom_to_scan(stamp_ns, timebase, pts)
        return decode
    # a non-standard fork of the message: generic (slow) path, needs the usual field names
    pkg = msgtype.split("/")[0]
    names = set(_fieldnames(reader.typestore.fielddefs.get(f"{pkg}/msg/CustomPoint", ((), ()))))
    need = {"offset_time", "x", "y", "z", "reflectivity", "tag", "line"}
    if not need <= names:
        raise InputError(f"{msgtype} in {path} lacks point fields {sorted(need - names)}")

    def decode(raw):
        msg = reader.deserialize(raw, msgtype)
        stamp_ns = int(msg.header.stamp.sec) * 10**9 + int(msg.header.stamp.nanosec)
        return custom_to_scan(stamp_ns, msg.timebase, _records_to_struct(msg.points))
    return decode


# --------------------------------------------------------------------------- public readers

def read_scans(path, topic: str | None = None) -> Iterator[Scan]:
    """Yield one :class:`Scan` per point-cloud message of ``topic`` in a ROS1/ROS2 bag.

    ``topic=None`` takes the bag's only PointCloud2/CustomMsg topic (InputError listing them if
    there are several or none). The bag is opened and the topic checked before this returns, so
    bad input fails at the call, not at the first ``next``.
    """
    reader = _open(path)
    try:
        chosen = _choose_topic(reader, topic, POINT_CLOUD_TYPES, "point-cloud", path)
        conns = [c for c in reader.connections if c.topic == chosen]
        decoders = {c.id: _decoder(reader, c.msgtype, path) for c in conns}
    except BaseException:
        reader.close()
        raise
    return _scan_stream(reader, conns, decoders, path)


def point_cloud_topic(path, topic: str | None = None) -> str:
    """The point-cloud topic ``read_scans(path, topic)`` would read (InputError as it would)."""
    reader = _open(path)
    try:
        return _choose_topic(reader, topic, POINT_CLOUD_TYPES, "point-cloud", path)
    finally:
        reader.close()


def _scan_stream(reader, conns, decoders, path):
    try:
        for conn, _, raw in _messages(reader, conns, path):
            try:
                scan = decoders[conn.id](raw)
            except InputError:
                raise
            except Exception as exc:  # undecodable bytes in a corrupt bag
                raise InputError(f"corrupt message on {conn.topic} in {path}: "
                                 f"{_one_line(exc)}") from None
            yield scan
    finally:
        reader.close()


def read_imu(path, topic: str | None = None) -> Iterator[ImuSample]:
    """Yield :class:`ImuSample` from the ``sensor_msgs/Imu`` topic of a bag (the only one if
    ``topic`` is None)."""
    reader = _open(path)
    try:
        chosen = _choose_topic(reader, topic, (IMU,), "IMU", path)
        conns = [c for c in reader.connections if c.topic == chosen]
    except BaseException:
        reader.close()
        raise
    return _imu_stream(reader, conns, path)


def imu_topics(path) -> list[str]:
    """The ``sensor_msgs/Imu`` topics of a bag (InputError if it cannot be read)."""
    reader = _open(path)
    try:
        return sorted(name for name, info in reader.topics.items() if info.msgtype in (IMU,))
    finally:
        reader.close()


def _imu_stream(reader, conns, path):
    try:
        for conn, _, raw in _messages(reader, conns, path):
            try:
                m = reader.deserialize(raw, conn.msgtype)
            except Exception as exc:
                raise InputError(f"corrupt IMU message in {path}: {_one_line(exc)}") from None
            q = m.orientation
            quat = np.array([q.x, q.y, q.z, q.w])
            no_orientation = (m.orientation_covariance[0] == -1) or not np.any(quat)
            yield ImuSample(int(m.header.stamp.sec) + int(m.header.stamp.nanosec) * 1e-9,
                            [m.angular_velocity.x, m.angular_velocity.y, m.angular_velocity.z],
                            [m.linear_acceleration.x, m.linear_acceleration.y,
                             m.linear_acceleration.z],
                            None if no_orientation else quat)
    finally:
        reader.close()


def bag_summary(path) -> dict:
    """Topics of a bag: ``{"path", "ros", "duration_s", "start", "end", "topics": [{"topic",
    "type", "count"}]}`` (no message is decoded; start/end: first and last log time, s)."""
    reader = _open(path)
    try:
        topics = [{"topic": name, "type": info.msgtype, "count": int(info.msgcount)}
                  for name, info in sorted(reader.topics.items())]
        count = sum(t["count"] for t in topics)
        start = _seconds(reader.start_time) if count else None
        end = _seconds(reader.end_time - 1) if count else None  # rosbags: last + 1 ns
        return {"path": str(path), "ros": 2 if reader.is2 else 1,
                "duration_s": (end - start) if count else 0.0, "start": start, "end": end,
                "topics": topics}
    except InputError:
        raise
    except Exception as exc:
        raise InputError(f"cannot read bag {path}: {_one_line(exc)}") from None
    finally:
        reader.close()


# --------------------------------------------------------------------------- writing

def _seconds(ns: int) -> float:
    sec, nsec = divmod(int(ns), 10**9)
    return sec + nsec * 1e-9


def _ns(t: float) -> int:
    """Seconds -> integer ns without the rounding of ``t * 1e9`` at epoch-sized ``t``."""
    sec = int(np.floor(t))
    return sec * 10**9 + int(round((float(t) - sec) * 1e9))


def _custom_bytes(scan: Scan, seq: int, frame_id: str, ros: int, stamp_ns: int) -> bytes:
    """Serialised Livox CustomMsg (byte-identical to rosbags' serializer, built with numpy)."""
    n = len(scan)
    off = np.rint((scan.time - scan.stamp) * 1e9) if n else np.zeros(0)
    if n and (off.min() < 0 or off.max() > 2**32 - 1):
        raise ValueError("point times must lie within 4.29 s after the scan stamp")
    line = scan.extra.get("line")
    stride = 20 if ros == 2 else 19
    pts = np.zeros(n, np.dtype({**_CUSTOM_POINT, "formats": ["<" + f for f in
                                                             _CUSTOM_POINT["formats"]],
                                "itemsize": stride}))
    pts["offset_time"] = off.astype(np.uint32)
    pts["x"], pts["y"], pts["z"] = scan.xyz[:, 0], scan.xyz[:, 1], scan.xyz[:, 2]
    pts["reflectivity"] = np.clip(np.rint(scan.intensity), 0, 255).astype(np.uint8)
    if line is not None:
        pts["line"] = np.asarray(line).astype(np.uint8)
    body = pts.tobytes()
    if ros == 2 and n:
        body = body[:-1]  # no padding after the last point
    sec, nsec = divmod(stamp_ns, 10**9)
    frame = frame_id.encode()
    if ros == 1:
        head = struct.pack("<IIII", seq, sec, nsec, len(frame)) + frame
        head += struct.pack("<QIB3xI", stamp_ns, n, 0, n)
        return head + body
    head = struct.pack("<iiI", sec, nsec, len(frame) + 1) + frame + b"\0"
    head += b"\0" * ((-len(head)) % 8)
    head += struct.pack("<QIB3xI", stamp_ns, n, 0, n)
    return b"\x00\x01\x00\x00" + head + body


_PC2_LAYOUT = [("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7), ("t", 16, 6),
               ("line", 20, 2)]


def _pc2_msg(store, scan: Scan, seq: int, frame_id: str, ros: int, stamp_ns: int):
    """PointCloud2 as an Ouster/Livox-style driver writes it: x, y, z, intensity float32,
    ``t`` uint32 ns after the header stamp, ``line`` uint8 laser index; 24-byte points."""
    n = len(scan)
    dt = np.dtype({"names": [f[0] for f in _PC2_LAYOUT],
                   "formats": ["<f4", "<f4", "<f4", "<f4", "<u4", "u1"],
                   "offsets": [f[1] for f in _PC2_LAYOUT], "itemsize": 24})
    pts = np.zeros(n, dt)
    pts["x"], pts["y"], pts["z"] = scan.xyz[:, 0], scan.xyz[:, 1], scan.xyz[:, 2]
    pts["intensity"] = scan.intensity
    off = np.rint((scan.time - scan.stamp) * 1e9) if n else np.zeros(0)
    if n and (off.min() < 0 or off.max() > 2**32 - 1):
        raise ValueError("point times must lie within 4.29 s after the scan stamp")
    pts["t"] = off.astype(np.uint32)
    if scan.extra.get("line") is not None:
        pts["line"] = np.asarray(scan.extra["line"]).astype(np.uint8)
    T = store.types
    PF = T["sensor_msgs/msg/PointField"]
    sec, nsec = divmod(stamp_ns, 10**9)
    hdr = dict(stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id)
    if ros == 1:
        hdr["seq"] = seq
    return T[POINTCLOUD2](
        header=T["std_msgs/msg/Header"](**hdr), height=1, width=n,
        fields=[PF(name=name, offset=o, datatype=d, count=1) for name, o, d in _PC2_LAYOUT],
        is_bigendian=False, point_step=24, row_step=24 * n,
        data=np.frombuffer(pts.tobytes(), np.uint8), is_dense=True)


def _imu_msg(store, s: ImuSample, seq: int, frame_id: str, ros: int):
    T = store.types
    V, Q = T["geometry_msgs/msg/Vector3"], T["geometry_msgs/msg/Quaternion"]
    sec, nsec = divmod(_ns(s.stamp), 10**9)
    hdr = dict(stamp=T["builtin_interfaces/msg/Time"](sec=sec, nanosec=nsec), frame_id=frame_id)
    if ros == 1:
        hdr["seq"] = seq
    ocov = np.zeros(9)
    if s.orientation_xyzw is None:
        q, ocov[0] = (0.0, 0.0, 0.0, 1.0), -1.0
    else:
        q = [float(v) for v in s.orientation_xyzw]
    w, a = s.angular_velocity, s.linear_acceleration
    return T[IMU](header=T["std_msgs/msg/Header"](**hdr),
                  orientation=Q(x=q[0], y=q[1], z=q[2], w=q[3]), orientation_covariance=ocov,
                  angular_velocity=V(x=float(w[0]), y=float(w[1]), z=float(w[2])),
                  angular_velocity_covariance=np.zeros(9),
                  linear_acceleration=V(x=float(a[0]), y=float(a[1]), z=float(a[2])),
                  linear_acceleration_covariance=np.zeros(9))


def write_scans(path, scans: Iterable[Scan], *, topic: str = "/livox/lidar", msg: str = "custom",
                ros: int = 2, storage: str = "mcap", imu: Iterable[ImuSample] | None = None,
                imu_topic: str = "/livox/imu", frame_id: str = "livox_frame",
                overwrite: bool = False) -> Path:
    """Write ``scans`` (and ``imu``) to a real ROS bag at ``path``, atomically; returns ``path``.

    ``msg="custom"``: Livox CustomMsg (``livox_ros_driver`` for ROS1, ``livox_ros_driver2`` for
    ROS2) with timebase = stamp ns, offset_time = point time - stamp (ns), reflectivity =
    clip(round(intensity), 0, 255), line = ``scan.extra["line"]`` or 0, tag 0.
    ``msg="pointcloud2"``: fields x, y, z, intensity (float32), t (uint32 ns), line (uint8).
    ``ros=1`` writes a ``.bag`` file (the path must end in .bag); ``ros=2`` a bag folder with
    ``storage`` "mcap" or "sqlite3". Each input must be in time order; messages are interleaved
    by stamp (the log time of every message is its header stamp). A topic appears only if it
    gets at least one message. An existing bag folder is replaced only with ``overwrite``.
    """
    from rosbags.rosbag1 import Writer as Writer1
    from rosbags.rosbag2 import StoragePlugin, Writer as Writer2

    path = Path(path)
    if msg not in ("custom", "pointcloud2"):
        raise ValueError(f"msg must be 'custom' or 'pointcloud2', not {msg!r}")
    if ros not in (1, 2):
        raise ValueError(f"ros must be 1 or 2, not {ros!r}")
    if ros == 2 and storage not in ("mcap", "sqlite3"):
        raise ValueError(f"storage must be 'mcap' or 'sqlite3', not {storage!r}")
    if ros == 1 and path.suffix != ".bag":
        raise InputError(f"a ROS1 bag must be named *.bag: {path}")
    if ros == 2 and path.suffix == ".bag":
        raise InputError(f"a ROS2 bag is a folder; do not name it *.bag: {path}")
    store = typestore(ros)
    lidar_type = custom_msgtype(ros) if msg == "custom" else POINTCLOUD2

    def serialize(obj, msgtype):
        return (store.serialize_ros1 if ros == 1 else store.serialize_cdr)(obj, msgtype)

    stream = heapq.merge(((_ns(s.stamp), 0, i, s) for i, s in enumerate(scans)),
                         ((_ns(s.stamp), 1, i, s) for i, s in enumerate(imu or ())),
                         key=lambda item: item[:3])
    with atomic_path(path, overwrite=overwrite) as tmp:
        if ros == 1:
            stage, target = None, tmp
            writer = Writer1(target)
        else:  # name the folder's files after the final name, not the temporary one
            stage = tmp_name(path)
            stage.mkdir()
            target = stage / path.name
            writer = Writer2(target, version=9, storage_plugin=StoragePlugin.MCAP
                             if storage == "mcap" else StoragePlugin.SQLITE3)
        try:
            writer.open()
            lidar = imu_conn = None
            for stamp_ns, kind, seq, item in stream:
                if kind == 0:
                    if lidar is None:
                        lidar = writer.add_connection(topic, lidar_type, typestore=store)
                    if msg == "custom":
                        data = _custom_bytes(item, seq, frame_id, ros, stamp_ns)
                    else:
                        data = serialize(_pc2_msg(store, item, seq, frame_id, ros, stamp_ns),
                                         POINTCLOUD2)
                    writer.write(lidar, stamp_ns, data)
                else:
                    if imu_conn is None:
                        imu_conn = writer.add_connection(imu_topic, IMU, typestore=store)
                    writer.write(imu_conn, stamp_ns, serialize(
                        _imu_msg(store, item, seq, frame_id, ros), IMU))
            writer.close()
            if stage is not None:
                os.replace(target, tmp)
        finally:
            if stage is not None:
                shutil.rmtree(stage, ignore_errors=True)
    return path
