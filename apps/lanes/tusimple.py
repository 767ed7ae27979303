"""The TuSimple lane format (JSON lines) and the official TuSimple lane metric.

A record is ``{"raw_file": str, "h_samples": [y, ...], "lanes": [[x or -2 per h_sample], ...]}``
(predictions also carry ``"run_time"`` in ms). The metric (TuSimple benchmark ``LaneEval``):

- per ground-truth lane, ``theta = arctan(k)`` with ``k`` the least-squares slope of x on y over
  its valid points, and threshold ``pixel_thresh / cos(theta)``; ``pixel_thresh`` is 20 px on the
  1280-wide TuSimple images, scaled here by ``image_width / 1280``;
- line accuracy of a prediction against a lane = the share of *all* h_samples where
  ``|x_pred - x_gt| < threshold``, missing points (< 0) on either side taken as -100 (so rows
  missing in both count as hits);
- each gt lane takes its best line accuracy over the predictions; below 0.85 it is a false
  negative, otherwise matched; ``FP = len(pred) - matched``;
- with more than 4 gt lanes the worst line accuracy is dropped and one FN forgiven;
- per image: ``acc = sum / max(min(4, n_gt), 1)``, ``FP / len(pred)`` (0 if none),
  ``FN / max(min(n_gt, 4), 1)``; an image with ``len(pred) > n_gt + 2`` (or too slow) scores
  (0, 0, 1). Accuracy, FDR (the FP rate) and FNR are the means over images.

:func:`bench` is the official per-image score exactly (FP = predictions - matched lanes can even
go below 0 when one prediction matches two lanes). :func:`evaluate` averages it over images and
by default first crops each image's h_samples to its labelled rows (see there).
"""

from __future__ import annotations

import json
import os
from dataclasses import asdict, dataclass

import numpy as np

from superlidar.errors import InputError

TUSIMPLE_WIDTH = 1280
PIXEL_THRESH = 20.0
PT_THRESH = 0.85
MAX_RUN_TIME_MS = 20000.0


def read_json_lines(path: str | os.PathLike) -> list[dict]:
    """All records of a TuSimple json-lines file (blank lines skipped)."""
    try:
        text = open(path, encoding="utf-8").read()
    except FileNotFoundError:
        raise InputError(f"lane labels not found: {path}") from None
    except (OSError, UnicodeDecodeError) as exc:
        raise InputError(f"cannot read lane labels {path}: {exc}") from None
    out = []
    for i, line in enumerate(text.splitlines(), 1):
        if not line.strip():
            continue
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            raise InputError(f"{path}:{i}: not a JSON object") from None
        if not isinstance(rec, dict) or "lanes" not in rec or "h_samples" not in rec or "raw_file" not in rec:
            raise InputError(f"{path}:{i}: a TuSimple record needs lanes, h_samples and raw_file")
        if any(len(lane) != len(rec["h_samples"]) for lane in rec["lanes"]):
            raise InputError(f"{path}:{i}: a lane's length differs from h_samples")
        out.append(rec)
    return out


def write_json_lines(path: str | os.PathLike, records: list[dict]) -> None:
    """Write records as json lines, atomically."""
    from superlidar.io.atomic import dumps_json, write_text

    write_text(path, "".join(dumps_json(r, separators=(", ", ": ")) + "\n" for r in records))


def points_to_tusimple(points: np.ndarray, h_samples, image_width: int, end_tol: float = 0.5,
                       visible: np.ndarray | None = None) -> list[float]:
    """x of a lane polyline ``points`` (K, 2) (x, y) at each h_sample row; -2 outside the lane's
    y range (widened by ``end_tol`` px at both ends, x held constant there) or outside the image
    (pixel centres at integer x: the image spans [0, W - 1]). With ``visible`` (K,) bool, -2 also
    on the rows whose nearest point (in y) is not visible (:mod:`apps.lanes.visible`)."""
    hs = np.asarray(h_samples, dtype=np.float64)
    out = np.full(len(hs), -2.0)
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    finite = np.isfinite(pts).all(1)
    vis = None if visible is None else np.asarray(visible, bool).reshape(-1)[finite]
    pts = pts[finite]
    if len(pts) >= 2:
        order = np.argsort(pts[:, 1], kind="stable")
        y, idx = np.unique(pts[order, 1], return_index=True)
        x = pts[order, 0][idx]
        if len(y) >= 2:
            inside = (hs >= y[0] - end_tol) & (hs <= y[-1] + end_tol)
            out[inside] = np.interp(hs[inside], y, x)
            if vis is not None:
                v = vis[order][idx]
                j = np.clip(np.searchsorted(y, hs), 1, len(y) - 1)
                nearest = np.where(np.abs(hs - y[j - 1]) <= np.abs(y[j] - hs), j - 1, j)
                out[~v[nearest]] = -2.0
    out[(out < 0) | (out > image_width - 1)] = -2.0
    return [round(float(v), 1) if v >= 0 else -2 for v in out]


def detection_to_tusimple(lane: dict, h_samples, image_width: int) -> list[float]:
    """:func:`points_to_tusimple` of one detected lane (a dict with ``points`` and, after
    :mod:`apps.lanes.visible`, ``visible``)."""
    return points_to_tusimple(lane["points"], h_samples, image_width, visible=lane.get("visible"))


def tusimple_to_points(lane, h_samples) -> np.ndarray:
    """(K, 2) (x, y) points of one TuSimple lane (its valid entries)."""
    x = np.asarray(lane, dtype=np.float64)
    y = np.asarray(h_samples, dtype=np.float64)
    ok = x >= 0
    return np.stack([x[ok], y[ok]], 1)


