"""Property tests and fuzz targets (hypothesis, seeded; `pytest --fuzz` for the long profile).

The projections, the point-file readers and the bag reader, on generated and on mutated input:
no exception but our documented ones (ValueError from the projections, InputError from the
readers), and every output finite and inside its documented range.
"""

import numpy as np
import pytest
from hypothesis import assume, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from superlidar.errors import InputError
from superlidar.io import read_scans, write_scans
from superlidar.io.pointfiles import read_point_file
from superlidar.projection import MIN_RANGE, PanoramicProjection, VirtualCameraRig
from superlidar.scan import Scan

PANO = PanoramicProjection(width=64, height=16)
RIG = VirtualCameraRig(width=32, height=16)

# coordinates from the blind zone to far beyond any sensor, with exact zeros and subnormals
coord = st.one_of(st.floats(-1e6, 1e6, allow_nan=False, width=32),
                  st.sampled_from([0.0, 5e-46, -5e-46, 1e-30, 0.05, 0.0999, 0.1, 3e38, -3e38]))
clouds = st.integers(0, 60).flatmap(lambda n: st.tuples(
    hnp.arrays(np.float64, (n, 3), elements=coord),
    hnp.arrays(np.float32, (n,), elements=st.floats(0, 255, width=32))))


def _check_image(p, xyz, inten):
    """Documented ranges, and the z-buffer: the winner is a real point, the nearest of its pixel."""
    assert p.intensity.dtype == np.float32 and p.depth.dtype == np.float32
    assert np.isfinite(p.intensity).all() and np.isfinite(p.depth).all()
    assert ((p.intensity >= 0) & (p.intensity <= 1)).all()
    hit = p.index >= 0
    assert (p.depth[~hit] == 0).all() and (p.intensity[~hit] == 0).all()
    assert (p.depth[hit] >= np.float32(MIN_RANGE)).all()
    win = p.index[hit]
    rng = np.linalg.norm(xyz, axis=1)
    np.testing.assert_array_equal(p.depth[hit], rng[win].astype(np.float32))
    np.testing.assert_array_equal(p.intensity[hit], inten[win] / np.float32(255))


@given(clouds)
def test_panorama_property(cloud):
    xyz, inten = cloud
    p = PANO.project(xyz, inten)
    _check_image(p, xyz, inten)
    # every point in the image at a valid range is no nearer than its pixel's winner
    rng = np.linalg.norm(xyz, axis=1)
    row, col = PANO.pixel_coords(xyz)
    r, c = np.floor(row).astype(np.int64), np.floor(col).astype(np.int64)
    ok = (rng >= MIN_RANGE) & (rng < 3e38) & (r >= 0) & (r < PANO.height) & (c >= 0) & (c < PANO.width)
    assert (p.depth[r[ok], c[ok]] <= rng[ok].astype(np.float32)).all()
    assert (p.index[r[ok], c[ok]] >= 0).all()


@given(clouds, st.floats(-60, 60))
def test_views_property(cloud, pitch):
    xyz, inten = cloud
    rig = VirtualCameraRig(width=32, height=16, pitch_deg=pitch)
    views = rig.project(xyz, inten)
    assert set(views) == {"front", "left", "back", "right"}
    for p in views.values():
        _check_image(p, xyz, inten)


bad_values = st.sampled_from([np.nan, np.inf, -np.inf])


@given(st.integers(1, 20), st.integers(0, 19), bad_values, st.sampled_from(["xyz", "intensity"]))
def test_projections_refuse_non_finite(n, at, bad, where):
    assume(at < n)
    xyz = np.tile([[5.0, 1.0, 1.0]], (n, 1))
    inten = np.full(n, 9.0, np.float32)
    if where == "xyz":
        xyz[at, at % 3] = bad
    else:
        inten[at] = bad
    for project in (PANO.project, RIG.project):
        with pytest.raises(ValueError, match="non-finite" if where == "xyz" else "0..255"):
            project(xyz, inten)


@given(hnp.array_shapes(min_dims=1, max_dims=3, max_side=7))
def test_projections_refuse_wrong_shapes(shape):
    assume(not (len(shape) == 2 and shape[1] == 3))
    a = np.ones(shape)
    for project in (PANO.project, RIG.project):
        with pytest.raises(ValueError, match=r"\(N, 3\)"):
            project(a, None)


@given(st.floats(allow_nan=False, allow_infinity=False).filter(lambda v: not 0 <= v <= 255))
def test_projections_refuse_intensity_outside_0_255(v):
    for project in (PANO.project, RIG.project):
        with pytest.raises(ValueError, match="0..255"):
            project(np.array([[5.0, 0.5, 0.5]]), np.array([v]))


# --------------------------------------------------------------------------- point files

def _pcd(kind: str, pts: np.ndarray) -> bytes:
    from superlidar.io.pointfiles import lzf_decompress  # noqa: F401  (the reader's codec)

    n = len(pts)
    head = ("# .PCD v0.7\nVERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\n"
            f"COUNT 1 1 1 1\nWIDTH {n}\nHEIGHT 1\nVIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\n"
            f"DATA {kind}\n").encode()
    if kind == "ascii":
        return head + "".join(" ".join(f"{v:.4f}" for v in p) + "\n" for p in pts).encode()
    if kind == "binary":
        return head + pts.astype("<f4").tobytes()
    body = np.ascontiguousarray(pts.astype("<f4").T).tobytes()   # column-major, as literals
    lits = b"".join(bytes([len(body[i:i + 32]) - 1]) + body[i:i + 32]
                    for i in range(0, len(body), 32))
    return head + np.array([len(lits), len(body)], "<u4").tobytes() + lits


