"""`superlidar dataset lanes`: a tiny real build (one street), its layout, labels and geometry."""

import json
import math

import numpy as np
import pytest

from apps.lanes.build import LaneBuildConfig, build_lane_dataset
from apps.lanes.data import load_split, read_manifest, stored_densified_ok
from apps.lanes.labels import merge_double_lines
from superlidar.cli import main
from superlidar.projection import VirtualCameraRig
from superlidar.sim.dataset import H_SAMPLES, lane_labels


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    out = tmp_path_factory.mktemp("lanes")
    # one street (train seed 100: 1 lane, straight), 5 + 2 sweeps, frames 4 and 6
    cfg = LaneBuildConfig(train=2, val=0, test=0, frames_per_street=2, stride=2, compress=False)
    build_lane_dataset(out, cfg, progress=False)
    return out


def test_tiny_build_layout_and_labels(tiny):
    man = read_manifest(tiny)
    assert man["format"] == "superlidar-dataset/1"
    assert [s["split"] for s in man["samples"]] == ["train", "train"]
    assert man["splits"] == {"train": ["street0100"], "val": [], "test": []}
    assert not (tiny / ".work").exists() and not list(tiny.rglob(".*.tmp*"))
    assert stored_densified_ok(man)
    for src in ("sparse", "dense", "densified"):
        x, lanes, recs = load_split(tiny, "train", src, progress=False)
        assert x.shape == (2, 2, 240, 480) and np.isfinite(x.astype(np.float32)).all()
        assert all(1 <= len(l) <= 4 for l in lanes)
    assert [r["raw_file"] for r in recs] == [s["id"] for s in man["samples"]]
    assert all(r["h_samples"] == H_SAMPLES for r in recs)
    # the labels are those the replay scores with: the lanes at the stored true pose, visibility
    # on the stored ray-cast depth (geometry, not the densifier's)
    from superlidar.sim import scenes
    from superlidar.sim.simulate import scene_lanes

    sc = scenes.make_scene("street", seed=100)
    world = merge_double_lines(scene_lanes(sc), sc.lane_styles)
    for s, r in zip(man["samples"], recs):
        with np.load(tiny / s["path"]) as z:
            assert (z["fused_5_depth"] > 0).mean() < 0.3 < (z["dense_depth"] > 0).mean()
            again = lane_labels(world, np.array(s["pose"]), VirtualCameraRig(), "front",
                                depth=z["dense_depth"])
        # the same lanes (the stored pose is rounded to 1e-6: x within 0.02 px)
        assert len(again) == len(r["lanes"])
        for a, b in zip(again, r["lanes"]):
            a, b = np.array(a), np.array(b)
            both = (a >= 0) & (b >= 0)
            assert both.sum() >= 0.95 * max((a >= 0).sum(), (b >= 0).sum())
            assert np.abs(a[both] - b[both]).max() < 0.02
    # a 1-lane street: its two edge lines, left and right of the car
    assert all(len(r["lanes"]) == 2 for r in recs)


def test_dense_view_hits_the_road_where_flat_ground_says(tiny):
    """Bottom-centre pixel of the ray-cast dense view: the ray through its centre (row 239.5,
    col 240.5; elevation phi_min + (H - 1 - 239.5) / H * 59 deg in the sensor frame) meets the
    ground plane z = 0 at range h / (-d_z) for the sample's true pose."""
    man = read_manifest(tiny)
    s = man["samples"][0]
    T = np.array(s["pose"])
    H, W = 240, 480
    fx = W / (2 * math.tan(math.radians(45)))
    phi = math.radians(-7.0 + (H - 1 - 239.5) / H * 59.0)
    d = np.array([1.0, -(240.5 - W / 2) / fx, math.tan(phi)])
    d /= np.linalg.norm(d)
    dz = (T[:3, :3] @ d)[2]
    expect = T[2, 3] / -dz
    with np.load(tiny / s["path"]) as z:
        got = float(z["dense_depth"][239, 240])
    assert got == pytest.approx(expect, rel=0.03)          # road roughness: a few cm


def test_straight_lane_lands_on_hand_computed_pixels():
    """A straight lane on flat ground, y0 = -1.8 m beside a sensor h = 1.7 m up pitched 15 deg
    forward-down: at sample row y (continuous row y + 0.5, elevation phi in the sensor frame) the
    ground point ahead is X = h (cos t + tan phi sin t) / (sin t - tan phi cos t), its sensor-frame
    depth x_s = X cos t + h sin t, and the label x = -fx y0 / x_s + cx - 0.5."""
    h, y0, t = 1.7, -1.8, math.radians(15.0)
    c, s = math.cos(t), math.sin(t)
    T = np.eye(4)
    T[:3, :3] = [[c, 0, s], [0, 1, 0], [-s, 0, c]]      # R_y(15 deg): x axis tilted down
    T[2, 3] = h
    lane = np.array([[0.0, y0, 0.0], [80.0, y0, 0.0]])
    (lab,) = lane_labels([lane], T, VirtualCameraRig())
    fx, cx = 240.0, 240.0
    checked = 0
    for y, x in zip(H_SAMPLES, lab):
        if x < 0:
            continue
        phi = math.radians(-7.0 + (239 - (y + 0.5)) / 240 * 59.0)
        X = h * (c + math.tan(phi) * s) / (s - math.tan(phi) * c)
        xs = X * c + h * s
        assert x == pytest.approx(-fx * y0 / xs + cx - 0.5, abs=0.05), y
        checked += 1
    assert checked > 30
    # the bottom sample row: ground ~4.2 m ahead; y < 0 is to the right (REP-103): x ~ 335 px
    assert 330 < lab[-1] < 340