def get_angle(xs, y_samples) -> float:
    """Angle of a gt lane: arctan of the least-squares slope of x on y (0 with < 2 points)."""
    xs, ys = np.asarray(xs, dtype=np.float64), np.asarray(y_samples, dtype=np.float64)
    ok = xs >= 0
    xs, ys = xs[ok], ys[ok]
    if len(xs) < 2 or np.ptp(ys) == 0:
        return 0.0
    yc = ys - ys.mean()
    k = float((yc * (xs - xs.mean())).sum() / (yc * yc).sum())
    return float(np.arctan(k))


def pixel_threshold(image_width: int = TUSIMPLE_WIDTH) -> float:
    """TuSimple's 20 px at 1280 wide, scaled to ``image_width``."""
    return PIXEL_THRESH * image_width / TUSIMPLE_WIDTH


def lane_threshold(gt, y_samples, image_width: int = TUSIMPLE_WIDTH) -> float:
    """The x tolerance of gt lane ``gt``: :func:`pixel_threshold` / cos(its angle)."""
    return pixel_threshold(image_width) / np.cos(get_angle(gt, y_samples))


def line_accuracy(pred, gt, thresh: float) -> float:
    p = np.asarray(pred, dtype=np.float64)
    g = np.asarray(gt, dtype=np.float64)
    p = np.where(p >= 0, p, -100.0)
    g = np.where(g >= 0, g, -100.0)
    return float(np.sum(np.abs(p - g) < thresh) / len(g))


def bench(pred: list, gt: list, y_samples, run_time_ms: float = 0.0,
          image_width: int = TUSIMPLE_WIDTH) -> tuple[float, float, float]:
    """(accuracy, FP rate, FN rate) of one image (TuSimple ``LaneEval.bench``)."""
    if any(len(p) != len(y_samples) for p in pred):
        raise InputError("a predicted lane's length differs from h_samples")
    if run_time_ms > MAX_RUN_TIME_MS or len(gt) + 2 < len(pred):
        return 0.0, 0.0, 1.0
    threshs = [lane_threshold(g, y_samples, image_width) for g in gt]
    line_accs, fn, matched = [], 0.0, 0.0
    for g, th in zip(gt, threshs):
        accs = [line_accuracy(p, g, th) for p in pred]
        best = max(accs) if accs else 0.0
        if best < PT_THRESH:
            fn += 1
        else:
            matched += 1
        line_accs.append(best)
    fp = len(pred) - matched
    if len(gt) > 4 and fn > 0:
        fn -= 1
    s = sum(line_accs)
    if len(gt) > 4:
        s -= min(line_accs)
    return (s / max(min(4.0, len(gt)), 1.0), fp / len(pred) if pred else 0.0,
            fn / max(min(len(gt), 4.0), 1.0))


@dataclass
class LaneScores:
    accuracy: float
    fdr: float
    fnr: float
    f1: float
    fps: float | None
    images: int

    def as_dict(self) -> dict:
        return asdict(self)


def labelled_span(gt: dict) -> slice:
    """The h_samples from the first to the last row where some gt lane has a point."""
    valid = np.zeros(len(gt["h_samples"]), bool)
    for lane in gt["lanes"]:
        valid |= np.asarray(lane, dtype=np.float64) >= 0
    if not valid.any():
        return slice(0, len(valid))
    k = np.flatnonzero(valid)
    return slice(int(k[0]), int(k[-1]) + 1)


def evaluate(preds: list[dict], gts: list[dict], image_width: int = 480,
             crop_to_labels: bool = True) -> LaneScores:
    """Score prediction records against gt records (matched by ``raw_file``).

    Every gt image needs a prediction (as the official evaluator demands). ``fps`` is
    ``1000 / mean(run_time)`` when the predictions carry ``run_time`` (ms), else None.
    ``crop_to_labels``: score each image on the h_samples between its first and last labelled
    row. TuSimple's own h_samples start where its lanes start (rows 160/240 of 720); ours cover
    the whole 240-row view while lanes fill its lower part, so without the crop the rows missing
    in both a label and a prediction would let any short prediction "match" a short lane.
    """
    by_file = {p["raw_file"]: p for p in preds}
    if not gts:
        raise InputError("no ground-truth lane records to score")
    missing = [g["raw_file"] for g in gts if g["raw_file"] not in by_file]
    if missing:
        raise InputError(f"no prediction for {len(missing)} labelled image(s), e.g. {missing[0]}")
    acc = fp = fn = 0.0
    times = []
    for g in gts:
        p = by_file[g["raw_file"]]
        rt = float(p.get("run_time", 0.0))
        if "run_time" in p:
            times.append(rt)
        sl = labelled_span(g) if crop_to_labels else slice(None)
        a, f_p, f_n = bench([l[sl] for l in p["lanes"] if len(l) == len(g["h_samples"])] +
                            [l for l in p["lanes"] if len(l) != len(g["h_samples"])],
                            [l[sl] for l in g["lanes"]], g["h_samples"][sl], rt, image_width)
        acc, fp, fn = acc + a, fp + f_p, fn + f_n
    n = len(gts)
    acc, fp, fn = acc / n, fp / n, fn / n
    prec, rec = 1.0 - fp, 1.0 - fn
    f1 = 2 * prec * rec / (prec + rec) if prec + rec > 0 else 0.0
    fps = 1000.0 / float(np.mean(times)) if times and np.mean(times) > 0 else None
    return LaneScores(acc, fp, fn, f1, fps, n)