def _csv(pts):
    return "".join(f"{p[0]:.3f},{p[1]:.3f},{p[2]:.3f},{int(p[3])}\n" for p in pts).encode()


SEED_PTS = np.c_[np.random.default_rng(0).uniform(-20, 20, (12, 3)),
                 np.random.default_rng(1).integers(0, 256, 12)].astype(np.float32)
POINT_FILES = {"a.pcd": _pcd("ascii", SEED_PTS), "b.pcd": _pcd("binary", SEED_PTS),
               "c.pcd": _pcd("binary_compressed", SEED_PTS), "d.csv": _csv(SEED_PTS),
               "e.bin": np.c_[SEED_PTS[:, :3], SEED_PTS[:, 3:] / 255].astype("<f4").tobytes()}

mutation = st.lists(st.tuples(st.sampled_from(["flip", "cut", "insert", "digit"]),
                              st.floats(0, 1, exclude_max=True), st.integers(0, 255)),
                    min_size=1, max_size=4)


def _mutate(data: bytes, ops) -> bytes:
    b = bytearray(data)
    for op, where, val in ops:
        if not b:
            break
        i = int(where * len(b))
        if op == "flip":
            b[i] ^= val or 1
        elif op == "cut":
            del b[i:]
        elif op == "insert":
            b[i:i] = bytes([val]) * (1 + val % 7)
        else:   # a digit of a header number, the kind of change a careless edit makes
            b[i] = ord("0") + val % 10
    return bytes(b)


def _check_scan(s: Scan, raw_0_255: bool):
    assert s.xyz.dtype == np.float32 and s.xyz.shape == (len(s), 3)
    assert np.isfinite(s.xyz).all() and np.isfinite(s.intensity).all()
    assert np.isfinite(s.time).all() and np.isfinite(s.stamp)
    assert (np.einsum("ij,ij->i", s.xyz, s.xyz) > 0).all() and s.dropped >= 0
    if raw_0_255:
        assert ((s.intensity >= 0) & (s.intensity <= 255)).all()


@pytest.mark.parametrize("name", sorted(POINT_FILES))
def test_point_files_unmutated_read_back(tmp_path, name):
    (tmp_path / name).write_bytes(POINT_FILES[name])
    s = read_point_file(tmp_path / name)
    np.testing.assert_allclose(s.xyz, SEED_PTS[:, :3], atol=1e-3 if name.endswith("csv") else 1e-4)
    np.testing.assert_allclose(s.intensity, SEED_PTS[:, 3], atol=1e-3)


@pytest.mark.parametrize("name", sorted(POINT_FILES))
@given(ops=mutation)
def test_point_file_fuzz(tmp_path, name, ops):
    path = tmp_path / name
    path.write_bytes(_mutate(POINT_FILES[name], ops))
    try:
        s = read_point_file(path)
    except InputError as exc:
        assert "\n" not in str(exc)
        return
    _check_scan(s, raw_0_255=name.endswith(".bin"))


# --------------------------------------------------------------------------- bags

def _sweeps(n=3, pts=40):
    rng = np.random.default_rng(2)
    return [Scan(rng.uniform(-9, 9, (pts, 3)), rng.integers(0, 256, pts), 10 + 0.1 * i
                 + np.linspace(0, 0.09, pts), 10 + 0.1 * i) for i in range(n)]


BAG_KINDS = {"ros1.bag": dict(ros=1), "ros2_mcap": dict(ros=2, storage="mcap"),
             "ros2_sqlite": dict(ros=2, storage="sqlite3"),
             "pc2_mcap": dict(ros=2, storage="mcap", msg="pointcloud2")}


def _bag_files(root, name):
    """``{relative path: bytes}`` of a bag (a file or a ROS2 folder)."""
    path = root / name
    files = [path] if path.is_file() else sorted(p for p in path.iterdir())
    return {str(p.relative_to(root)): p.read_bytes() for p in files}


@pytest.fixture(scope="module")
def bag_bytes(tmp_path_factory):
    root = tmp_path_factory.mktemp("fuzzbags")
    return {name: _bag_files(root, write_scans(root / name, _sweeps(), **kw).name)
            for name, kw in BAG_KINDS.items()}


@pytest.mark.parametrize("name", sorted(BAG_KINDS))
@settings(max_examples=max(20, settings().max_examples // 4))
@given(ops=mutation, which=st.integers(0, 5))
def test_bag_fuzz(tmp_path_factory, bag_bytes, name, ops, which):
    files = bag_bytes[name]
    root = tmp_path_factory.mktemp("case")
    targets = sorted(files)
    hit = targets[which % len(targets)]
    for rel, data in files.items():
        (root / rel).parent.mkdir(parents=True, exist_ok=True)
        (root / rel).write_bytes(_mutate(data, ops) if rel == hit else data)
    try:
        scans = list(read_scans(root / name))
    except InputError as exc:
        assert "\n" not in str(exc)
        return
    for s in scans:
        _check_scan(s, raw_0_255=not name.startswith("pc2"))
