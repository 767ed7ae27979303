"""Lane detection on a drive bag: odometry fusion -> front view -> densifier -> LaneATT.

Every sweep of the bag is registered with KISS-ICP; the newest ``--frames`` sweeps are fused into
its frame (paper Eq. 4), projected to the front virtual camera, densified by the views densifier
(L3 and D2) and fed to the lane model. Writes to ``--out``: ``predictions.json`` (TuSimple json
lines, ``raw_file`` = ``frame_<index of the newest sweep>``, ``run_time`` = lane-model ms),
``lanes_world.json`` (per frame, the lanes in 3D world coordinates: each lane pixel back-projected
with the densified depth and moved by the odometry pose), ``replay.json`` (timings) and, with
``--labels``, ``metrics.json`` (TuSimple accuracy, FDR, FNR). ``--labels`` is either TuSimple
json lines with the same ``raw_file`` names, or the simulator's ``<bag>.lanes.json`` (3D world
lanes; ground-truth poses from ``<bag>.gt.tum``; each frame's labels are projected as the
dataset builder does, visibility judged on the scene's own ray-cast depth at the true pose, never
on the densifier's: :class:`WorldLaneLabels`). ``--rrd`` records the dense
view with the detected lanes drawn on it, the lanes in 3D, the fused points and the trajectory.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from apps.lanes.labels import merge_double_lines
from superlidar.errors import InputError
from superlidar.odometry import STEADY_HISTORY, VERTICAL_HISTORY
from superlidar.precision import PRECISIONS_INT8, bf16_supported

WEIGHTS = Path(__file__).resolve().parents[2] / "weights" / "lanes_laneatt.pt"


PIPELINE_NMS = 55.0
"""The NMS threshold of the replay and the benchmark (lane distance in px at 640 wide; the
trainer's validation keeps the model's own, ``LaneATTConfig.nms_thres``). After the refinement
has moved lanes onto the paint, two detections of one line agree more closely, and a wider
suppression pays: on the validation split F1 0.803 at 45 px, 0.818 at 55, 0.816 at 60 (the
train split: 0.830 / 0.839 / 0.835; EVALUATION.md, Lanes)."""


PIPELINE_FAR_END = 1.5
"""Pixel rows added to every decoded lane's far (upper) end. The labels' ends fall on every
second row (the TuSimple ``h_samples``), the model regresses the last labelled row with a few
rows of scatter, and a labelled row counts only where the lane reaches it: the matched lanes of
the thirteenth lane model ended 0.5 rows short of the labelled far end (median, val and test),
so half of them missed the last labelled row. The visibility step then cuts an extension the
sensor cannot see. On the validation split (``evaluation/lanes_postprocess.py``), that model:
accuracy 94.05 % with none, 94.32 / 94.34 / 94.30 / 94.29 % at 1 / 1.5 / 2 / 3 rows; the
fourteenth (shipped): 94.06 / 94.33 / 94.38 / 94.35 / 94.30 % at 0 / 1 / 1.5 / 2 / 3 rows
(EVALUATION.md, Lanes)."""


# -- the per-frame pipeline ------------------------------------------------------------------
def rig_from_projection(projection: dict | None):
    """The front-view rig of a dataset manifest's ``projection`` (the default rig without one)."""
    import dataclasses

    from superlidar.projection import VirtualCameraRig

    views = (projection or {}).get("views", {})
    names = {f.name for f in dataclasses.fields(VirtualCameraRig)}
    kw = {k: (tuple(v) if isinstance(v, list) else v) for k, v in views.items() if k in names}
    return VirtualCameraRig(**kw)


@dataclass
class FrameLanes:
    intensity: np.ndarray            # the view fed to the model (L3 or sparse), [0, 1]
    depth: np.ndarray                # its depth (m)
    lanes: list                      # decoded lanes (dicts with "points", "score")
    ms: dict = field(default_factory=dict)
    sparse_depth: np.ndarray | None = None   # the projected view's depth before densifying (m)


