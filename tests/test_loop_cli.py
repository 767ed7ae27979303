"""`superlidar loops` end to end on a small synthetic bag (a textured room driven around twice),
and its bad-input behaviour. Expected values come from the drive's construction: every keyframe
of the second lap revisits the first lap, and the drive is a closed loop."""

from __future__ import annotations

import json

import numpy as np
import pytest

from apps.loop_closure.orb import OrbExtractor
from apps.loop_closure.synthetic import BoxRoom, loop_drive, pose
from apps.loop_closure.vocabulary import Vocabulary, train_vocabulary
from superlidar.cli import main


@pytest.fixture(scope="module")
def drive_bag(tmp_path_factory):
    import cv2

    cv2.setNumThreads(1)
    from superlidar.io import write_scans
    from superlidar.odometry import write_tum

    d = tmp_path_factory.mktemp("loops")
    room = BoxRoom(lo=(-6.0, -4.5, -0.45), hi=(6.0, 4.5, 2.6), seed=9)
    stamps, poses = loop_drive(4.0, 2.5, speed=1.5, laps=2)
    stamps = stamps + 1000.0
    scans = [room.sweep(T, s, 12000, seed=i) for i, (s, T) in enumerate(zip(stamps, poses))]
    bag = d / "room"
    write_scans(bag, scans)
    write_tum(d / "room.gt.tum", stamps, poses)
    ex = OrbExtractor()
    train = [ex.extract(*BoxRoom(seed=200 + k).render(pose(0, 0, 0))).desc for k in range(8)]
    train_vocabulary(train, k=8, depth=3, seed=0).save(d / "voc.npz")
    return d, bag


def test_loops_cli_single_session(drive_bag, capsys):
    d, bag = drive_bag
    out = d / "out"
    code = main(["loops", str(bag), "--method", "ours,isc", "--gt", str(d / "room.gt.tum"),
                 "--out", str(out), "--set", "keyframes.densifier=ip_basic", "--vocabulary", str(d / "voc.npz"),
                 "--set", "detect.exclusion_s=8", "--set", "keyframes.distance=1.5", "--set", "detect.verify_k=4",
                 "--rrd", str(d / "loops.rrd")])
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    assert "ip_basic" in s["densifier"]
    from apps.loop_closure.config import LoopsConfig
    from superlidar.config import load

    ran = load(out / "config.yaml", LoopsConfig)          # the run's record of its config
    assert (ran.keyframes.densifier, ran.keyframes.distance) == ("ip_basic", 1.5)
    assert (ran.detect.exclusion_s, ran.detect.verify_k) == (8.0, 4)
    ours = next(r for r in s["runs"] if r["method"] == "ours")
    # the second lap passes every place of the first: loops must be found, and none wrong
    assert ours["n_revisits"] > 5
    assert ours["tp"] >= 3 and ours["fp"] == 0 and ours["precision"] == 1.0
    assert ours["tp"] + ours["fp"] == ours["detected"]
    assert ours["ate_optimized"] <= ours["ate_odometry"] + 0.05
    for name in ("pr_curve.png", "odometry.tum", "optimized_ours.tum", "loops_ours.csv",
                 "loops_isc.csv", "ground_truth.tum"):
        assert (out / name).stat().st_size > 0
    assert (d / "loops.rrd").stat().st_size > 10_000
    from superlidar.viz import describe

    rec = describe(d / "loops.rrd")       # its layout, the run-level results static, the PR curve
    assert rec["recordings"] == [("superlidar-loops", "loops")] and rec["timeline"] == "frame"
    for e in ("/loops/world/odometry", "/loops/world/ground_truth", "/loops/world/optimized/ours",
              "/loops/world/optimized/isc", "/loops/world/loops/ours/true", "/loops/summary", "/loops/pr_curve"):
        assert rec["static"][e], e
    assert ("3D", "world: odometry, ground truth, optimised paths, loop edges", "loops/world") in rec["views"]
    lines = (out / "loops_ours.csv").read_text().splitlines()
    accepted = [ln.split(",") for ln in lines[1:] if ln.split(",")[5] == "1"]
    assert len(accepted) == ours["detected"]
    assert all(float(a[6]) < 3.0 for a in accepted)
    assert sum(a[7] == "1" for a in accepted) == ours["continued"] >= 1   # loops that continued one
    # written TUM holds one pose per keyframe
    assert len((out / "odometry.tum").read_text().splitlines()) == s["keyframes"]


