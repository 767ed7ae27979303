"""Rerun recordings read back with rerun's own reader (``superlidar.viz.describe``,
``rerun.chunk.RrdReader``): timelines, entities and archetypes, static run-level results, the
layout sent with each, the empty pixels of the dense images, the ground truth in the estimate's
frame, lanes by side, and the demo's joined recording."""

from __future__ import annotations

import numpy as np
import pytest

from superlidar import viz


def _last(path, entity: str, column: str):
    """The last logged value of ``column`` of ``entity`` (a Python list)."""
    from rerun.chunk import RrdReader

    vals = [v for c in RrdReader(str(path)).stream() if c.entity_path == entity
            for v in c.to_record_batch().to_pydict().get(column, []) if v is not None]
    assert vals, f"{entity} has no {column}"
    return vals[-1]


def _image(path, entity: str, archetype: str = "Image") -> np.ndarray:
    buf = np.asarray(_last(path, entity, f"{archetype}:buffer")[0], np.uint8)
    fmt = _last(path, entity, f"{archetype}:format")[0]
    h, w = fmt["height"], fmt["width"]
    if archetype == "DepthImage":
        return buf.view(np.float32).reshape(h, w)
    return buf.reshape(h, w, -1).squeeze(-1) if buf.size != h * w else buf.reshape(h, w)


def test_no_return_is_a_square_window_around_each_return():
    d = np.zeros((20, 30), np.float32)
    d[10, 10] = 5.0
    e = viz.no_return(d)
    assert not e[6:15, 6:15].any()                    # within 4 px (Chebyshev) of the return
    assert e[5, 10] and e[10, 15] and e[15, 15] and e[0, 0]
    assert e.sum() == 20 * 30 - 81
    batch = viz.no_return(np.stack([d, np.zeros_like(d)]))
    assert batch.shape == (2, 20, 30) and (batch[0] == e).all() and batch[1].all()


def test_a_recording_has_frame_a_sensor_timestamp_static_results_and_its_layout(tmp_path):
    import pyarrow as pa
    import rerun.blueprint as rrb
    from rerun.chunk import RrdReader

    path = tmp_path / "r.rrd"
    with viz.recording(path, "superlidar-test", "part") as rec:
        viz.log_trajectory(rec, "part/world/path", [np.eye(4), np.eye(4)], static=True)
        viz.set_frame(rec, 3, 1_700_000_002.25)
        viz.log_image(rec, "part/img", np.full((4, 6), 0.5, np.float32))
        viz.log_pose(rec, "part/world/sensor", np.eye(4))
        viz.send_layout(rec, viz.blueprint(rrb.Horizontal(
            rrb.Spatial2DView(name="img", origin="part/img"), viz.world_view("part"))))
    assert not list(tmp_path.glob(".*tmp*"))          # the temporary name was renamed
    d = viz.describe(path)
    assert d["recordings"] == [("superlidar-test", "part")]
    # no wall-clock log_time: the viewer opens on frame, and sensor_time is an instant
    assert d["timelines"] == {"frame": "int64", "sensor_time": "timestamp[ns]"}
    assert d["timeline"] == "frame"
    assert d["entities"]["/part/world"] == ["ViewCoordinates"]
    assert d["entities"]["/part/world/sensor"] == ["Transform3D", "TransformAxes3D"]
    assert d["static"]["/part/world/path"] and not d["static"]["/part/img"]
    assert d["views"] == [("2D", "img", "part/img"), ("3D", "world", "part/world")]
    assert d["layout"]["kind"] == "horizontal"
    c = next(c for c in RrdReader(str(path)).stream() if c.entity_path == "/part/img")
    b = c.to_record_batch()
    assert b.column("frame").to_pylist() == [3]
    ns = b.column("sensor_time").cast(pa.int64()).to_pylist()[0]
    assert abs(ns - 1_700_000_002_250_000_000) < 1000          # the stamp, to the microsecond
    assert (_image(path, "/part/img") == 128).all()


def test_no_recording_without_a_path():
    with viz.recording(None) as rec:
        assert rec is None
        viz.log_image(rec, "x", np.zeros((2, 2), np.float32))   # every helper is a no-op


