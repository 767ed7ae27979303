"""Single point-cloud files -> :class:`Scan`: PCD v0.7, KITTI ``.bin``, Livox CSV, LAS/LAZ.

Intensity comes from a field named ``intensity`` or ``reflectivity`` (KITTI reflectance 0..1 is
scaled by 255; other values are passed on raw, e.g. Ouster's 0..3000). None of these formats
carries per-point time here, so every point gets ``time = stamp = 0`` unless the PCD has a
``t``/``time``/``timestamp`` field. Invalid points are dropped and counted in ``Scan.dropped``:
NaN/inf and zero range everywhere, LAS (0,0,0) no-returns, and the Livox CSV's no-return
placeholder (one exact point with reflectivity 0 repeated for every missing return).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from superlidar.errors import InputError, one_line
from superlidar.io.bags import _make_scan
from superlidar.scan import Scan

__all__ = ["read_point_file", "read_pcd", "read_kitti_bin", "read_livox_csv", "read_las",
           "lzf_decompress", "POINT_FILE_SUFFIXES"]

POINT_FILE_SUFFIXES = (".pcd", ".bin", ".csv", ".las", ".laz")


def read_point_file(path) -> Scan:
    """Read ``path`` by its extension (.pcd, .bin, .csv, .las, .laz); InputError if it is not
    one of those or cannot be parsed."""
    p = Path(path)
    if not p.is_file():
        raise InputError(f"no such point file: {p}")
    readers = {".pcd": read_pcd, ".bin": read_kitti_bin, ".csv": read_livox_csv,
               ".las": read_las, ".laz": read_las}
    reader = readers.get(p.suffix.lower())
    if reader is None:
        raise InputError(f"unknown point-file type '{p.suffix}' ({p.name}); "
                         f"expected one of {', '.join(POINT_FILE_SUFFIXES)}")
    try:
        return reader(p)
    except InputError:
        raise
    except Exception as exc:  # anything a corrupt file makes numpy/laspy raise
        msg = one_line(exc) or type(exc).__name__
        raise InputError(f"cannot read {p.name} as {p.suffix[1:].upper()}: {msg}") from None


# --------------------------------------------------------------------------- PCD

def lzf_decompress(data: bytes, out_len: int) -> bytes:
    """LZF (liblzf) decompression, as PCL uses for ``DATA binary_compressed``.

    Control byte < 32: a literal run of ctrl+1 bytes. Otherwise a back reference of length
    (ctrl >> 5) + 2 (7 means: add the next byte) at distance ((ctrl & 31) << 8 | next) + 1.
    """
    out = bytearray(out_len)
    ip = op = 0
    n = len(data)
    while ip < n:
        ctrl = data[ip]
        ip += 1
        if ctrl < 32:
            length = ctrl + 1
            if ip + length > n or op + length > out_len:
                raise ValueError("LZF literal run past the end of the data")
            out[op:op + length] = data[ip:ip + length]
            ip += length
            op += length
            continue
        length = ctrl >> 5
        if length == 7:
            if ip >= n:
                raise ValueError("LZF stream cut inside a back reference")
            length += data[ip]
            ip += 1
        if ip >= n:
            raise ValueError("LZF stream cut inside a back reference")
        ref = op - ((ctrl & 0x1F) << 8) - data[ip] - 1
        ip += 1
        length += 2
        if ref < 0 or op + length > out_len:
            raise ValueError("LZF back reference outside the output")
        if ref + length <= op:
            out[op:op + length] = out[ref:ref + length]
        else:  # overlapping copy repeats the last (op - ref) bytes
            for i in range(length):
                out[op + i] = out[ref + i]
        op += length
    if op != out_len:
        raise ValueError(f"LZF data gave {op} bytes, header says {out_len}")
    return bytes(out)


_PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4",
              ("U", 8): "u8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8"}


def _pcd_header(raw: bytes, name: str):
    header: dict[str, list[str]] = {}
    pos = 0
    while True:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise InputError(f"{name}: PCD header without a DATA line")
        line = raw[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if not line or line.startswith("#"):
            continue
        key, *vals = line.split()
        header[key.upper()] = vals
        if key.upper() == "DATA":
            return header, pos
        if len(header) > 32:
            raise InputError(f"{name}: not a PCD file (no DATA line in the header)")


def _pcd_points(hdr: dict, name: str) -> int:
    """POINTS of a PCD header (else WIDTH x HEIGHT; real writers leave those 0)."""
    try:
        wh = int(hdr["WIDTH"][0]) * int(hdr.get("HEIGHT", ["1"])[0]) if "WIDTH" in hdr else None
        npts = int(hdr["POINTS"][0]) if "POINTS" in hdr else wh
    except (ValueError, IndexError):
        raise InputError(f"{name}: PCD header POINTS/WIDTH/HEIGHT are not whole numbers") from None
    if npts is None:
        raise InputError(f"{name}: PCD header has neither POINTS nor WIDTH")
    if npts < 0:
        raise InputError(f"{name}: PCD header says POINTS {npts}")
    return npts


def read_pcd(path) -> Scan:
    """PCD v0.7 with ``DATA ascii``, ``binary`` or ``binary_compressed`` (LZF)."""
    p = Path(path)
    raw = p.read_bytes()
    if not (raw.startswith(b"#") or raw.startswith(b"VERSION") or raw.startswith(b"FIELDS")):
        raise InputError(f"{p.name}: not a PCD file")
    hdr, start = _pcd_header(raw, p.name)
    fields = hdr.get("FIELDS")
    if not fields or "SIZE" not in hdr or "TYPE" not in hdr:
        raise InputError(f"{p.name}: PCD header lacks FIELDS/SIZE/TYPE")
    counts = [int(c) for c in hdr.get("COUNT", ["1"] * len(fields))]
    sizes = [int(s) for s in hdr["SIZE"]]
    types = [t.upper() for t in hdr["TYPE"]]
    if not len(fields) == len(sizes) == len(types) == len(counts):
        raise InputError(f"{p.name}: PCD header FIELDS/SIZE/TYPE/COUNT lengths differ")
    npts = _pcd_points(hdr, p.name)
    kind = hdr["DATA"][0].lower()
    try:
        fmts = [_PCD_TYPES[(t, s)] for t, s in zip(types, sizes)]
    except KeyError as exc:
        raise InputError(f"{p.name}: unsupported PCD TYPE/SIZE {exc.args[0]}") from None
    names = [f if f != "_" else f"_pad{i}" for i, f in enumerate(fields)]
    cols: dict[str, np.ndarray] = {}
    if kind == "ascii":
        text = raw[start:].decode("ascii", "replace").split()
        width = sum(counts)
        if len(text) != npts * width:
            raise InputError(f"{p.name}: PCD ascii data has {len(text)} values, the header's "
                             f"{npts} points of {width} make {npts * width}")
        vals = np.array(text[: npts * width], dtype=np.float64).reshape(npts, width)
        at = 0
        for name, c in zip(names, counts):
            cols[name] = vals[:, at]
            at += c
    elif kind == "binary":
        dt = np.dtype([(n, "<" + f, (c,)) if c > 1 else (n, "<" + f)
                       for n, f, c in zip(names, fmts, counts)])
        have, need = len(raw) - start, npts * dt.itemsize
        if have != need:
            raise InputError(f"{p.name}: PCD binary data {'truncated' if have < need else 'longer than its header says'} "
                             f"({have} bytes; the header's {npts} points of {dt.itemsize} bytes "
                             f"make {need})")
        arr = np.frombuffer(raw, dtype=dt, count=npts, offset=start)
        cols = {n: arr[n] if c == 1 else arr[n][:, 0] for n, c in zip(names, counts)}
    elif kind == "binary_compressed":
        if len(raw) - start < 8:
            raise InputError(f"{p.name}: PCD binary_compressed data truncated")
        csize, usize = (int(v) for v in np.frombuffer(raw, "<u4", 2, start))
        need = npts * sum(s * c for s, c in zip(sizes, counts))
        if usize != need:
            raise InputError(f"{p.name}: PCD binary_compressed data of {usize} bytes, the "
                             f"header's {npts} points make {need}")
        if usize > 90 * csize + 64:   # LZF cannot compress more than ~88:1
            raise InputError(f"{p.name}: PCD binary_compressed sizes {csize} -> {usize} bytes "
                             "are impossible for LZF")
        if len(raw) - start - 8 < csize:
            raise InputError(f"{p.name}: PCD binary_compressed data truncated "
                             f"({len(raw) - start - 8} bytes, its size field says {csize})")
        data = lzf_decompress(raw[start + 8:start + 8 + int(csize)], int(usize))
        at = 0
        for n, f, s, c in zip(names, fmts, sizes, counts):  # column-major: field by field
            block = np.frombuffer(data, "<" + f, npts * c, at).reshape(npts, c)
            cols[n] = block[:, 0]
            at += npts * s * c
    else:
        raise InputError(f"{p.name}: unknown PCD DATA kind '{kind}'")
    missing = [a for a in "xyz" if a not in cols]
    if missing:
        raise InputError(f"{p.name}: PCD has no field(s) {', '.join(missing)}")
    xyz = np.stack([cols["x"], cols["y"], cols["z"]], axis=1)
    inten = next((cols[k] for k in ("intensity", "reflectivity", "i") if k in cols), None)
    inten = np.zeros(npts, np.float32) if inten is None else inten
    tname = next((k for k in ("t", "time", "timestamp") if k in cols), None)
    time = cols[tname].astype(np.float64) if tname else np.zeros(npts)
    return _make_scan(xyz, inten, time, float(time.min()) if tname and npts else 0.0, {})


# --------------------------------------------------------------------------- KITTI / CSV / LAS

def read_kitti_bin(path) -> Scan:
    """KITTI Velodyne ``.bin``: float32 little-endian (x, y, z, reflectance 0..1) records;
    intensity = 255 * reflectance."""
    p = Path(path)
    size = p.stat().st_size
    if size % 16:
        raise InputError(f"{p.name}: {size} bytes is not a whole number of 16-byte KITTI points")
    a = np.fromfile(p, dtype="<f4").reshape(-1, 4)
    refl = a[:, 3][np.isfinite(a[:, 3])]
    if len(refl) and (refl.max() > 1.0 + 1e-6 or refl.min() < 0.0):
        raise InputError(f"{p.name}: reflectance outside 0..1, not a KITTI .bin")
    return _make_scan(a[:, :3], np.clip(a[:, 3], 0, 1) * np.float32(255.0), np.zeros(len(a)),
                      0.0, {})


def read_livox_csv(path) -> Scan:
    """Livox CSV: rows ``x,y,z,reflectivity`` (optionally a trailing comma, no header).

    The Livox viewer writes a no-return as one fixed point with reflectivity 0 (the sensor
    origin in the output frame); when one such exact point makes up over 1 % of the rows
    (and at least 10 of them) it is dropped and counted.
    """
    p = Path(path)
    text = p.read_text(errors="replace")
    first = text.lstrip().split("\n", 1)[0]
    try:
        [float(c) for c in first.split(",") if c.strip()]
    except ValueError:
        raise InputError(f"{p.name}: a CSV with a header ({first.strip()[:60]!r}), not the "
                         "Livox x,y,z,reflectivity point format") from None
    rows = [r for r in text.splitlines() if r.strip()]
    if not rows:
        raise InputError(f"{p.name}: empty CSV")
    widths = np.array([r.rstrip().rstrip(",").count(",") + 1 for r in rows])
    ncol = int(widths[0])
    if ncol < 4:
        raise InputError(f"{p.name}: {ncol} columns, expected x,y,z,reflectivity")
    if (widths != ncol).any():
        k = int(np.flatnonzero(widths != ncol)[0])
        raise InputError(f"{p.name}: rows of different lengths (row 1 has {ncol} values, "
                         f"row {k + 1} has {widths[k]})")
    flat = np.array(text.replace(",", " ").split(), dtype=np.float64)
    if flat.size != len(rows) * ncol:
        raise InputError(f"{p.name}: empty values among the rows")
    a = flat.reshape(-1, ncol)
    xyz, refl = a[:, :3].astype(np.float32), a[:, 3].astype(np.float32)
    keep = np.ones(len(a), bool)
    zero = refl == 0
    if zero.sum() >= 10:
        u, inv, cnt = np.unique(xyz[zero], axis=0, return_inverse=True, return_counts=True)
        k = int(cnt.argmax())
        if cnt[k] >= 10 and cnt[k] > 0.01 * len(a):
            idx = np.flatnonzero(zero)[inv.reshape(-1) == k]
            keep[idx] = False
    scan = _make_scan(xyz[keep], refl[keep], np.zeros(int(keep.sum())), 0.0, {})
    scan.dropped += int((~keep).sum())
    return scan


def read_las(path) -> Scan:
    """LAS/LAZ through laspy (LAZ needs lazrs). (0,0,0) no-return points (within
    0.1 mm of the origin, as the scaled integers rarely give exact 0) are dropped and counted."""
    import laspy

    p = Path(path)
    try:
        las = laspy.read(p)
    except Exception as exc:
        msg = one_line(exc) or type(exc).__name__
        raise InputError(f"cannot read {p.name} as LAS/LAZ: {msg}") from None
    xyz = np.stack([np.asarray(las.x), np.asarray(las.y), np.asarray(las.z)], axis=1)
    # exact zeros come back as offset + scale * X, a few 1e-8 m off 0: allow 0.1 mm
    no_return = (np.abs(xyz) < 1e-4).all(axis=1)
    inten = np.asarray(las.intensity, dtype=np.float32)
    time = np.asarray(las.gps_time, np.float64) if "gps_time" in las.point_format.dimension_names \
        else np.zeros(len(xyz))
    keep = ~no_return
    stamp = float(time[keep].min()) if keep.any() else 0.0
    scan = _make_scan(xyz[keep].astype(np.float32), inten[keep], time[keep], stamp, {})
    scan.dropped += int(no_return.sum())
    return scan
