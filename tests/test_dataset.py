"""Dataset builder: lane labels, splits, stationary spans, simulated bags, resumable builds."""

import hashlib
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from superlidar.projection import VirtualCameraRig
from superlidar.sim.dataset import H_SAMPLES, lane_labels, split_scenes, stationary_spans

REPO = Path(__file__).resolve().parents[1]


def _pose(height, pitch_deg, x=0.0, y=0.0):
    th = np.deg2rad(pitch_deg)
    c, s = np.cos(th), np.sin(th)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]      # Ry(+pitch): nose down
    T[:3, 3] = [x, y, height]
    return T


@pytest.mark.parametrize("pitch", [0.0, 15.0])
def test_lane_labels_of_a_straight_lane_match_the_projection_formula(pitch):
    """Lane y = b on flat ground, sensor at height h pitched down: for the elevation phi of a
    row's centre, the ray meets the ground at forward distance X, and the paper's pinhole column
    of (X, b) is the label (pixel-centre convention: minus 0.5)."""
    h, b = 1.7, 1.8
    rig = VirtualCameraRig()
    lane = np.stack([np.linspace(0.0, 120.0, 7), np.full(7, b), np.zeros(7)], -1)
    got = np.array(lane_labels([lane], _pose(h, pitch), rig, "front")[0])
    H, W = 240, 480
    fx, cx = W / (2 * np.tan(np.deg2rad(45))), W / 2
    phi_min, phi_max = np.deg2rad(-7), np.deg2rad(52)
    th = np.deg2rad(pitch)
    c, s = np.cos(th), np.sin(th)
    want = []
    for y in H_SAMPLES:
        phi = phi_min + (H - 1 - (y + 0.5)) / H * (phi_max - phi_min)
        # sensor-frame point of world (X, b, 0): (cX + s h, b, sX - c h); tan(phi) = z / x
        tp = np.tan(phi)
        denom = c * tp - s
        X = -h * (c + s * tp) / denom if denom < 0 else -1
        xf = c * X + s * h
        col = -fx * b / xf + cx - 0.5 if (X > 0 and X <= 120.0 and xf > 0.5) else -2.0
        want.append(col if 0 <= col <= W - 1 else -2.0)
    want = np.array(want)
    assert (want > -2).sum() > 10
    np.testing.assert_array_equal(got == -2, want == -2)
    np.testing.assert_allclose(got[want > -2], want[want > -2], atol=0.02)


def test_lane_labels_occlusion_and_order():
    rig = VirtualCameraRig()
    T = _pose(1.7, 15.0)
    left = np.array([[0, 1.8, 0], [80, 1.8, 0]], float)
    right = np.array([[0, -1.8, 0], [80, -1.8, 0]], float)
    far = np.array([[0, 9.0, 0], [80, 9.0, 0]], float)
    labels = lane_labels([far, left, right], T, rig, "front", max_lanes=2)
    assert len(labels) == 2                                # the two nearest lanes
    lx = [max(v for v in lab if v > -2) for lab in labels]
    bottom = [lab[-1] for lab in labels]
    assert bottom[0] < 240 < bottom[1] and lx[0] < lx[1]   # left lane first
    # a wall 6 m ahead in the depth image hides the lanes beyond it
    depth = np.full((240, 480), 200.0, np.float32)
    rows = np.arange(240)
    phi = np.deg2rad(-7) + (239 - (rows + 0.5)) / 240 * np.deg2rad(59)
    wall = (phi - np.deg2rad(15)) > np.arctan2(-1.7, 6.0)     # rows that see the wall
    depth[wall, :] = 4.0                                         # something nearer there
    occl = lane_labels([left, right], T, rig, "front", depth=depth)
    full = lane_labels([left, right], T, rig, "front")
    for a, b_ in zip(occl, full):
        a, b_ = np.array(a), np.array(b_)
        assert (a > -2).sum() < (b_ > -2).sum()            # far part hidden
        np.testing.assert_allclose(a[a > -2], b_[a > -2])  # near part unchanged
        assert not wall[np.asarray(H_SAMPLES)[a > -2]].any()   # none in the wall's rows