def test_densified_images_are_empty_where_the_sensor_had_no_return(tmp_path):
    from densifier.viz import densify_layout, log_frame, preview_rows, shown
    from superlidar.scan import Scan

    H, W = 24, 60
    I = np.zeros((H, W), np.float32)
    D = np.zeros((H, W), np.float32)
    I[::3, :20:3], D[::3, :20:3] = 0.4, 7.0            # returns only in the left third
    L2 = np.full((H, W), 0.3, np.float32)               # the network fills every pixel
    L3 = np.full((H, W), 0.6, np.float32)
    D2 = np.full((H, W), 9.0, np.float32)
    imgs = shown(I, D, L2, L3, D2)
    # nearest return at column 18: columns 19..22 are within 4 px, 23.. are not
    for k in ("L2", "L3", "D2"):
        assert (imgs[k][:, :23] > 0).all() and (imgs[k][:, 23:] == 0).all()
    rows = preview_rows(imgs)
    assert len(rows) == 4 and rows[3][0, 0] == pytest.approx(9.0 / 40) and rows[2][0, 40] == 0
    scan = Scan(xyz=np.array([[1, 0, 0], [0, 2, 0]], np.float32), intensity=np.array([10, 200], np.float32),
                time=np.zeros(2), stamp=1_700_000_000.0)
    T = np.eye(4)
    T[:3, 3] = (5.0, -2.0, 0.0)
    path = tmp_path / "densify.rrd"
    with viz.recording(path, "superlidar-densify", "densify") as rec:
        viz.set_frame(rec, 4, scan.stamp)
        log_frame(rec, {"pano": imgs}, T, [np.eye(4), T], scan)
        viz.send_layout(rec, viz.blueprint(densify_layout()))
    d = viz.describe(path)
    for k in ("sparse", "L2", "L3"):
        assert d["entities"][f"/densify/pano/{k}"] == ["Image"]
    assert d["entities"]["/densify/pano/D2"] == ["DepthImage"]
    assert {"/densify/world/sensor", "/densify/world/trajectory", "/densify/world/points"} <= set(d["entities"])
    L3_logged = _image(path, "/densify/pano/L3")
    assert (L3_logged[:, 23:] == 0).all() and (L3_logged[:, :23] == 153).all()
    D2_logged = _image(path, "/densify/pano/D2", "DepthImage")
    assert (D2_logged[:, 23:] == 0).all() and (D2_logged[:, :23] == 9.0).all()
    pts = np.asarray(_last(path, "/densify/world/points", "Points3D:positions"))
    assert np.allclose(pts, [[6, -2, 0], [5, 0, 0]])                  # the sweep in the world
    assert [v[2] for v in d["views"] if v[0] == "2D"] == [f"densify/pano/{k}" for k in ("sparse", "L2", "L3", "D2")]
    assert ("3D", "world: sweep, sensor path", "densify/world") in d["views"]


def test_lanes_are_told_apart_by_their_side_of_the_ego():
    from apps.lanes.viz import lane_side

    W = 640
    assert lane_side(np.array([[100, 239], [300, 120]]), W) == "left"
    assert lane_side(np.array([[500, 239], [340, 120]]), W) == "right"
    # a lane curving across the centre far ahead is on the side it starts at near the car
    assert lane_side(np.array([[250, 100], [330, 180], [420, 239]]), W) == "right"


def test_lanes_layout_shows_prediction_and_labels_apart(tmp_path):
    from apps.lanes.viz import lanes_layout, log_summary

    path = tmp_path / "l.rrd"
    with viz.recording(path, "superlidar-lanes", "lanes") as rec:
        log_summary(rec)
        viz.send_layout(rec, viz.blueprint(lanes_layout()))
    d = viz.describe(path)
    names = {v[1]: v for v in d["views"]}
    assert names["front view: predicted lanes"][2] == names["front view: labels"][2] == "lanes/front"
    assert names["front view: depth"][2] == "lanes/front/depth"
    assert names["world: sweep, path, predicted lanes"][:1] == ("3D",)
    assert d["entities"]["/lanes/summary"] == ["TextDocument"]
    assert "left of the ego blue" in _last(path, "/lanes/summary", "TextDocument:text")[0]