def test_vocabulary_roundtrip_and_bad_file(drive_bag, tmp_path):
    from superlidar.errors import InputError

    d, _ = drive_bag
    v = Vocabulary.load(d / "voc.npz")
    assert v.words.shape[1] == 32 and v.size == len(v.idf) and np.all(v.idf >= 0)
    bad = tmp_path / "bad.npz"
    np.savez(bad, nodes=np.zeros((10, 8), np.uint8), children=np.full((11, 4), -1),
             word_of=np.arange(10), idf=np.zeros(10, np.float32))
    with pytest.raises(InputError, match="wrong shape"):
        Vocabulary.load(bad)
    np.savez(bad, words=np.zeros((10, 32), np.uint8))          # an old/foreign file
    with pytest.raises(InputError, match="cannot read vocabulary"):
        Vocabulary.load(bad)


def test_loops_cli_bad_input(tmp_path, capsys):
    code = main(["loops", str(tmp_path / "missing_bag"), "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("superlidar: error:")
    assert not (tmp_path / "o").exists()
    code = main(["loops", str(tmp_path), "--method", "nope", "--out", str(tmp_path / "o")])
    assert code == 2
    capsys.readouterr()
    code = main(["loops", str(tmp_path / "missing_bag"), "--set", "verify.yaw_window=-5", "--out", str(tmp_path / "o")])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and err == ["superlidar: error: verify.yaw_window -5.0: expected 0 (off) to pi radians"]


def test_loops_cli_multi_session(drive_bag):
    """A second drive of the same room (other random rays, odometry in its own frame) queried
    against the first only: it is placed in the first's frame through its loops."""
    from superlidar.io import write_scans
    from superlidar.odometry import read_tum, write_tum

    d, bag = drive_bag
    room = BoxRoom(lo=(-6.0, -4.5, -0.45), hi=(6.0, 4.5, 2.6), seed=9)
    stamps, poses = loop_drive(4.0, 2.5, speed=1.5, laps=1)
    stamps = stamps + 5000.0
    scans = [room.sweep(T, s, 12000, seed=10_000 + i) for i, (s, T) in enumerate(zip(stamps, poses))]
    write_scans(d / "room2", scans)
    write_tum(d / "room2.gt.tum", stamps, poses)
    out = d / "out2"
    code = main(["loops", str(bag), str(d / "room2"), "--out", str(out), "--set", "keyframes.densifier=ip_basic",
                 "--vocabulary", str(d / "voc.npz"), "--set", "detect.cross_session_only=true", "--set", "keyframes.distance=1.5",
                 "--set", "detect.verify_k=4"])
    assert code == 0
    s = json.loads((out / "summary.json").read_text())
    ours = s["runs"][0]
    # every keyframe of session 2 revisits session 1 (same path)
    n2 = sum(1 for ln in (out / "loops_ours.csv").read_text().splitlines()[1:])
    assert ours["tp"] >= 3 and ours["fp"] == 0 and ours["tp"] <= ours["n_revisits"] and n2 >= ours["tp"]
    # the optimised second session lands in the first's frame: the joint ATE is small
    assert ours["ate_optimized_joint"] < 0.3
    st, _ = read_tum(out / "optimized_ours.tum")
    assert len(st) == s["keyframes"]


def test_bench_keyframes_are_reused_only_for_the_same_settings(drive_bag, capsys):
    """`bench loops --reuse-keyframes`: the first call builds a drive's keyframes and keeps them
    beside the bag; the second loads the same ones; other keyframe settings get their own file."""
    from evaluation.loops import cached_keyframes, keyframe_cache_path
    from apps.loop_closure.isc import ISC
    from apps.loop_closure.keyframes import KeyframeConfig, build_keyframes
    from superlidar.io import read_scans

    d, bag = drive_bag
    kcfg = KeyframeConfig(distance=1.5, densifier="ip_basic")
    path = keyframe_cache_path(bag, kcfg, ["ours"])
    assert not path.exists()
    built = cached_keyframes(bag, kcfg, ["ours"], {}, reuse=True)
    assert path.is_file() and "reused" not in capsys.readouterr().out
    again = cached_keyframes(bag, kcfg, ["ours"], {}, reuse=True)
    assert "keyframes reused" in capsys.readouterr().out
    assert len(again.keyframes) == len(built.keyframes) > 5
    for a, b in zip(built.keyframes, again.keyframes):
        assert np.array_equal(a.features.desc, b.features.desc) and np.allclose(a.odom_pose, b.odom_pose)
    assert keyframe_cache_path(bag, KeyframeConfig(distance=2.0, densifier="ip_basic"), ["ours"]) != path
    assert keyframe_cache_path(bag, kcfg, ["ours", "isc"]) == path    # one file, its descriptors grow
    with_isc = cached_keyframes(bag, kcfg, ["ours", "isc"], {"isc": ISC()}, reuse=True)
    assert "adding isc" in capsys.readouterr().out and set(with_isc.methods) == {"ours", "isc"}
    # the kept keyframes, their descriptors added from the kept odometry: those of a full build
    full = build_keyframes([list(read_scans(bag))], kcfg, methods=("ours", "isc"),
                           baselines={"isc": ISC()}, odometry_poses=built.odometry, progress=False)
    assert len(full.keyframes) == len(with_isc.keyframes)
    for a, b, c in zip(with_isc.keyframes, full.keyframes, built.keyframes):
        assert np.array_equal(a.descriptors["isc"], b.descriptors["isc"])
        assert np.array_equal(a.features.desc, c.features.desc)
    cached_keyframes(bag, kcfg, ["ours", "isc"], {"isc": ISC()}, reuse=True)
    assert "keyframes reused" in capsys.readouterr().out
    cached_keyframes(bag, kcfg, ["ours"], {}, reuse=True)           # a subset: reused
    assert "keyframes reused" in capsys.readouterr().out
    assert not list(d.glob("*.tmp*"))                      # written under a temporary name, renamed


def test_keyframe_cache_key_follows_the_densifier_weights_and_their_int8_calibration(tmp_path):
    """The model densifier's `auto` precision may run int8 from a calibration beside the
    weights: a new calibration (or none) is another cache file, as new weights are."""
    import shutil

    from evaluation.loops import keyframe_cache_path
    from apps.loop_closure.keyframes import KeyframeConfig
    from densifier.infer import SHIPPED
    from densifier.int8 import calibration_path

    bag = tmp_path / "drive.mcap"
    bag.write_bytes(b"x" * 10)
    w = tmp_path / "pano.pt"
    shutil.copy(SHIPPED["pano"], w)
    kcfg = KeyframeConfig(densifier="model", weights=str(w))
    bare = keyframe_cache_path(bag, kcfg, ["ours"])
    shutil.copy(calibration_path(SHIPPED["pano"]), calibration_path(w))
    calibrated = keyframe_cache_path(bag, kcfg, ["ours"])
    assert calibrated != bare and keyframe_cache_path(bag, kcfg, ["ours"]) == calibrated
    calibration_path(w).write_bytes(b"another calibration")
    assert keyframe_cache_path(bag, kcfg, ["ours"]) not in (bare, calibrated)


def test_candidates_verified_in_parallel_give_the_same_loops(drive_bag):
    """Verifying the candidates two or three at a time on threads, still taken in score order,
    gives the same detections as one by one (the same pairs, inliers and poses)."""
    from apps.loop_closure.detect import DetectConfig, detect_ours
    from apps.loop_closure.keyframes import KeyframeConfig, build_keyframes
    from superlidar.io import read_scans

    d, bag = drive_bag
    ks = build_keyframes([list(read_scans(bag))], KeyframeConfig(distance=1.5, densifier="ip_basic"),
                         methods=("ours",))
    voc = Vocabulary.load(d / "voc.npz")
    runs = [detect_ours(ks, voc, DetectConfig(exclusion_s=8.0, verify_k=4, verify_threads=t))
            for t in (1, 2, 3)]
    key = [[(x.query, x.match, x.accepted, x.score, None if x.cand_T_query is None
             else x.cand_T_query.tolist()) for x in r.detections] for r in runs]
    assert sum(x[2] for x in key[0]) >= 3                   # loops found, so the test has teeth
    assert key[1] == key[0] and key[2] == key[0]


def test_a_loop_continues_along_the_revisit(drive_bag):
    """With ``continuation`` the second lap's keyframes after its first loop try the place that
    loop predicts: for ours and for ISC the mechanism engages, every loop it adds is a true
    revisit (under 3 m by the drive's ground truth), and no true loop is lost."""
    from apps.loop_closure.detect import DetectConfig, detect_descriptor, detect_ours
    from apps.loop_closure.experiment import gt_at_keyframes
    from apps.loop_closure.isc import ISC
    from apps.loop_closure.keyframes import KeyframeConfig, build_keyframes
    from superlidar.io import read_scans
    from superlidar.odometry import read_tum

    d, bag = drive_bag
    ks = build_keyframes([list(read_scans(bag))], KeyframeConfig(distance=1.5, densifier="ip_basic"),
                         methods=("ours", "isc"), baselines={"isc": ISC()}, progress=False)
    pos = gt_at_keyframes(ks, [read_tum(d / "room.gt.tum")])[:, :3, 3]
    voc = Vocabulary.load(d / "voc.npz")

    def true_loops(run):
        return {(x.query, x.match) for x in run.accepted()
                if np.linalg.norm(pos[x.query] - pos[x.match]) < 3.0}

    for detect in (lambda c: detect_ours(ks, voc, c), lambda c: detect_descriptor(ks, ISC(), c)):
        on = detect(DetectConfig(exclusion_s=8.0, verify_k=4))
        off = detect(DetectConfig(exclusion_s=8.0, verify_k=4, continuation=False))
        added = [x for x in on.accepted() if "continues the loop" in x.info]
        assert len(added) >= 3, [x.info for x in on.accepted()]
        assert all(np.linalg.norm(pos[x.query] - pos[x.match]) < 3.0 for x in added)
        assert len(true_loops(on)) >= len(true_loops(off))
        assert len(on.accepted()) == len(true_loops(on))          # no false loop


def test_bench_loops_has_a_source_column_and_keeps_a_keyframe_set_per_source(drive_bag, monkeypatch):
    """`bench loops` with two image sources (ours on ip_basic and on the raw sparse panorama)
    on the room drive (in place of a simulated one): a row of ours per source, ISC's once on
    the fused cloud, each with the threshold it ran at; one keyframe file per source, the
    second made from the first's odometry."""
    import superlidar.sim.loop_drive as loop_drive_module

    d, bag = drive_bag
    monkeypatch.setattr(loop_drive_module, "simulate_loop_drive",
                        lambda *a, **k: (bag, d / "room.gt.tum"))
    out, cache = d / "bench_sources", d / "bench_cache"
    code = main(["bench", "loops", "--out", str(out), "--cache", str(cache), "--reuse-keyframes",
                 "--vocabulary", str(d / "voc.npz"), "--set", "envs=[garden]", "--set", "speeds=[0.73]",
                 "--set", "conditions=[day]", "--set", "methods=[ours,isc]",
                 "--set", "sources=[ip_basic,none]", "--set", "detect.exclusion_s=8",
                 "--set", "keyframes.distance=1.5", "--set", "detect.verify_k=4",
                 "--set", "detect.thresholds.isc=0.5"])
    assert code == 0
    runs = json.loads((out / "bench_loops.json").read_text())["runs"]
    got = [(r["method"], r["source"], r["threshold_key"]) for r in runs]
    assert got == [("ours", "ip_basic", "ours_ip_basic"), ("ours", "none", "ours_none"),
                   ("isc", "fused cloud", "isc")]
    assert runs[2]["threshold"] == 0.5 and runs[0]["densifier"].startswith("ip_basic")
    assert runs[1]["densifier"].startswith("none")
    for r in runs:    # the sweep's candidates: each checked detection, scored true or false
        assert sum(t for _, t in r["candidates"]) >= r["tp"] and len(r["candidates"]) >= r["detected"]
    assert runs[0]["tp"] >= 3
    table = (out / "loops.md").read_text()
    assert "| method | source | threshold |" in table and "| ours | none |" in table
    from apps.loop_closure.keyframes import KeyframeConfig
    from evaluation.loops import _load, keyframe_cache_path

    a, b = (_load(keyframe_cache_path(bag, KeyframeConfig(distance=1.5, densifier=s), ["ours"]))
            for s in ("ip_basic", "none"))
    assert (a.densifier.split()[0], b.densifier.split()[0]) == ("ip_basic", "none")
    assert len(a.keyframes) == len(b.keyframes) and np.array_equal(a.poses(), b.poses())
    assert (a.methods, b.methods) == (("isc", "ours"), ("ours",))