class LanePipeline:
    """Front view of a fused scan -> (densifier) -> lane model -> lanes."""

    def __init__(self, weights=None, densifier=None, source: str | None = None, precision: str = "auto",
                 conf: float | None = None, refine: bool = True, visibility: bool = True,
                 nms: float = PIPELINE_NMS, far_end: float = PIPELINE_FAR_END):
        import torch

        from apps.lanes.model import load_checkpoint

        if conf is not None and not 0.0 < conf < 1.0:
            raise InputError(f"conf must be between 0 and 1 (a lane's softmax score), got {conf}")
        if not nms > 0:
            raise InputError(f"nms must be a positive distance in pixels, got {nms}")
        if not (math.isfinite(far_end) and far_end >= 0):
            raise InputError(f"far_end must be a finite number of pixel rows, 0 or more, got {far_end}")
        path = Path(weights) if weights else WEIGHTS
        if not path.is_file():
            raise InputError(f"no lane weights at {path}; train them with `superlidar train lanes`"
                             " or pass --weights")
        self.path = path
        self.model, ck = load_checkpoint(path)
        self.model.fuse_for_inference().to(memory_format=torch.channels_last)
        self.precision = self._set_precision(precision)
        self.rig = rig_from_projection(ck.get("projection"))
        if (self.rig.height, self.rig.width) != (self.model.cfg.img_h, self.model.cfg.img_w):
            raise InputError(f"{path}: model input {self.model.cfg.img_h}x{self.model.cfg.img_w} "
                             f"differs from the view {self.rig.height}x{self.rig.width}")
        if source is None:  # what the model was fine-tuned on, where the replay can make it
            trained = (ck.get("sources") or ["densified"])[-1]
            source = trained if trained in ("densified", "densified-l2", "sparse") else "densified"
        self.source, self.conf, self.refine, self.visibility = source, conf, refine, visibility
        self.nms, self.far_end = float(nms), float(far_end)
        self.densifier = None
        if source.startswith("densified"):
            from apps.lanes.data import load_densifier

            self.densifier = densifier if densifier is not None and not isinstance(densifier, (str, Path)) \
                else load_densifier(densifier, int8=self.precision == "int8")

    def _set_precision(self, precision: str) -> str:
        """``precision`` (auto, bf16, fp32, int8) resolved, the backbone quantized for int8 (and
        then the views densifier's inner blocks too, where they have a calibration)."""
        from apps.lanes.quantize import calibration_path, load_calibration, quantize_model

        if precision not in PRECISIONS_INT8:
            raise InputError(f"precision {precision!r}: choose {', '.join(PRECISIONS_INT8)}")
        if precision == "auto" and bf16_supported("cpu"):
            return "bf16"
        if precision in ("auto", "int8"):
            observers = load_calibration(self.path, say_stale=precision == "auto")
            if observers is not None:
                quantize_model(self.model, observers)
                return "int8"
            if precision == "int8":
                raise InputError(f"no int8 calibration for {self.path.name} (looked for "
                                 f"{calibration_path(self.path)}); make one with `superlidar "
                                 f"quantize lanes --data DIR --weights {self.path}`")
            return "fp32"
        return precision

    @property
    def bf16(self) -> bool:
        return self.precision == "bf16"

    def warm_up(self) -> float:
        """Run the densifier and the lane model once on an empty view, so that the first frame
        of a stream does not pay for their first call (oneDNN builds its kernels for each new
        shape then: on 2 threads of an AVX2 EPYC, in a fresh process, the first views densification
        took 16-38 ms more than the next ones, the first lane network call 0-14 ms more;
        ``benchmarks/lanes_first_call.py`` in git at 2647261). Returns the seconds it took."""
        t = time.perf_counter()
        H, W = self.model.cfg.img_h, self.model.cfg.img_w
        inten, depth = np.zeros((H, W), np.float32), np.zeros((H, W), np.float32)
        if self.densifier is not None:
            self.densifier.densify(inten, depth)
        from apps.lanes.model import encode_input

        self.network(encode_input(inten, depth))
        return time.perf_counter() - t

    def detect(self, intensity: np.ndarray, depth: np.ndarray, paint: np.ndarray | None = None
               ) -> tuple[list, float]:
        """Lanes of one view (intensity [0, 1], depth m) and the lane-model time in ms (the
        input encoding and the refinement included); ``paint``: see :meth:`detect_encoded`."""
        from apps.lanes.model import encode_input

        t = time.perf_counter()
        lanes, _ = self.detect_encoded(encode_input(intensity, depth), paint)
        return lanes, 1000 * (time.perf_counter() - t)

    def detect_encoded(self, x: np.ndarray, paint: np.ndarray | None = None) -> tuple[list, float]:
        """Lanes of one encoded (2, H, W) network input and the lane-model time in ms.

        With ``refine``, the lanes are then moved onto the paint ridge of ``paint`` (H, W) in
        [0, 1]: the compensated view L3 where there is one (the paint stands out more there:
        ``apps/lanes/refine.py``), else the view the model saw. With ``visibility``, each lane's
        points get a ``visible`` mask: where the view's depth shows the road
        (``apps/lanes/visible.py``; the TuSimple output leaves the hidden rows absent), on
        densified views only."""
        t = time.perf_counter()
        lanes = self.after_network(self.network(x), x, paint)
        return lanes, 1000 * (time.perf_counter() - t)

    def network(self, x: np.ndarray) -> dict:
        """The lane model's raw outputs for one encoded (2, H, W) input (batch of one)."""
        import torch

        xt = torch.from_numpy(np.asarray(x, np.float32))[None].contiguous(memory_format=torch.channels_last)
        with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=self.bf16):
            return self.model(xt)

    def after_network(self, out: dict, x: np.ndarray, paint: np.ndarray | None = None,
                      nms: float | None = None, refine_cfg=None) -> list:
        """The lanes of :meth:`network`'s outputs for input ``x``: decoded (``self.conf``,
        ``nms`` px at 640 wide, None: ``self.nms``), refined and marked visible as
        :meth:`detect_encoded` says (``refine_cfg``: a :class:`apps.lanes.refine.RefineConfig`,
        None: its defaults). Each lane reaches ``self.far_end`` px rows farther up than the model
        said (:data:`PIPELINE_FAR_END`)."""
        if self.far_end:
            out = dict(out, length=out["length"] + self.far_end / self.model.cfg.strip_px)
        lanes = self.model.decode(out, conf_threshold=self.conf,
                                  nms_thres=self.nms if nms is None else nms)[0]
        if self.refine:
            from apps.lanes.refine import refine_lanes

            img = x[0] if paint is None else np.clip(np.nan_to_num(paint), 0.0, 1.0)
            lanes = refine_lanes(np.asarray(img, np.float32), lanes, refine_cfg)
        if self.visibility and self.densifier is not None:   # a sparse view has no road to fit
            from apps.lanes.model import DEPTH_SCALE
            from apps.lanes.visible import mark_visible

            # the depth channel as the model saw it (clipped at DEPTH_SCALE, 40 m)
            lanes = mark_visible(lanes, np.asarray(x[1], np.float32) * DEPTH_SCALE, self.rig)
        return lanes

    def process(self, fused) -> FrameLanes:
        ms = {}
        t = time.perf_counter()
        proj = self.rig.project_view(fused.xyz, fused.intensity, "front")
        ms["project"] = 1000 * (time.perf_counter() - t)
        inten, depth, paint = proj.intensity, proj.depth, None
        if self.densifier is not None:
            t = time.perf_counter()
            d = self.densifier.densify(inten, depth)
            inten = d.intensity if self.source == "densified" else d.raw_intensity
            depth, paint = d.depth, d.intensity
            ms["densify"] = 1000 * (time.perf_counter() - t)
        lanes, ms["lanes"] = self.detect(inten, depth, paint)
        return FrameLanes(inten, depth, lanes, ms, sparse_depth=proj.depth)

    def lanes_3d(self, frame: FrameLanes, world_T_sensor: np.ndarray) -> list[np.ndarray]:
        """Each lane's pixels back-projected with the view's depth, in world coordinates."""
        H, W = frame.depth.shape
        T = np.asarray(world_T_sensor, dtype=np.float64)
        out = []
        for lane in frame.lanes:
            pts = lane["points"]
            if len(pts) < 2:
                continue
            r = np.clip(np.rint(pts[:, 1]).astype(int), 0, H - 1)
            c = np.clip(np.rint(pts[:, 0]).astype(int), 0, W - 1)
            d = frame.depth[r, c]
            ok = d > 0
            if ok.sum() < 2:
                continue
            # lane x/y have pixel centres at integers; the rig's continuous centres are at +0.5
            b = self.rig.bearings(pts[ok, 1] + 0.5, pts[ok, 0] + 0.5, "front")
            p = b * d[ok, None]
            out.append(p @ T[:3, :3].T + T[:3, 3])
        return out