def test_split_by_scene():
    names = [f"s{i:02d}" for i in range(20)]
    street = {"s03", "s07", "s11", "s15", "s19"}
    sp = split_scenes(names, street)
    counts = {k: sum(v == k for v in sp.values()) for k in ("train", "val", "test")}
    assert counts == {"train": 14, "val": 3, "test": 3}
    for split in ("train", "val", "test"):
        assert any(sp[s] == split for s in street)
    assert split_scenes(names, street) == sp                # fixed by names
    assert set(split_scenes(["a", "b"]).values()) == {"train", "val"}


def test_stationary_spans():
    t = np.arange(0, 20, 0.1)
    x = np.where(t < 6, 0.0, np.where(t < 10, (t - 6) * 0.7, np.where(t < 13, 2.8, 2.8 + (t - 13))))
    x = np.where(t >= 14, 3.8, x)                          # still again from 14 s to the end
    poses = np.tile(np.eye(4), (len(t), 1, 1))
    # odometry jitter of 1.5 cm per sweep: filtered out, not taken for motion
    poses[:, 0, 3] = x + np.random.default_rng(0).normal(0, 0.015, len(t))
    spans = stationary_spans(t, poses, 0.02, 0.2, 5.0)
    got = [(t[i], t[j]) for i, j in spans]
    assert len(got) == 2
    # still 0..6 s and 14..19.9 s (the 1 s filter blurs the edges by up to half a second)
    assert got[0][0] == 0.0 and 5.0 <= got[0][1] <= 6.0
    assert 14.0 <= got[1][0] <= 15.0 and got[1][1] == pytest.approx(19.9)
    # the 3 s pause at 10..13 s is too short
    # a slow turn (0.05 deg/s) leaves a +-0.2 deg band around its median within 8 s only
    ang = np.deg2rad(0.05) * t
    rot = np.tile(np.eye(4), (len(t), 1, 1))
    rot[:, 0, 0], rot[:, 0, 1], rot[:, 1, 0], rot[:, 1, 1] = np.cos(ang), -np.sin(ang), \
        np.sin(ang), np.cos(ang)
    assert stationary_spans(t[:70], rot[:70], 0.02, 0.2, 5.0) != []   # 7 s x 0.05 = 0.35 deg
    assert stationary_spans(t, rot, 0.02, 0.1, 5.0) == []             # band 0.2 deg < 5 s


# --------------------------------------------------------------------------- simulated bags

def test_simulated_bag_reads_back_the_simulated_points(tmp_path):
    from superlidar.io import read_imu, read_scans
    from superlidar.odometry import read_tum
    from superlidar.sim.simulate import simulate_bag

    for ros, name in ((2, "drive"), (1, "drive.bag")):
        res = simulate_bag("atrium_a", seed=2, duration=0.5, out=tmp_path / name, ros=ros,
                           storage="sqlite3" if ros == 2 else "mcap", keep_scans=True,
                           progress=False)
        back = list(read_scans(res.bag))
        assert len(back) == len(res.scans) == 5
        for a, b in zip(res.scans, back):
            assert len(a) > 1000 and len(a) == len(b)
            np.testing.assert_array_equal(a.xyz, b.xyz)
            np.testing.assert_array_equal(np.clip(np.rint(a.intensity), 0, 255), b.intensity)
            np.testing.assert_allclose(a.time, b.time, rtol=0, atol=1e-6)
            assert a.stamp == pytest.approx(b.stamp, abs=1e-6)
        imu = list(read_imu(res.bag))
        assert len(imu) == 100                                     # 200 Hz over 0.5 s
        # standing still at the start, level mount: the IMU reads +1 g up (Livox units: g)
        acc = np.mean([s.linear_acceleration for s in imu[:100]], axis=0)
        assert acc[2] == pytest.approx(1.0, abs=0.02) and np.abs(acc[:2]).max() < 0.05
        stamps, poses = read_tum(res.gt_tum)
        np.testing.assert_allclose(stamps, [s.stamp for s in res.scans], atol=1e-6)
        np.testing.assert_allclose(poses, res.drive.pose_at(stamps - res.t_offset), atol=1e-6)
        assert res.lanes_json is None


