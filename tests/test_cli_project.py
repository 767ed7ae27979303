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
    assert main(["project", str(bag), "--frames", "5", "--fuse", "static", "--mode", mode,
                 "--out", str(out)]) == 0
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


def run_cli(*args):
    return subprocess.run([sys.executable, "-m", "superlidar.cli", *args], capture_output=True, text=True)


def test_bad_inputs_give_one_line_and_exit_2(bag, tmp_path):
    garbage = tmp_path / "garbage"
    garbage.mkdir()
    (garbage / "metadata.yaml").write_bytes(np.random.default_rng(0).bytes(300))
    (garbage / "x.mcap").write_bytes(np.random.default_rng(1).bytes(3000))
    cases = [[str(tmp_path / "missing.bag")], [str(garbage)], [str(bag), "--topic", "/nope"],
             [str(bag), "--frames", "50"]]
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