def draw_lanes(intensity: np.ndarray, lanes: list, thickness: int = 2, labels: list | None = None,
               gain: float = 1.0) -> np.ndarray:
    """(H, W, 3) uint8 picture of the view (times ``gain``) with the lanes drawn on it in their
    side's colour (:data:`apps.lanes.viz.PREDICTION_COLOURS`) and ``labels`` (lanes with
    "points") as thin white lines."""
    import cv2

    from apps.lanes.viz import PREDICTION_COLOURS, lane_side

    g = (np.clip(np.nan_to_num(intensity) * gain, 0, 1) * 255 + 0.5).astype(np.uint8)
    img = np.ascontiguousarray(np.repeat(g[..., None], 3, -1))
    for lane in labels or []:
        pts = np.round(np.asarray(lane["points"])).astype(np.int32)
        if len(pts) >= 2:
            cv2.polylines(img, [pts], False, (255, 255, 255), 1)
    for lane in lanes:
        pts = np.round(np.asarray(lane["points"])).astype(np.int32)
        if len(pts) >= 2:
            colour = PREDICTION_COLOURS[lane_side(lane["points"], img.shape[1])]
            cv2.polylines(img, [pts], False, colour, thickness)
    return img


class WorldLaneLabels:
    """Per-frame TuSimple labels from 3D world lanes and the ground-truth trajectory; a lane
    point is visible where the simulated scene's ray-cast front view (the scene rebuilt from the
    file's ``truth``, agents where they were) shows it, the rule of the lane dataset's labels:
    ground truth from geometry, never from the densifier under test."""

    def __init__(self, lanes_json: Path, gt_tum: Path, rig):
        from superlidar.odometry import read_tum
        from superlidar.sim.simulate import EPOCH
        from superlidar.sim.scenes import scene_from_truth

        try:
            doc = json.loads(Path(lanes_json).read_text())
            self.lanes = merge_double_lines(doc["lanes"], doc.get("styles"))
        except (OSError, KeyError, ValueError, TypeError) as exc:
            raise InputError(f"cannot read world lanes {lanes_json}: {exc}") from None
        if "truth" not in doc:
            raise InputError(f"{lanes_json}: no scene to judge the labels' visibility on (written "
                             f"by an older simulator); simulate the bag again")
        if not Path(gt_tum).exists():
            raise InputError(f"world lanes need the ground-truth trajectory {gt_tum}")
        self.scene = scene_from_truth(doc["truth"])
        self.condition = doc.get("condition", "night")
        self.t_offset = float(doc.get("t_offset", EPOCH))
        self.stamps, self.poses = read_tum(gt_tum)
        self.rig = rig
        self._sim = None
        self._done: dict = {}

    def record(self, raw_file: str, stamp: float, seed: int = 0) -> dict:
        """The labels of the frame whose newest sweep has header ``stamp`` (cached by name;
        ``seed``: of the ray cast's draws through leaves, the frame's sweep index as the lane
        dataset's builder has it)."""
        from apps.lanes.labels import geometry_labels
        from superlidar.odometry import interpolate_poses
        from superlidar.sim.dataset import GT_TIME_OFFSET, H_SAMPLES

        if raw_file not in self._done:
            if self._sim is None:
                from superlidar.sim.lidar import LidarSimulator

                self._sim = LidarSimulator(self.scene, condition=self.condition, noise=False)
            t = stamp + GT_TIME_OFFSET
            pose = interpolate_poses(self.stamps, self.poses, np.array([t]))[0]
            lanes, _ = geometry_labels(self._sim, self.lanes, pose, self.rig, t - self.t_offset, seed)
            self._done[raw_file] = {"lanes": lanes, "h_samples": list(H_SAMPLES), "raw_file": raw_file}
        return self._done[raw_file]