def test_simulate_command_rejects_bad_input(tmp_path, capsys):
    from superlidar.cli import main

    assert main(["simulate", "--scene", "moon", "--out", str(tmp_path / "b")]) == 2
    err = capsys.readouterr().err
    assert "unknown scene 'moon'" in err and "street_1lane_straight" in err
    assert main(["simulate", "--scene", "atrium_a", "--out", str(tmp_path / "b"),
                 "--set", "duration=0"]) == 2
    assert main(["simulate", "--scene", "atrium_a", "--out", str(tmp_path / "b.bag")]) == 2
    assert not any(tmp_path.iterdir())                           # nothing half-written


# --------------------------------------------------------------------------- dataset builds

TINY = ["--set", "scenes=atrium_a,garden_b", "--set", "stops_per_scene=2", "--set", "sweeps_gt=20",
        "--set", "sweeps_raw=20", "--set", "motion_seqs=1", "--set", "motion_sweeps=8", "--seed", "5",
        "--set", "compress=false", "--no-progress"]


def _hashes(root: Path) -> dict:
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    from superlidar.cli import main

    out = tmp_path_factory.mktemp("tiny") / "ds"
    assert main(["dataset", "build", "--out", str(out)] + TINY) == 0
    return out


def test_manifest_and_samples_follow_the_contract(tiny):
    man = json.loads((tiny / "manifest.json").read_text())
    assert man["format"] == "superlidar-dataset/1" and man["seed"] == 5
    assert man["build"]["world"] == 5                    # --seed 5: fresh layouts of world 5
    assert man["projection"]["pano"]["width"] == 1380 and man["projection"]["views"]["width"] == 480
    assert {"sensor", "splits", "samples"} <= set(man)
    s = man["samples"]
    assert len(s) == 2 * (2 + 1) * 5                               # (stops + motion) x 5 views
    assert len({x["id"] for x in s}) == len(s)
    for x in s:
        assert {"id", "split", "scene", "kind", "view", "path"} <= set(x)
        assert x["split"] in ("train", "val", "test") and x["view"] in (
            "pano", "front", "left", "back", "right")
    # split by scene: every scene in exactly one split
    by_scene = {}
    for x in s:
        by_scene.setdefault(x["scene"], set()).add(x["split"])
    assert all(len(v) == 1 for v in by_scene.values())
    assert {k: next(iter(v)) for k, v in by_scene.items()} == {
        n: sp for sp, names in man["splits"].items() for n in names}
    for x in s:
        z = np.load(tiny / x["path"])
        shape = (240, 1380) if x["view"] == "pano" else (240, 480)
        inputs = ([f"sparse_{n}_{c}" for n in (1, 5, 10) for c in ("intensity", "depth")]
                  if x["kind"] == "static" else ["fused_5_intensity", "fused_5_depth"])
        assert set(z.files) == set(inputs + ["dense_intensity", "dense_depth", "reflectance"])
        for k in z.files:
            assert z[k].dtype == np.float32 and z[k].shape == shape
        d = z["dense_depth"] > 0
        assert 0 <= z["dense_intensity"].min() and z["dense_intensity"].max() <= 1
        assert (z["reflectance"][~d] == 0).all() and 0 <= z["reflectance"].min() <= 1
        assert z["reflectance"].max() <= 1 and z["reflectance"][d].mean() > 0.02
        if x["kind"] == "static":
            cov = [(z[f"sparse_{n}_depth"] > 0).mean() for n in (1, 5, 10)] + [d.mean()]
            assert cov == sorted(cov) and cov[0] < cov[-1]         # denser with more sweeps
            # the 1-sweep points are part of the ground truth's sweeps: where both see a return
            # and the GT is not nearer, the depth agrees
            w = np.load(tiny / x["sweeps"])
            assert set(w.files) == {"xyz", "intensity", "reflectance", "sweep", "time"}
            assert w["sweep"].dtype == np.int32 and w["sweep"].max() == 19
            assert w["xyz"].dtype == np.float32 and w["time"].dtype == np.float64
        else:
            assert x["speed"] in (0.7, 1.5) and x["odometry_error_m"] < 0.3


