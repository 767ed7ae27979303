"""The lane replay in Rerun: its layout and what goes in it.

Under ``lanes/``: the front view the lane model saw (empty where the sensor had no return), the
predicted lanes and the labels drawn over it as 2D lines in two views, the view's depth, and the
3D world with the fused sweep, the sensor path and axes and the predicted lanes; every lane
coloured by its side of the ego (left or right of the view's centre column); a text panel with
the legend and, at the end, the scores.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from superlidar import viz

ROOT = "lanes"
SIDES = ("left", "right")
# predictions saturated, labels pale: the same hue per side, told apart at a glance
PREDICTION_COLOURS = {"left": (0, 160, 255), "right": (255, 130, 0)}
LABEL_COLOURS = {"left": (170, 225, 255), "right": (255, 215, 160)}
PREDICTION_WIDTH, LABEL_WIDTH = 2.5, 1.2          # UI points
MAX_POINTS = 20000                                # of each fused sweep in the 3D world


def lane_side(points: np.ndarray, width: int) -> str:
    """``left`` or ``right``: the side of the ego a lane lies on, from its point nearest the car
    (the lowest in the view): left of the centre column is left of the sensor (y > 0)."""
    p = np.asarray(points, np.float64).reshape(-1, 2)
    if not len(p):
        return "left"
    x = p[np.argmax(p[:, 1]), 0]
    return "left" if x < width / 2 else "right"


def _by_side(lanes: list, width: int) -> dict[str, list]:
    out = {s: [] for s in SIDES}
    for lane in lanes:
        pts = np.asarray(lane["points"], np.float64).reshape(-1, 2)
        if len(pts) >= 2:
            out[lane_side(pts, width)].append(lane)
    return out


def _strips2d(rec, entity: str, lanes: list, colour, width: float) -> None:
    import rerun as rr

    # lane x/y have pixel centres at integers; the viewer's at +0.5
    strips = [np.asarray(l["points"], np.float32).reshape(-1, 2) + 0.5 for l in lanes]
    rec.log(entity, rr.LineStrips2D(strips, colors=[colour], radii=rr.Radius.ui_points(width / 2)))


def log_frame(rec, pipeline, fr, fused, T, poses, labels: list | None = None) -> None:
    """One replayed frame (the caller set its time): ``fr`` the pipeline's ``FrameLanes``,
    ``fused`` the fused sweep in the sensor frame, ``T`` its pose, ``poses`` the path so far,
    ``labels`` the frame's labelled lanes (dicts with "points") or None."""
    if rec is None:
        return
    F, W = f"{ROOT}/front", viz.world(ROOT)
    H, width = fr.depth.shape
    empty = None if fr.sparse_depth is None or pipeline.densifier is None else viz.no_return(fr.sparse_depth)
    viz.log_image(rec, f"{F}/image", fr.intensity, empty)
    viz.log_depth(rec, f"{F}/depth", fr.depth, empty)
    pred = _by_side(fr.lanes, width)
    gl = _by_side(labels or [], width)
    for s in SIDES:
        _strips2d(rec, f"{F}/prediction/{s}", pred[s], PREDICTION_COLOURS[s], PREDICTION_WIDTH)
        if labels is not None:
            _strips2d(rec, f"{F}/labels/{s}", gl[s], LABEL_COLOURS[s], LABEL_WIDTH)
        l3d = pipeline.lanes_3d(dataclasses.replace(fr, lanes=pred[s]), T)
        viz.log_lines3d(rec, f"{W}/lanes/{s}", l3d, PREDICTION_COLOURS[s], radius=0.08)
    viz.log_pose(rec, f"{W}/sensor", T)
    viz.log_trajectory(rec, f"{W}/trajectory", poses)
    step = max(1, len(fused) // MAX_POINTS)
    viz.log_points(rec, f"{W}/points", fused.xyz[::step] @ T[:3, :3].T + T[:3, 3],
                   fused.intensity[::step] / 255.0)


def summary_markdown(scores=None, frames: int | None = None) -> str:
    """The legend and, when scored, the TuSimple scores."""
    lines = ["### Lanes", ""]
    if scores is not None:
        lines += ["| accuracy | FDR | FNR | frames |", "|---|---|---|---|",
                  f"| {scores.accuracy:.3f} | {scores.fdr:.3f} | {scores.fnr:.3f} | {frames or '-'} |", ""]
    lines += ["### Legend", "",
              "- **prediction**: left of the ego blue, right orange (thick; also in 3D)",
              "- **label**: left pale blue, right pale orange (thin)",
              "- **front view**: what the lane model saw; black: no return within 4 px",
              "- **depth**: turbo, metres; dark where there is none"]
    return "\n".join(lines) + "\n"


def log_summary(rec, scores=None, frames: int | None = None) -> None:
    viz.log_text(rec, f"{ROOT}/summary", summary_markdown(scores, frames))


def lanes_layout(root: str = ROOT, labels: bool = True, eye=None):
    """The lane replay's views (a container, for :func:`superlidar.viz.blueprint`); ``eye``:
    the world view's (:func:`superlidar.viz.eye_behind` the sensor path)."""
    import rerun.blueprint as rrb

    F = f"{root}/front"
    front = [rrb.Spatial2DView(name="front view: predicted lanes", origin=F,
                               contents=[f"+ {F}/image", f"+ {F}/prediction/**"])]
    if labels:
        front.append(rrb.Spatial2DView(name="front view: labels", origin=F,
                                       contents=[f"+ {F}/image", f"+ {F}/labels/**"]))
    front.append(rrb.Spatial2DView(name="front view: depth", origin=f"{F}/depth"))
    return rrb.Horizontal(
        rrb.Vertical(*front),
        rrb.Vertical(viz.world_view(root, "world: sweep, path, predicted lanes", eye),
                     rrb.TextDocumentView(name="legend and scores", origin=f"{root}/summary"),
                     row_shares=[2.4, 1.3]),
        column_shares=[1, 1], name="lanes")