def test_double_line_is_one_lane():
    a = np.array([[0.0, 0.12, 0.0], [10.0, 0.12, 0.0]])
    b = np.array([[0.0, -0.12, 0.0], [10.0, -0.12, 0.0]])
    e = np.array([[0.0, 3.0, 0.0], [10.0, 3.0, 0.0]])
    out = merge_double_lines([e, a, b], ["solid", "double", "double"])
    assert len(out) == 2 and np.allclose(out[1][:, 1], 0.0)
    assert len(merge_double_lines([e, a, b], None)) == 3


def test_bad_input_is_one_line_exit_2(tmp_path, capsys):
    assert main(["dataset", "lanes", "--out", str(tmp_path / "x"), "--set", "train=-1"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("superlidar: error:")
    f = tmp_path / "file"
    f.write_text("x")
    assert main(["dataset", "lanes", "--out", str(f), "--set", "train=1"]) == 2
    from apps.lanes.build import LaneBuildConfig
    from superlidar.errors import InputError

    with pytest.raises(InputError, match="fuse"):
        LaneBuildConfig(fuse="gyro").validate()
    with pytest.raises(InputError, match="steady 2"):
        LaneBuildConfig(steady=2).validate()


def test_bench_scores_a_dataset_split(tiny, tmp_path):
    out = tmp_path / "split.json"
    figs = tmp_path / "figs"
    assert main(["bench", "lanes", "--data", str(tiny), "--split", "train", "--threads", "1",
                 "--json", str(out), "--figures", str(figs)]) == 0
    pngs = sorted(figs.glob("train_*.png"))
    assert pngs and all(p.stat().st_size > 1000 for p in pngs)
    rows = {r["scenario"]: r for r in json.loads(out.read_text())["runs"]}
    assert rows["all"]["frames"] == 2 and rows["1-lane road"]["frames"] == 2
    assert 0.0 <= rows["all"]["accuracy"] <= 1.0 and rows["all"]["fps"] > 0
    # a stored split is fused already: fusion.* is for the fresh drives
    assert main(["bench", "lanes", "--data", str(tiny), "--set", "fusion.fuse=imu"]) == 2
    assert main(["bench", "lanes", "--data", str(tiny), "--set", "fusion.steady=0"]) == 2
    assert main(["bench", "lanes", "--data", str(tiny), "--set", "fusion.vertical=0"]) == 2


def test_a_set_built_before_a_setting_was_added_is_read_as_it_was_built(tmp_path):
    """config.json of a set built before --vertical (and --steady, --fuse) holds no such key: it
    is read as what that set did (0, 0, odometry), so finishing or redensifying it needs those
    values and refuses the new defaults."""
    import dataclasses

    from apps.lanes.build import LaneBuildConfig, _build_settings, _check_same_build
    from superlidar.errors import InputError

    old = LaneBuildConfig(fuse="imu", steady=12, vertical=0)
    stored = _build_settings(old)
    del stored["vertical"]
    dens = {"weights": "densifier_views.pt", "sha256": "0" * 64}
    (tmp_path / ".progress").mkdir()
    (tmp_path / ".progress" / "config.json").write_text(json.dumps({"build": stored, "densifier": dens}))
    _check_same_build(tmp_path, old, dens)                                  # the same build
    with pytest.raises(InputError, match="other settings"):
        _check_same_build(tmp_path, dataclasses.replace(old, vertical=15), dens)


def test_redensify_remakes_views_and_labels_with_the_new_densifier(tiny, tmp_path, monkeypatch):
    """After the shipped views densifier changes, --redensify rewrites every densified view from
    the stored 5-sweep view, judges the labels again on the stored ray-cast depth and re-keys the
    manifest; the inputs, the ground truth and the labels stay as they were (a densifier whose
    depth is far too near changes no label), and a second run changes nothing."""
    import hashlib
    import shutil

    import torch

    import densifier.infer as infer
    from apps.lanes.build import redensify_lane_dataset
    from densifier import Densifier

    out = tmp_path / "lanes"
    shutil.copytree(tiny, out)
    ck = torch.load(infer.SHIPPED["views"], map_location="cpu", weights_only=True)
    ck["state_dict"]["head.bias"][0] += 1.0          # another densifier: brighter L2,
    ck["state_dict"]["head.bias"][1] -= 4.0          # and its depth far too near
    new = tmp_path / "densifier_views.pt"
    torch.save(ck, new)
    monkeypatch.setitem(infer.SHIPPED, "views", new)
    before = read_manifest(out)
    assert not stored_densified_ok(before)

    cfg = LaneBuildConfig(train=2, val=0, test=0, frames_per_street=2, stride=2, compress=False)
    man = redensify_lane_dataset(out, cfg, progress=False)
    assert man["densifier"]["sha256"] == hashlib.sha256(new.read_bytes()).hexdigest()
    assert stored_densified_ok(read_manifest(out))
    dn = Densifier.load(new)
    from superlidar.sim import scenes
    from superlidar.sim.simulate import scene_lanes

    sc = scenes.make_scene("street", seed=100)
    world = merge_double_lines(scene_lanes(sc), sc.lane_styles)
    _, _, recs = load_split(out, "train", "sparse", progress=False)
    for s, r in zip(man["samples"], recs):
        with np.load(out / s["path"]) as z, np.load(tiny / s["path"]) as z0:
            for k in ("fused_5_intensity", "fused_5_depth", "dense_intensity", "reflectance"):
                assert np.array_equal(z[k], z0[k])
            want = dn.densify(z["fused_5_intensity"], z["fused_5_depth"])
            np.testing.assert_allclose(z["densified_raw_intensity"], want.raw_intensity, atol=1e-6)
            np.testing.assert_allclose(z["densified_depth"], want.depth, atol=1e-5)
            assert z["densified_raw_intensity"].mean() > z0["densified_raw_intensity"].mean()
            assert np.median(z["densified_depth"]) < 0.7 * np.median(z0["densified_depth"])
            labels = lane_labels(world, np.array(s["pose"]), VirtualCameraRig(), "front",
                                 depth=z["dense_depth"])
            on_densified = lane_labels(world, np.array(s["pose"]), VirtualCameraRig(), "front",
                                       depth=z["densified_depth"])
        assert [list(map(float, l)) for l in labels] == [list(map(float, l)) for l in r["lanes"]]
        # judged on this densifier's depth, points would go: the labels did not follow it
        seen = lambda lanes: sum(int((np.array(l) >= 0).sum()) for l in lanes)  # noqa: E731
        assert seen(on_densified) < 0.8 * seen(labels)
    # another densifier, the same labels as the build's: they come from the ray-cast geometry
    # (the stored pose is rounded to 1e-6: x within 0.02 px)
    _, _, recs0 = load_split(tiny, "train", "sparse", progress=False)
    for r, r0 in zip(recs, recs0):
        assert len(r["lanes"]) == len(r0["lanes"])
        for a, b in zip(r["lanes"], r0["lanes"]):
            a, b = np.array(a), np.array(b)
            np.testing.assert_array_equal(a >= 0, b >= 0)
            assert np.abs(a[a >= 0] - b[b >= 0]).max() < 0.02
    stamp = (out / "manifest.json").stat().st_mtime_ns, (out / man["samples"][0]["path"]).stat().st_mtime_ns
    redensify_lane_dataset(out, cfg, progress=False)
    assert (out / man["samples"][0]["path"]).stat().st_mtime_ns == stamp[1]   # nothing redone


def test_redensify_refuses_a_folder_without_a_build(tmp_path):
    from apps.lanes.build import redensify_lane_dataset
    from superlidar.errors import InputError

    with pytest.raises(InputError, match="no lane build"):
        redensify_lane_dataset(tmp_path, LaneBuildConfig(), progress=False)


def test_a_world_seed_builds_fresh_streets(tmp_path):
    """``LaneBuildConfig(world=3)`` (``dataset lanes --seed 3``): the streets are fresh layouts of
    world 3, and the labels are theirs (the fixed street's lanes do not fit them)."""
    from apps.lanes.build import label_lanes, street_scene

    cfg = LaneBuildConfig(train=1, val=0, test=0, frames_per_street=1, stride=1, compress=False,
                          world=3)
    man = build_lane_dataset(tmp_path, cfg, progress=False)
    assert man["build"]["world"] == 3 and man["build"]["labels"] == "geometry"
    _, _, recs = load_split(tmp_path, "train", "sparse", progress=False)
    s, r = man["samples"][0], recs[0]
    with np.load(tmp_path / s["path"]) as z:
        depth = z["dense_depth"]
    fresh = lane_labels(label_lanes(street_scene(100, 3)), np.array(s["pose"]), VirtualCameraRig(),
                        "front", depth=depth)
    fixed = lane_labels(label_lanes(street_scene(100)), np.array(s["pose"]), VirtualCameraRig(),
                        "front", depth=depth)
    close = lambda a, b: len(a) == len(b) and all(  # noqa: E731
        np.array_equal(np.array(x) >= 0, np.array(y) >= 0)
        and np.abs(np.array(x)[np.array(x) >= 0] - np.array(y)[np.array(y) >= 0]).max() < 0.02
        for x, y in zip(a, b))
    assert close(fresh, r["lanes"]) and not close(fixed, r["lanes"])
