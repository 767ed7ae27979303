"""Point files: hand-written PCD/KITTI/CSV/LAS files and every real file in shared/data/real."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from superlidar.errors import InputError
from superlidar.io import read_point_file
from superlidar.io.pointfiles import lzf_decompress

REAL = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real"

PTS = np.array([[1.0, 2.0, 3.0, 10.0], [-1.5, 0.5, 0.25, 200.0], [0.0, 0.0, 0.0, 5.0],
                [4.0, np.nan, 1.0, 7.0], [7.0, 8.0, 9.0, 0.0]], np.float32)
KEEP = [0, 1, 4]  # zero-range and NaN rows are dropped


def pcd_header(kind, n, fields="x y z intensity", size="4 4 4 4", typ="F F F F"):
    return (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\n"
            f"SIZE {size}\nTYPE {typ}\nCOUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\n"
            f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {kind}\n").encode()


def lzf_compress_greedy(data: bytes) -> bytes:
    """A simple, slow LZF encoder written independently of the decoder under test."""
    out, lit, i = bytearray(), bytearray(), 0

    def flush():
        while lit:
            chunk = lit[:32]
            out.append(len(chunk) - 1)
            out.extend(chunk)
            del lit[:32]
    while i < len(data):
        best_len, best_dist = 0, 0
        for dist in range(1, min(i, 8192) + 1):
            length = 0
            while (length < 264 and i + length < len(data)
                   and data[i + length - dist] == data[i + length]):
                length += 1
            if length > best_len:
                best_len, best_dist = length, dist
        if best_len >= 3:
            flush()
            L, d = best_len - 2, best_dist - 1
            if L < 7:
                out.append((L << 5) | (d >> 8))
            else:
                out.append((7 << 5) | (d >> 8))
                out.append(L - 7)
            out.append(d & 0xFF)
            i += best_len
        else:
            lit.append(data[i])
            i += 1
    flush()
    return bytes(out)


def test_lzf_hand_tokens_with_overlapping_reference():
    # literal "abc", then a 9-byte back reference at distance 3 (overlapping) -> "abc" * 4
    assert lzf_decompress(b"\x02abc\xe0\x00\x02", 12) == b"abcabcabcabc"
    # a short reference: length 3 ((1 << 5) -> 1 + 2) at distance 1 after "z" -> "zzzz"
    assert lzf_decompress(b"\x00z\x20\x00", 4) == b"zzzz"
    with pytest.raises(ValueError):
        lzf_decompress(b"\x02abc\xe0\x00\x09", 12)  # reference before the start


@pytest.mark.parametrize("kind", ["ascii", "binary", "binary_compressed"])
def test_pcd_modes(tmp_path, kind):
    n = len(PTS)
    if kind == "ascii":
        body = "\n".join(" ".join("nan" if np.isnan(v) else repr(float(v)) for v in row)
                         for row in PTS).encode() + b"\n"
    elif kind == "binary":
        body = PTS.astype("<f4").tobytes()
    else:
        columns = np.ascontiguousarray(PTS.T).astype("<f4").tobytes()  # field after field
        comp = lzf_compress_greedy(columns)
        body = np.array([len(comp), len(columns)], "<u4").tobytes() + comp
    path = tmp_path / f"{kind}.pcd"
    path.write_bytes(pcd_header(kind, n) + body)
    s = read_point_file(path)
    np.testing.assert_array_equal(s.xyz, PTS[KEEP, :3])
    np.testing.assert_array_equal(s.intensity, PTS[KEEP, 3])
    assert s.dropped == 2


def test_pcd_reflectivity_uint16_with_padding_field(tmp_path):
    dt = np.dtype([("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("_", "u1"),
                   ("reflectivity", "<u2")])
    a = np.zeros(2, dt)
    a["x"], a["y"], a["z"], a["reflectivity"] = [1, 2], [3, 4], [5, 6], [300, 9]
    head = pcd_header("binary", 2).replace(b"FIELDS x y z intensity", b"FIELDS x y z _ reflectivity")
    head = head.replace(b"SIZE 4 4 4 4", b"SIZE 4 4 4 1 2").replace(b"TYPE F F F F", b"TYPE F F F U U")
    head = head.replace(b"COUNT 1 1 1 1", b"COUNT 1 1 1 1 1")
    (tmp_path / "r.pcd").write_bytes(head + a.tobytes())
    s = read_point_file(tmp_path / "r.pcd")
    np.testing.assert_array_equal(s.xyz, [[1, 3, 5], [2, 4, 6]])
    np.testing.assert_array_equal(s.intensity, [300, 9])


def test_kitti_bin_reflectance_scaled(tmp_path):
    rec = np.array([[1, 2, 3, 0.5], [0, 0, 0, 0.2], [4, 5, 6, 1.0]], "<f4")
    rec.tofile(tmp_path / "k.bin")
    s = read_point_file(tmp_path / "k.bin")
    np.testing.assert_array_equal(s.intensity, [127.5, 255.0])
    assert s.dropped == 1
    (tmp_path / "odd.bin").write_bytes(b"\0" * 17)
    with pytest.raises(InputError, match="16-byte"):
        read_point_file(tmp_path / "odd.bin")


def test_livox_csv_trailing_comma_and_placeholder(tmp_path):
    rows = ["1.0,2.0,3.0,10.0,", "4.0,5.0,6.0,150.0,"] + ["-0.089,0.433,0.15,0.0,"] * 20
    (tmp_path / "f.csv").write_text("\n".join(rows) + "\n")
    s = read_point_file(tmp_path / "f.csv")
    np.testing.assert_array_equal(s.xyz, [[1, 2, 3], [4, 5, 6]])
    np.testing.assert_array_equal(s.intensity, [10, 150])
    assert s.dropped == 20


def test_las_zero_points_dropped(tmp_path):
    import laspy

    las = laspy.LasData(laspy.LasHeader(point_format=3, version="1.2"))
    las.header.scales = [0.001, 0.001, 0.001]
    las.header.offsets = [0.0, 0.0, 0.0]
    las.x = np.array([1.0, 0.0, 2.5, 0.0])
    las.y = np.array([2.0, 0.0, -1.0, 0.0])
    las.z = np.array([0.5, 0.0, 0.25, 0.0])
    las.intensity = np.array([17, 0, 99, 0], np.uint16)
    las.write(tmp_path / "p.las")
    s = read_point_file(tmp_path / "p.las")
    np.testing.assert_allclose(s.xyz, [[1, 2, 0.5], [2.5, -1, 0.25]], atol=1e-6)
    np.testing.assert_array_equal(s.intensity, [17, 99])
    assert s.dropped == 2


def test_bad_point_files(tmp_path):
    good = pcd_header("binary", 5) + PTS.tobytes()
    (tmp_path / "cut.pcd").write_bytes(good[: len(good) - 30])
    (tmp_path / "junk.pcd").write_bytes(np.random.default_rng(0).bytes(500))
    (tmp_path / "junk.laz").write_bytes(np.random.default_rng(1).bytes(500))
    (tmp_path / "pts.xyz").write_text("1 2 3\n")
    (tmp_path / "words.csv").write_text("a,b,c,d\n")
    comp = pcd_header("binary_compressed", 5) + np.array([10, 80], "<u4").tobytes() + b"\x1f" * 10
    (tmp_path / "badlzf.pcd").write_bytes(comp)
    for name, words in [("cut.pcd", "truncated"), ("junk.pcd", "not a PCD"),
                        ("junk.laz", "cannot read"), ("pts.xyz", "unknown point-file type"),
                        ("words.csv", "header"), ("badlzf.pcd", "cannot read"),
                        ("missing.pcd", "no such point file")]:
        with pytest.raises(InputError, match=words) as err:
            read_point_file(tmp_path / name)
        assert "\n" not in str(err.value)


# every real point file, with the counts its PROVENANCE.md gives: (path, points kept, dropped)
REAL_FILES = [
    ("g3reg_livox_horizon_pair/source.pcd", 41657, 0, "41,657"),
    ("g3reg_livox_horizon_pair/target.pcd", 39783, 0, "39,783"),
    ("mlcc_mid100_static/scene2_lidar1_pose10.pcd", 240887, 0, "240,887"),
    ("mlcc_mid100_static/scene2_lidar2_pose12.pcd", 246427, 0, "246,427"),
    ("mlcc_mid100_static/scene2_lidar2_pose13.pcd", 253311, 0, "253,311"),
    ("overlapnet_kitti/scans/000000.bin", 124668, 0, "124,668"),
    ("overlapnet_kitti/scans/000001.bin", 124605, 0, "124,605"),
    ("livox_detection_frame/test_data.csv", 14068, 6832, "14,068"),
    ("catchmentsci_mid40/test.laz", 5353, 4647, "5,353"),
]


@pytest.mark.skipif(not REAL.is_dir(), reason="shared/data/real not beside the checkout")
@pytest.mark.parametrize("rel,kept,dropped,text", REAL_FILES, ids=[r[0] for r in REAL_FILES])
def test_real_files_load_with_provenance_counts(rel, kept, dropped, text):
    path = REAL / rel
    assert text in (REAL / rel.split("/")[0] / "PROVENANCE.md").read_text()
    s = read_point_file(path)
    assert (len(s), s.dropped) == (kept, dropped)
    assert np.isfinite(s.xyz).all()
    if "mlcc" in rel:
        assert (s.intensity == 0).all()  # PROVENANCE: intensity is 0 for every point
    elif "kitti" in rel:
        assert 0 <= s.intensity.min() and s.intensity.max() == pytest.approx(0.99 * 255)
    elif "g3reg" in rel:
        assert s.intensity.min() >= 0 and s.intensity.max() <= 255
        np.testing.assert_array_equal(s.intensity, np.round(s.intensity))
    elif "detection" in rel:
        assert s.intensity.max() == 164  # PROVENANCE: reflectivity 0-164
    elif "laz" in rel:
        assert (s.intensity.min(), s.intensity.max()) == (1, 165)
        assert s.xyz[:, 0].min() == pytest.approx(3.0, abs=0.05)
        assert s.xyz[:, 0].max() == pytest.approx(60.6, abs=0.05)


@pytest.mark.skipif(not REAL.is_dir(), reason="shared/data/real not beside the checkout")
def test_real_balm_frames():
    """BALM: 16 Ouster frames of 66,705-83,200 points with intensity 1-2955 across them."""
    prov = (REAL / "balm_ouster_os0_realworld" / "PROVENANCE.md").read_text()
    assert "66,705–83,200" in prov and "1–2955" in prov
    files = sorted((REAL / "balm_ouster_os0_realworld").glob("full*.pcd"))
    assert len(files) == 16
    scans = [read_point_file(f) for f in files]
    counts = [len(s) for s in scans]
    assert (min(counts), max(counts)) == (66705, 83200)
    assert min(s.intensity.min() for s in scans) == 1
    assert max(s.intensity.max() for s in scans) == 2955
    assert all(s.dropped == 0 for s in scans)


@pytest.mark.skipif(not REAL.is_dir(), reason="shared/data/real not beside the checkout")
def test_non_point_real_files_refused():
    for rel in ["livox_mid360_pattern_excerpt/mid360_first100rows.csv",
                "livox_scan_patterns_mid40_mid70/mid40.npy"]:
        with pytest.raises(InputError):
            read_point_file(REAL / rel)