def test_ground_truth_moved_into_the_estimate_frame_the_way_the_ate_aligns():
    from apps.loop_closure.evaluate import ate_rmse
    from apps.loop_closure.experiment import gt_in_estimate_frame, session_ate
    from apps.loop_closure.synthetic import pose

    rng = np.random.default_rng(0)
    gt = np.array([pose(x, np.sin(x), 0.1 * x, 10 * x) for x in np.linspace(0, 8, 12)])
    sessions = np.array([0] * 6 + [1] * 6)
    # each session's estimate is the truth in its own frame: a known rigid motion apart
    W = {0: pose(-31.6, -3.6, 0.0, 30.0), 1: pose(4.0, 12.0, 1.0, -75.0)}
    est = np.array([W[s] @ g for s, g in zip(sessions, gt)])
    moved = gt_in_estimate_frame(est, gt, sessions)
    assert np.allclose(moved, est[:, :3, 3], atol=1e-9)
    assert session_ate(est, gt, sessions) < 1e-9
    noisy = est.copy()
    noisy[:, :3, 3] += rng.normal(0, 0.05, (12, 3))
    per = [ate_rmse(noisy[sessions == s], gt[sessions == s]) for s in (0, 1)]
    assert session_ate(noisy, gt, sessions) == pytest.approx(np.sqrt(np.mean(np.square(per))), rel=1e-12)
    # a session of fewer than 3 keyframes is not aligned: left where it is
    short = np.array([0] * 10 + [1] * 2)
    assert np.allclose(gt_in_estimate_frame(est, gt, short)[10:], gt[10:, :3, 3])


@pytest.fixture(scope="module")
def loop_run():
    """A textured room driven around twice, odometry = the truth moved by a known rigid motion
    (the ground truth starts about 30 m from the odometry, as in the issue), ours + ISC."""
    import cv2

    cv2.setNumThreads(1)
    from apps.loop_closure.detect import DetectConfig
    from apps.loop_closure.experiment import make_baselines, run_method
    from apps.loop_closure.keyframes import KeyframeConfig, build_keyframes
    from apps.loop_closure.synthetic import BoxRoom, loop_drive, pose
    from apps.loop_closure.vocabulary import Vocabulary

    room = BoxRoom(lo=(-6.0, -4.5, -0.45), hi=(6.0, 4.5, 2.6), seed=9)
    stamps, poses = loop_drive(4.0, 2.5, speed=3.0, laps=2)
    stamps = stamps + 1_700_000_000.0
    scans = [room.sweep(T, s, 4000, seed=i) for i, (s, T) in enumerate(zip(stamps, poses))]
    W = pose(-31.6, -3.6, 0.0, 30.0)
    bl = make_baselines()
    kf = build_keyframes([scans], KeyframeConfig(distance=3.0, densifier="ip_basic"), methods=("ours", "isc"),
                         baselines=bl, odometry_poses=[[W @ T for T in poses]], progress=False)
    voc = Vocabulary.load(None)
    res = [run_method(kf, m, [(stamps, poses)], voc, DetectConfig(exclusion_s=8, verify_k=4), 3.0, bl)
           for m in ("ours", "isc")]
    return kf, res


def test_loops_recording_shows_every_path_in_one_frame_with_its_colour(loop_run, tmp_path):
    from apps.loop_closure.viz import KIND_COLOURS, LIFT, METHOD_COLOURS, log_loops, loops_layout, world_eye

    kf, res = loop_run
    assert res[0].row["tp"] > 0
    path = tmp_path / "loops.rrd"
    with viz.recording(path, "superlidar-loops", "loops") as rec:
        log_loops(rec, kf, res)
        viz.send_layout(rec, viz.blueprint(loops_layout(eye=world_eye(kf))))
    d = viz.describe(path)
    run_level = ["/loops/world/odometry", "/loops/world/ground_truth", "/loops/world/optimized/ours",
                 "/loops/world/optimized/isc", "/loops/world/loops/ours/true", "/loops/summary"]
    for e in run_level:
        assert d["static"][e], e                      # shown wherever the time cursor is
    assert "/loops/world/loops/ours/false" not in d["entities"]      # no false loop in this room
    odo = kf.poses()[:, :3, 3]
    gt = np.asarray(_last(path, "/loops/world/ground_truth", "LineStrips3D:strips")[0])
    # the truth lies on the odometry (one layer up), not 30 m away
    assert np.allclose(gt, odo + [0, 0, LIFT], atol=1e-3)
    assert np.linalg.norm(kf.poses()[0, :3, 3] - res[0].gt[0, :3, 3]) > 25
    colour = {m: _last(path, f"/loops/world/optimized/{m}", "LineStrips3D:colors")[0] for m in ("ours", "isc")}
    rgba = {m: ((c >> 24) & 255, (c >> 16) & 255, (c >> 8) & 255) for m, c in colour.items()}
    assert rgba == {"ours": METHOD_COLOURS["ours"], "isc": METHOD_COLOURS["isc"]} and rgba["ours"] != rgba["isc"]
    edge = _last(path, "/loops/world/loops/ours/true", "LineStrips3D:colors")[0]
    assert ((edge >> 24) & 255, (edge >> 16) & 255, (edge >> 8) & 255) == KIND_COLOURS["true loop"]
    text = _last(path, "/loops/summary", "TextDocument:text")[0]
    assert "| ours |" in text and "| isc |" in text and "Legend" in text
    assert d["entities"]["/loops/panorama"] == ["EncodedImage"] and not d["static"]["/loops/panorama"]
    assert {"/loops/matches/image", "/loops/matches/inliers", "/loops/world/sensor"} <= set(d["entities"])
    kinds = sorted(v[0] for v in d["views"])
    assert kinds == ["2D", "2D", "2D", "3D", "TextDocument"]
    assert {v[2] for v in d["views"]} == {"loops/world", "loops/panorama", "loops/matches", "loops/pr_curve",
                                          "loops/summary"}


