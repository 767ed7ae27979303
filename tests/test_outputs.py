"""The output policy (superlidar.io.atomic) and the core's refusals (issue 41), as a library."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from superlidar.errors import InputError
from superlidar.io import atomic
from superlidar.io.atomic import (atomic_path, check_outputs, clean_stale, clean_stale_tree,
                                  dumps_json, native_path, save_npz, tmp_name, write_json,
                                  write_png)
from superlidar.io.pointfiles import read_point_file
from superlidar.projection import MIN_RANGE, PanoramicProjection, VirtualCameraRig


def folder_with(path, files=("a.txt",)):
    path.mkdir(parents=True)
    for f in files:
        (path / f).write_text("precious")
    return path


def dead_pid() -> int:
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    return p.pid


def litter(folder):
    return sorted(p.name for p in folder.iterdir() if ".sl" in p.name)


# --------------------------------------------------------------------------- check_outputs

def test_existing_outputs_refused_unless_overwrite(tmp_path):
    d = folder_with(tmp_path / "out")
    f = tmp_path / "r.json"
    f.write_text("{}")
    for opt, (p, kind) in {"--out": (d, "dir"), "--json": (f, "file")}.items():
        with pytest.raises(InputError, match=f"{opt} .* exists; pass --overwrite"):
            check_outputs({opt: (p, kind)})
        check_outputs({opt: (p, kind)}, overwrite=True)
    (tmp_path / "empty").mkdir()
    check_outputs({"--out": (tmp_path / "empty", "dir")})     # an empty folder holds nothing
    check_outputs({"--out": (d, "resume")})                    # a resumable build resumes
    assert (d / "a.txt").read_text() == "precious" and f.read_text() == "{}"


def test_kind_mismatch_refused_even_with_overwrite(tmp_path):
    d = folder_with(tmp_path / "dir")
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(InputError, match="is a folder; name a file"):
        check_outputs({"--out": (d, "file")}, overwrite=True)
    with pytest.raises(InputError, match="is a file; name a folder"):
        check_outputs({"--out": (f, "dir")}, overwrite=True)
    with pytest.raises(InputError, match="is a file; name a folder"):
        check_outputs({"--out": (f, "resume")})


def test_outputs_on_inputs_refused(tmp_path):
    bag = folder_with(tmp_path / "bag", ["metadata.yaml"])
    for out, words in [(bag, "is the input"), (bag / "sub", "inside the input"),
                       (tmp_path, "holds the input")]:
        with pytest.raises(InputError, match=words):
            check_outputs({"--out": (out, "dir")}, inputs=[bag], overwrite=True)
    link = tmp_path / "link"
    link.symlink_to(bag)
    with pytest.raises(InputError, match="is the input"):
        check_outputs({"--out": (link, "dir")}, inputs=[bag], overwrite=True)


def test_outputs_on_each_other_refused(tmp_path):
    for a, b in [(tmp_path / "D", tmp_path / "D"), (tmp_path / "D", tmp_path / "D" / "x.rrd")]:
        with pytest.raises(InputError, match="--rrd .* and --out .* same path or one is inside"):
            check_outputs({"--out": (a, "dir"), "--rrd": (b, "file")})


def test_unwritable_places_refused(tmp_path):
    f = tmp_path / "f"
    f.write_text("x")
    cases = [(f / "out", "is not a folder"), (f / "deeper" / "out", "is not a folder"),
             ("/proc/out", "cannot write in /proc"), (tmp_path / ("n" * 300), "longer than")]
    for path, words in cases:
        with pytest.raises(InputError, match=words) as err:
            check_outputs({"--out": (path, "dir")})
        assert "\n" not in str(err.value)
    assert litter(tmp_path) == []
    check_outputs({"--out": (tmp_path / "new" / "deep" / "out", "dir")})  # parents are created later
    assert not (tmp_path / "new").exists()


def test_non_utf8_and_spaces_work_or_are_refused_clearly(tmp_path):
    odd = tmp_path / os.fsdecode(b"caf\xe9 out")
    check_outputs({"--out": (odd, "dir")})
    save_npz(odd / "a.npz", x=np.arange(3))
    write_png(odd / "p.png", np.full((4, 5), 7, np.uint16))
    write_json(odd / "j.json", {"path": odd})
    assert sorted(os.listdir(os.fsencode(odd))) == [b"a.npz", b"j.json", b"p.png"]
    import cv2

    png = np.frombuffer((odd / "p.png").read_bytes(), np.uint8)
    assert (cv2.imdecode(png, cv2.IMREAD_UNCHANGED) == 7).all()
    with pytest.raises(InputError, match="UTF-8 paths only"):
        check_outputs({"--rrd": (odd / "r.rrd", "native")})
    with pytest.raises(InputError, match="UTF-8 paths only"):
        native_path(odd / "r.rrd", "--rrd")


# --------------------------------------------------------------------------- atomic_path

def test_folder_never_replaced_without_overwrite(tmp_path):
    d = folder_with(tmp_path / "out")
    with pytest.raises(InputError, match="exists; pass --overwrite"):
        with atomic_path(d, suffix="") as tmp:
            folder_with(tmp, ["new.txt"])
    assert sorted(os.listdir(d)) == ["a.txt"] and litter(tmp_path) == []
    with atomic_path(d, suffix="", overwrite=True) as tmp:
        folder_with(tmp, ["new.txt"])
        assert (d / "a.txt").exists()            # the old one stays until the new is whole
    assert sorted(os.listdir(d)) == ["new.txt"] and litter(tmp_path) == []


def test_replace_without_exchange_keeps_old_until_complete(tmp_path, monkeypatch):
    monkeypatch.setattr(atomic, "_exchange", lambda a, b: False)   # a file system without it
    d = folder_with(tmp_path / "out")
    with atomic_path(d, suffix="", overwrite=True) as tmp:
        folder_with(tmp, ["new.txt"])
    assert sorted(os.listdir(d)) == ["new.txt"] and litter(tmp_path) == []


def test_file_and_folder_never_replace_each_other(tmp_path):
    d = folder_with(tmp_path / "d")
    with pytest.raises(InputError, match="is a folder; not replaced by a file"):
        with atomic_path(d, overwrite=True) as tmp:
            tmp.write_text("{}")
    f = tmp_path / "f.json"
    f.write_text("old")
    with pytest.raises(InputError, match="is a file; not replaced by a folder"):
        with atomic_path(f, suffix="", overwrite=True) as tmp:
            tmp.mkdir()
    assert (d / "a.txt").read_text() == "precious" and f.read_text() == "old"
    assert litter(tmp_path) == []


def test_failed_block_leaves_nothing(tmp_path):
    with pytest.raises(RuntimeError):
        with atomic_path(tmp_path / "out", suffix="") as tmp:
            folder_with(tmp, ["half.npz"])
            raise RuntimeError("killed half way")
    assert os.listdir(tmp_path) == []


def test_stale_temporaries_of_dead_runs_cleaned_live_ones_kept(tmp_path):
    target = tmp_path / "frames"
    pid = dead_pid()
    dead = [tmp_path / f".frames.sl{pid}-0123abcd.tmp", tmp_path / f".frames.sl{pid}-89abcdef.tmp.npz"]
    folder_with(dead[0], ["frame_000001.npz"])
    dead[1].write_bytes(b"half")
    live = tmp_path / f".frames.sl{os.getppid()}-00000000.tmp"      # our parent is running
    other = tmp_path / f".other.sl{pid}-00000000.tmp"                # another target's
    mine = tmp_path / ".frames.0a1b2c3d.tmp"                         # not our naming
    for p in (live, other, mine):
        p.write_text("keep")
    check_outputs({"--out": (target, "dir")})
    assert sorted(os.listdir(tmp_path)) == sorted(p.name for p in (live, other, mine))
    assert clean_stale(target) == 0


def test_set_aside_folder_of_a_killed_replace_comes_back(tmp_path):
    target = tmp_path / "out"
    aside = tmp_path / f".out.sl{dead_pid()}-0123abcd.old"
    folder_with(aside, ["a.txt"])
    assert clean_stale(target) == 1
    assert (target / "a.txt").read_text() == "precious" and litter(tmp_path) == []


def test_stale_temporaries_inside_a_resumable_folder(tmp_path):
    ds = folder_with(tmp_path / "ds", ["manifest.json"])
    (ds / "samples").mkdir()
    half = ds / "samples" / f".s1.npz.sl{dead_pid()}-0123abcd.tmp.npz"
    half.write_bytes(b"half")
    check_outputs({"--out": (ds, "resume")})
    assert not half.exists() and (ds / "manifest.json").exists()
    assert clean_stale_tree(ds) == 0


def test_temporary_names_fit_long_targets(tmp_path):
    long = tmp_path / ("x" * 250)
    name = tmp_name(long, suffix=".npz").name
    assert len(os.fsencode(name)) <= 255 and name.startswith(".xxx")
    save_npz(long, a=np.zeros(2))
    assert np.load(long)["a"].tolist() == [0, 0]


# --------------------------------------------------------------------------- strict JSON

def test_json_is_strict(tmp_path):
    obj = {"ate": float("nan"), "rows": [np.float32("inf"), np.float64(2.5), np.int64(3)],
           "arr": np.array([1.0, np.nan])}
    text = dumps_json(obj)
    assert "NaN" not in text and "Infinity" not in text

    def refuse(c):
        raise ValueError(c)

    assert json.loads(text, parse_constant=refuse) == {"ate": None, "rows": [None, 2.5, 3],
                                                       "arr": [1.0, None]}
    write_json(tmp_path / "s.json", obj)
    assert json.loads((tmp_path / "s.json").read_text(), parse_constant=refuse)["ate"] is None


# --------------------------------------------------------------------------- the core

def test_projections_refuse_bad_arrays():
    pano, rig = PanoramicProjection(), VirtualCameraRig()
    xyz = np.array([[5.0, 0.0, 1.0]] * 4)
    cases = [(np.ones((6, 2)), None, r"\(N, 3\)"), (np.ones((5, 4)), None, r"\(N, 3\)"),
             (xyz, np.array([1.0, np.nan, 2.0, 3.0]), "0..255"),
             (xyz, np.array([1.0, 256.0, 2.0, 3.0]), "0..255"),
             (xyz, np.array([1.0, -1.0, 2.0, 3.0]), "0..255"),
             (xyz, np.ones(3), r"shape \(4,\)"),
             (np.array([[np.inf, 0.0, 0.0]]), None, "non-finite"),
             (np.array([[np.nan, 1.0, 0.0]]), None, "non-finite")]
    for pts, inten, words in cases:
        for project in (pano.project, rig.project):
            with pytest.raises(ValueError, match=words):
                project(pts, inten)


def test_blind_zone_point_hides_nothing():
    """A point at 5e-46 m passed `range > 0`, stored depth 0 and won its pixel over a real
    point 5 m away; nearer than MIN_RANGE is now no return."""
    assert MIN_RANGE == 0.1
    real = np.array([5.0, 0.0, 0.5])
    for tiny in (5e-46, 1e-9, 0.0999):
        xyz = np.array([real / np.linalg.norm(real) * tiny, real])
        p = PanoramicProjection().project(xyz, np.array([200.0, 40.0]))
        hit = p.index >= 0
        assert hit.sum() == 1 and p.index[hit].tolist() == [1]
        assert p.depth[hit][0] == pytest.approx(np.linalg.norm(real), rel=1e-6)
        assert p.intensity[hit][0] == pytest.approx(40 / 255)
        v = VirtualCameraRig().project(xyz, np.array([200.0, 40.0]))["front"]
        assert v.index[v.index >= 0].tolist() == [1]
    p = PanoramicProjection().project(np.array([[0.1, 0.0, 0.0]]), np.array([9.0]))
    assert (p.index >= 0).sum() == 1                          # 0.1 m itself is a return


def test_projection_parameters_checked():
    for kw in (dict(pitch_deg=float("nan")), dict(hfov_deg=0.0), dict(hfov_deg=float("inf")),
               dict(width=0), dict(fov_up_deg=-10.0)):
        with pytest.raises(ValueError):
            VirtualCameraRig(**kw)
    for kw in (dict(max_range=float("nan")), dict(height=-1), dict(fov_down_deg=float("nan"))):
        with pytest.raises(ValueError):
            PanoramicProjection(**kw)


def _pcd(points: int, stored: int) -> bytes:
    head = ("VERSION 0.7\nFIELDS x y z intensity\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
            f"WIDTH {points}\nHEIGHT 1\nPOINTS {points}\nDATA binary\n").encode()
    return head + np.random.default_rng(0).uniform(1, 9, (stored, 4)).astype("<f4").tobytes()


def test_pcd_header_count_checked_against_data(tmp_path):
    (tmp_path / "few.pcd").write_bytes(_pcd(10, 2000))
    with pytest.raises(InputError, match="longer than its header says .*10 points"):
        read_point_file(tmp_path / "few.pcd")
    (tmp_path / "ok.pcd").write_bytes(_pcd(2000, 2000))
    assert len(read_point_file(tmp_path / "ok.pcd")) == 2000
    text = b"VERSION 0.7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nPOINTS 1\nDATA ascii\n1 2 3\n4 5 6\n"
    (tmp_path / "a.pcd").write_bytes(text)
    with pytest.raises(InputError, match="6 values, the header's 1 points"):
        read_point_file(tmp_path / "a.pcd")


def test_livox_csv_rows_of_different_lengths_refused(tmp_path):
    # 5 + 3 values = 8 = two rows of 4: the old reader realigned them into wrong points
    (tmp_path / "p.csv").write_text("1,2,3,40,9\n5,6,7\n")
    with pytest.raises(InputError, match="rows of different lengths"):
        read_point_file(tmp_path / "p.csv")
    (tmp_path / "q.csv").write_text("1,2,3,40,\n5,6,7,80,\n")   # trailing commas are fine
    assert read_point_file(tmp_path / "q.csv").intensity.tolist() == [40, 80]


def test_failed_first_build_leaves_no_folder_a_resumed_one_keeps_its_work(tmp_path):
    from superlidar.io.atomic import resumable_build

    @resumable_build()
    def build(out, fail_after_piece: bool):
        (out / ".progress").mkdir(parents=True, exist_ok=True)
        (out / ".progress" / "config.json").write_text("{}")
        if fail_after_piece:
            (out / ".progress" / "stop00.json").write_text("{}")
        raise InputError("no stationary span")

    with pytest.raises(InputError):
        build(tmp_path / "ds", False)
    assert not (tmp_path / "ds").exists()                 # was: .progress/config.json left
    with pytest.raises(InputError):
        build(tmp_path / "ds", True)
    assert (tmp_path / "ds" / ".progress" / "stop00.json").exists()   # complete work is kept
    with pytest.raises(InputError):
        build(tmp_path / "ds", False)                     # a resumed folder is never removed
    assert (tmp_path / "ds" / ".progress" / "stop00.json").exists()