def _labels_for(path: str, bag: str, rig):
    """(records by raw_file, None) for TuSimple labels, or (None, WorldLaneLabels)."""
    from apps.lanes.tusimple import read_json_lines

    p = Path(path)
    if not p.exists():
        raise InputError(f"labels not found: {p}")
    try:
        whole = json.loads(p.read_text())
    except (json.JSONDecodeError, UnicodeDecodeError):
        whole = None
    if isinstance(whole, dict) and "lanes" in whole and "h_samples" not in whole:
        gt = Path(str(bag).rstrip("/") + ".gt.tum")
        return None, WorldLaneLabels(p, gt, rig)
    return {r["raw_file"]: r for r in read_json_lines(p)}, None


# -- the whole replay --------------------------------------------------------------------------
@dataclass
class ReplayResult:
    predictions: list
    labels: list
    lanes_world: list
    frames: int
    seconds: float
    ms: dict
    scores: object = None
    first_frame_s: float = 0.0      # from the start to the first frame's lanes (N sweeps read)
    warm_up_s: float = 0.0          # before the start: the networks' first call (LanePipeline.warm_up)
    positions: np.ndarray | None = None   # (N, 3) the sensor's path, every fused sweep's position

    @property
    def hz(self) -> float:
        """Frames a second over the whole replay, the start (the first N sweeps) included."""
        return self.frames / self.seconds if self.seconds > 0 else 0.0

    @property
    def steady_hz(self) -> float:
        """Frames a second after the first: the rate a long drive runs at."""
        rest = self.seconds - self.first_frame_s
        return (self.frames - 1) / rest if self.frames > 1 and rest > 0 else 0.0

    @property
    def lane_fps(self) -> float:
        t = [p["run_time"] for p in self.predictions]
        return 1000.0 / float(np.mean(t)) if t else 0.0