def test_the_demo_joins_its_parts_into_one_recording_with_one_layout(tmp_path):
    import rerun.blueprint as rrb

    parts = []
    for root in ("a", "b"):
        p = tmp_path / f"{root}.rrd"
        with viz.recording(p, f"superlidar-{root}", root) as rec:
            viz.set_frame(rec, 1, 1_700_000_000.0)
            viz.log_image(rec, f"{root}/img", np.zeros((3, 3), np.float32))
            viz.send_layout(rec, viz.blueprint(rrb.Spatial2DView(origin=f"{root}/img")))
        parts.append(p)
    out = tmp_path / "demo.rrd"
    layout = viz.blueprint(*[rrb.Vertical(rrb.Spatial2DView(name=r, origin=f"{r}/img"), name=r) for r in "ab"])
    viz.join_recordings(parts, out, layout)
    d = viz.describe(out)
    assert d["recordings"] == [("superlidar-demo", "demo")]          # one recording, opened whole
    assert {"/a/img", "/b/img", "/a/world", "/b/world"} <= set(d["entities"])
    assert d["layout"]["kind"] == "tabs" and [c["name"] for c in d["layout"]["children"]] == ["a", "b"]
    assert d["timeline"] == "frame"


def test_densify_command_records_its_layout_and_previews_empty_sky(tmp_path):
    """`superlidar densify --rrd` on a short simulated street drive: one frame, recorded under
    ``densify/`` with its layout, and its PNG preview black where the sparse input had no return."""
    from PIL import Image

    from superlidar.cli import main
    from superlidar.sim.simulate import simulate_bag

    res = simulate_bag("street", seed=1001, duration=0.4, out=tmp_path / "bag", condition="night",
                       kind="car", n_stops=0, progress=False)
    out, rrd = tmp_path / "dense", tmp_path / "densify.rrd"
    assert main(["densify", str(res.bag), "--out", str(out), "--set", "frames=3", "--max-frames", "1",
                 "--rrd", str(rrd)]) == 0
    npz = next(out.glob("frame_*.npz"))
    a = np.load(npz)
    empty = viz.no_return(a["sparse_depth"])
    assert 0.05 < empty.mean() < 0.95          # the street's sky and side gaps had no return
    png = np.asarray(Image.open(next(out.glob("frame_*_preview.png"))))
    H = a["sparse_depth"].shape[0]
    for row in (1, 2, 3):                      # L2, L3, D2 rows of the preview
        assert (png[row * H:(row + 1) * H][empty] == 0).all()
        assert (png[row * H:(row + 1) * H][~empty] > 0).mean() > 0.9
    d = viz.describe(rrd)
    assert d["recordings"] == [("superlidar-densify", "densify")] and d["timeline"] == "frame"
    assert [v[2] for v in d["views"]] == ["densify/pano/sparse", "densify/pano/L2", "densify/pano/L3",
                                          "densify/pano/D2", "densify/world"]
    assert (_image(rrd, "/densify/pano/L3")[empty] == 0).all()
    assert d["static"]["/densify/world"] and not d["static"]["/densify/world/points"]