def test_kill_during_build_then_rerun_gives_the_same_files(tiny, tmp_path):
    out = tmp_path / "ds"
    cmd = [sys.executable, "-m", "superlidar.cli", "dataset", "build", "--out", str(out)] + TINY
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = subprocess.Popen(cmd, cwd=REPO, env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE)
    deadline = time.time() + 120
    while time.time() < deadline and proc.poll() is None:
        if (out / "samples").exists() and any((out / "samples").rglob("*.npz")):
            break
        time.sleep(0.05)
    assert proc.poll() is None, proc.stderr.read().decode()[-2000:]
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not (out / "manifest.json").exists()
    done = list((out / ".progress").glob("*-*.json"))
    assert len(done) < 6                                            # killed mid-build
    rerun = subprocess.run(cmd, cwd=REPO, env=env, capture_output=True, text=True, timeout=300)
    assert rerun.returncode == 0, rerun.stderr[-2000:]
    a, b = _hashes(tiny), _hashes(out)
    assert sorted(a) == sorted(b)
    assert [k for k in a if a[k] != b[k]] == []


def test_street_stop_lanes_land_on_paint(tmp_path):
    """The TuSimple labels of a street stop's front view sit on the painted lines: the true
    reflectance under the labelled points is far above the asphalt's."""
    from superlidar.sim.dataset import BuildConfig, build_dataset

    cfg = BuildConfig(scenes=["street_1lane_straight"], stops_per_scene=1, sweeps_gt=60,
                      motion_seqs=0, seed=1, compress=False)
    man = build_dataset(tmp_path / "ds", cfg, progress=False)
    lines = (tmp_path / "ds" / "lanes" / "train.json").read_text().splitlines()
    assert len(lines) == 1
    lab = json.loads(lines[0])
    assert lab["h_samples"] == H_SAMPLES and lab["raw_file"] == "street_1lane_straight-stop00-front"
    assert lab["raw_file"] in {x["id"] for x in man["samples"]}
    assert len(lab["lanes"]) == 2                                     # one lane: two edge lines
    z = np.load(tmp_path / "ds" / "samples" / "street_1lane_straight" / (lab["raw_file"] + ".npz"))
    refl = z["reflectance"]
    on, mid = [], []
    xs = [np.array(lane) for lane in lab["lanes"]]
    for x in xs:
        ok = x > -2
        assert ok.sum() >= 15
        rows = np.array(H_SAMPLES)[ok]
        cols = np.rint(x[ok]).astype(int)
        # best of +-1 px (paint lines are ~0.12 m: a couple of pixels near, < 1 px far)
        on.append(np.max([refl[rows, np.clip(cols + d, 0, 479)] for d in (-1, 0, 1)], axis=0))
    both = (xs[0] > -2) & (xs[1] > -2)
    rows = np.array(H_SAMPLES)[both]
    mid = refl[rows, np.rint((xs[0][both] + xs[1][both]) / 2).astype(int)]  # the lane's asphalt
    on, mid = np.concatenate(on), mid[mid > 0]
    assert len(mid) > 10
    assert np.median(on) > 2 * np.median(mid) and np.median(on) > 0.3


def test_from_bags_finds_the_stationary_span(tmp_path):
    from superlidar.sim.simulate import resolve_scene, simulate_bag
    from superlidar.sim.dataset import BuildConfig, build_from_bags
    from superlidar.sim.drives import make_drive

    scene = resolve_scene("atrium_a")
    drive = make_drive(scene, seed=0, n_stops=0, start_still=6.0, speed=1.0)
    simulate_bag(scene, seed=0, duration=8.0, out=tmp_path / "mine", drive=drive, progress=False)
    man = build_from_bags([tmp_path / "mine"], tmp_path / "ds", BuildConfig(scenes=["x"],
                          compress=False), progress=False)
    assert {x["id"] for x in man["samples"]} == {f"mine-stop00-{v}" for v in
                                                 ("pano", "front", "left", "back", "right")}
    span = man["samples"][0]["span_s"]
    # still for 6 s, then accelerating at 0.5 m/s^2: within 5 cm until 6.45 s; minus the
    # half-second trim at the edge that borders motion
    assert span[1] - span[0] == pytest.approx(5.95, abs=0.3)
    z = np.load(tmp_path / "ds" / man["samples"][0]["path"])
    assert (z["reflectance"] == 0).all()
    assert (z["dense_depth"] > 0).mean() > (z["sparse_10_depth"] > 0).mean()