def replay_bag(bag, pipeline: LanePipeline, labels: str | None = None, topic: str | None = None,
               frames: int = 5, stride: int = 1, max_frames: int | None = None, rec=None,
               progress: bool = True, previews: int = 0, preview_dir: Path | None = None,
               prefetch: bool = True, fuse: str = "odometry", imu_topic: str | None = None,
               steady: int = STEADY_HISTORY, vertical: int = VERTICAL_HISTORY) -> ReplayResult:
    """Run the pipeline over a bag; score against ``labels`` when given (a file, or a
    :class:`WorldLaneLabels` whose ray casts several replays of one bag share); with ``previews``
    k > 0 write every k-th frame's picture to ``preview_dir``. With ``prefetch`` the next sweeps are
    read, registered and fused on a second thread while the networks run (the same frames).
    ``fuse``: ``odometry`` (whole sweeps), ``imu`` (point by point with the bag's gyro,
    :func:`superlidar.accumulate.fuse_deskewed`) or ``auto`` (imu where the bag has an IMU:
    :func:`superlidar.fusion.resolve_fusion`); ``steady``: the imu fusion's
    :func:`superlidar.odometry.steady_positions` history (0: KISS-ICP's positions), ``vertical``
    its accelerometer height's (0: off)."""
    from tqdm import tqdm

    from apps.lanes.tusimple import detection_to_tusimple, evaluate
    from superlidar import viz
    from superlidar.io import read_scans
    from superlidar.fusion import check_steady, fused_frames, prefetched, resolve_fusion

    if frames < 1 or stride < 1:
        raise InputError("--frames and --stride must be at least 1")
    if not Path(bag).exists():
        raise InputError(f"{bag}: no such bag")
    if labels is None or isinstance(labels, WorldLaneLabels):   # a WorldLaneLabels: shared by replays
        by_file, world = None, labels
    else:
        by_file, world = _labels_for(labels, bag, pipeline.rig)
    from superlidar.sim.dataset import H_SAMPLES

    W = pipeline.model.cfg.img_w
    preds, gts, world_lanes, poses, stamps = [], [], [], [], []
    ms_all: dict = {}
    n, first_frame_s = 0, 0.0
    warm_up_s = pipeline.warm_up()   # like the model loading, before the stream starts
    t_start = time.perf_counter()
    t_prev = t_start
    scans = tqdm(read_scans(bag, topic=topic), desc="lanes", unit="sweep", disable=None if progress else True)
    fuse, gyro = resolve_fusion(bag, fuse, frames, imu_topic)
    stream = fused_frames(scans, frames, fuse, gyro=gyro, steady=check_steady(steady),
                          vertical=check_steady(vertical, "--vertical"))
    if prefetch:
        stream = prefetched(stream)
    for k, (i, scan, fused, T) in enumerate(stream):
        poses.append(T)
        if k % stride:
            t_prev = time.perf_counter()
            continue
        ms = {"waiting for the next fused sweep" if prefetch else "read+odometry+fuse":
              1000 * (time.perf_counter() - t_prev)}
        fr = pipeline.process(fused)
        ms.update(fr.ms)
        name = f"frame_{i:06d}"
        gt = None
        if by_file is not None:
            gt = by_file.get(name)
        elif world is not None and (rec is not None or (previews and preview_dir is not None
                                                        and n % previews == 0)):
            gt = world.record(name, scan.stamp, i)   # drawn now (labels are scored after the loop)
        stamps.append((name, float(scan.stamp), i))
        hs = gt["h_samples"] if gt is not None else list(H_SAMPLES)
        lanes_ts = [l for l in (detection_to_tusimple(d, hs, W) for d in fr.lanes)
                    if any(v >= 0 for v in l)]
        preds.append({"lanes": lanes_ts, "h_samples": hs, "raw_file": name,
                      "run_time": round(fr.ms["lanes"], 3)})
        if gt is not None and by_file is not None:
            gts.append(gt)
        l3d = pipeline.lanes_3d(fr, T)
        world_lanes.append({"raw_file": name, "stamp": float(scan.stamp),
                            "lanes_world": [np.round(l, 3).tolist() for l in l3d]})
        if previews and preview_dir is not None and n % previews == 0:
            from apps.lanes.tusimple import tusimple_to_points
            from superlidar.io.atomic import png_bytes

            gl = [{"points": tusimple_to_points(l, gt["h_samples"])} for l in gt["lanes"]] if gt else []
            pic = draw_lanes(fr.intensity, fr.lanes, labels=gl, gain=2.0)
            (Path(preview_dir) / f"{name}.png").write_bytes(png_bytes(pic[..., ::-1]))
        if rec is not None:
            from apps.lanes.tusimple import tusimple_to_points
            from apps.lanes.viz import log_frame

            t = time.perf_counter()
            viz.set_frame(rec, i, scan.stamp)
            gl = None if gt is None else [{"points": tusimple_to_points(l, gt["h_samples"])} for l in gt["lanes"]]
            log_frame(rec, pipeline, fr, fused, T, poses, gl)
            ms["rerun"] = 1000 * (time.perf_counter() - t)
        for key, v in ms.items():
            ms_all.setdefault(key, []).append(v)
        n += 1
        t_prev = time.perf_counter()
        if n == 1:
            first_frame_s = t_prev - t_start
        if max_frames is not None and n >= max_frames:
            break
    seconds = time.perf_counter() - t_start
    if n == 0:
        raise InputError(f"{bag}: fewer than {frames} sweeps, no frame to detect lanes on")
    if world is not None:   # ray cast after the timed loop: the labels cost the replay nothing
        gts = [world.record(*frame) for frame in stamps]
    res = ReplayResult(preds, gts, world_lanes, n, seconds,
                       {k: float(np.median(v)) for k, v in ms_all.items()}, first_frame_s=first_frame_s,
                       warm_up_s=warm_up_s, positions=np.array([p[:3, 3] for p in poses]))
    if labels is not None:
        if not gts:
            raise InputError(f"{labels}: no label matches a replayed frame (raw_file frame_NNNNNN)")
        scored = [p for p in preds if p["raw_file"] in {g["raw_file"] for g in gts}]
        res.scores = evaluate(scored, gts, W)
    if rec is not None:
        from apps.lanes.viz import lanes_layout, log_summary

        log_summary(rec, res.scores, res.frames)
        viz.send_layout(rec, viz.blueprint(lanes_layout(labels=labels is not None,
                                                        eye=viz.eye_behind(res.positions))))
    return res
