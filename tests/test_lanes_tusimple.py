"""The TuSimple metric on the real TuSimple labels, against values worked out by hand."""

import json
from pathlib import Path

import numpy as np
import pytest

from apps.lanes.tusimple import bench, evaluate, get_angle, points_to_tusimple, read_json_lines, \
    write_json_lines
from superlidar.errors import InputError

LABELS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "real" / "tusimple_labels" / "label_data.json"


@pytest.fixture(scope="module")
def records():
    if not LABELS.exists():
        pytest.skip("real TuSimple labels not present")
    return read_json_lines(LABELS)


def shifted(lane, dx, rows=None):
    """The lane with dx added at its valid points (only at indices `rows` if given)."""
    out = list(lane)
    for i, x in enumerate(lane):
        if x >= 0 and (rows is None or i in rows):
            out[i] = x + dx
    return out


def test_file_reads_as_documented(records):
    assert len(records) == 2858                          # PROVENANCE.md
    assert all(r["h_samples"] == list(range(240, 711, 10)) for r in records)
    assert all(len(r["lanes"]) == 4 for r in records)


def test_labels_against_themselves_score_perfectly(records):
    s = evaluate(records, records, image_width=1280)
    assert (s.accuracy, s.fdr, s.fnr, s.f1, s.images) == (1.0, 0.0, 0.0, 1.0, 2858)


def test_first_image_lanes_worked_by_hand(records):
    r = records[0]
    g, h = r["lanes"], r["h_samples"]
    # lane 0: valid at h_samples 4..47 (44 points) going from x=632 at y=280 to 299 at y=710;
    # slope ~ -7.75 px/row -> theta = atan(-0.775), threshold 20 / cos theta = 25.3 px
    x0 = np.array(g[0])
    assert (x0 >= 0).sum() == 44 and np.flatnonzero(x0 >= 0)[0] == 4
    assert 20 / np.cos(get_angle(g[0], h)) == pytest.approx(25.3, abs=0.05)
    # shift lane 0 by 50 px (> 25.3) everywhere: its best line accuracy is the 4 rows (0..3)
    # where both it and a prediction are missing -> 4/48 < 0.85: FN, and the shifted lane is FP.
    p = [shifted(g[0], 50)] + g[1:]
    acc, fp, fn = bench(p, g, h, image_width=1280)
    assert acc == pytest.approx((1 + 1 + 1 + 4 / 48) / 4)
    assert (fp, fn) == (0.25, 0.25)
    # shift by 20 px (< 25.3): still a hit everywhere
    assert bench([shifted(g[0], 20)] + g[1:], g, h, image_width=1280) == (1.0, 0.0, 0.0)
    # shift by 30 px at 6 of its 44 points: line accuracy (48 - 6)/48 = 0.875 >= 0.85, matched
    rows6 = set(range(4, 10))
    acc, fp, fn = bench([shifted(g[0], 30, rows6)] + g[1:], g, h, image_width=1280)
    assert acc == pytest.approx((3 + 42 / 48) / 4) and (fp, fn) == (0.0, 0.0)
    # at 8 points: 40/48 = 0.833 < 0.85 -> FN + FP, accuracy still counts 40/48
    rows8 = set(range(4, 12))
    acc, fp, fn = bench([shifted(g[0], 30, rows8)] + g[1:], g, h, image_width=1280)
    assert acc == pytest.approx((3 + 40 / 48) / 4) and (fp, fn) == (0.25, 0.25)
    # a prediction beyond the label's rows counts as a miss there: lane 0 extended to rows 0..3
    ext = list(g[0])
    ext[:4] = [640, 640, 640, 640]
    assert bench([ext] + g[1:], g, h, image_width=1280)[0] == pytest.approx((3 + 44 / 48) / 4)


def test_threshold_scales_with_image_width(records):
    r = records[0]
    g, h = r["lanes"], r["h_samples"]
    # the same labels drawn on a 480-wide image: threshold 20 * 480/1280 = 7.5 px / cos theta
    # (the angle in these pixel units is unchanged here: we only rescale the threshold). Lane 0:
    # 7.5 / cos(atan(-0.775)) = 9.49 px, so a 9 px shift is a hit and a 10 px shift a miss
    assert bench([shifted(g[0], 9)] + g[1:], g, h, image_width=480) == (1.0, 0.0, 0.0)
    acc, fp, fn = bench([shifted(g[0], 10)] + g[1:], g, h, image_width=480)
    assert acc == pytest.approx((3 + 4 / 48) / 4) and (fp, fn) == (0.25, 0.25)


def test_whole_file_perturbations(records):
    n = len(records)
    # no predictions at all: accuracy 0, FDR 0 (no predicted lane), FNR 1
    empty = [dict(r, lanes=[]) for r in records]
    s = evaluate(empty, records, 1280)
    assert (s.accuracy, s.fdr, s.fnr) == (0.0, 0.0, 1.0)
    # drop the last lane of every image whose lanes all have >= 8 of the 48 points: another
    # prediction can then hit that lane at most at its <= 40 missing rows (both missing) plus where
    # two lanes come within the threshold, < 0.85 * 48 = 40.8: one FN of 4 per image, no FP, and
    # the accuracy keeps 3 perfect lanes of 4 plus a share below 0.85 for the dropped one
    full = [r for r in records if all(sum(x >= 0 for x in l) >= 8 for l in r["lanes"])]
    assert len(full) > 2000
    s = evaluate([dict(r, lanes=r["lanes"][:3]) for r in full], full, 1280)
    assert s.fnr == pytest.approx(0.25) and s.fdr == 0.0
    assert 0.75 <= s.accuracy < 0.75 + 0.85 / 4
    # shift every lane of those images by 2000 px: no point within any threshold, so each lane
    # scores at most its missing rows (<= 40/48): every lane FN and every prediction FP
    far = [dict(r, lanes=[shifted(l, 2000) for l in r["lanes"]]) for r in full]
    s = evaluate(far, full, 1280)
    assert (s.fdr, s.fnr) == (1.0, 1.0) and s.accuracy <= 40 / 48


def test_scoring_on_the_labelled_rows_only():
    # 120 h_samples over a 240-row view; a short lane on the last 10 rows at x = 100 and a
    # prediction on the last 15 rows at x = 300 (200 px off: nowhere near)
    h = list(range(0, 240, 2))
    gt = [[-2] * 110 + [100] * 10]
    pred = [[-2] * 105 + [300] * 15]
    rec = [{"raw_file": "a", "h_samples": h, "lanes": gt}]
    prd = [{"raw_file": "a", "h_samples": h, "lanes": pred}]
    # the official score on all 120 rows: both missing on rows 0..104 -> 105/120 = 0.875 >= 0.85:
    # "matched" although 200 px off
    assert bench(pred, gt, h, image_width=480) == (0.875, 0.0, 0.0)
    s = evaluate(prd, rec, 480, crop_to_labels=False)
    assert (s.accuracy, s.fdr, s.fnr) == (0.875, 0.0, 0.0)
    # on the labelled rows (the last 10) every point misses: FN and FP
    s = evaluate(prd, rec, 480)
    assert (s.accuracy, s.fdr, s.fnr) == (0.0, 1.0, 1.0)


def test_too_many_predictions_and_more_than_four_lanes():
    h = list(range(100, 200, 10))
    lane = lambda x: [x] * len(h)  # vertical lanes: theta 0, threshold 20 px
    gt = [lane(100), lane(300), lane(500), lane(700)]
    # more than len(gt) + 2 predictions: the image scores (0, 0, 1)
    assert bench(gt + [lane(900), lane(1000), lane(1100)], gt, h) == (0.0, 0.0, 1.0)
    assert bench(gt + [lane(900), lane(1000)], gt, h) == (1.0, 2 / 6, 0.0)
    # 5 gt lanes, 4 predicted exactly: the missing lane's accuracy (0) is dropped and its FN forgiven
    gt5 = gt + [lane(900)]
    assert bench(gt, gt5, h) == (1.0, 0.0, 0.0)


def test_json_lines_round_trip_and_bad_input(tmp_path):
    recs = [{"lanes": [[1.5, -2]], "h_samples": [10, 20], "raw_file": "a", "run_time": 5.0}]
    write_json_lines(tmp_path / "p.json", recs)
    assert read_json_lines(tmp_path / "p.json") == recs
    assert evaluate(recs, recs, 480).fps == pytest.approx(200.0)
    (tmp_path / "bad.json").write_text('{"lanes": [[1]], "h_samples": [1, 2], "raw_file": "x"}\n')
    with pytest.raises(InputError):
        read_json_lines(tmp_path / "bad.json")
    with pytest.raises(InputError):
        evaluate([], recs, 480)


def test_points_to_tusimple_interpolates_inside_the_lane_only():
    pts = np.array([[100.0, 50.0], [200.0, 150.0]])
    assert points_to_tusimple(pts, [40, 50, 100, 150, 160], 480) == [-2, 100.0, 150.0, 200.0, -2]
    assert points_to_tusimple(pts, [100], 150) == [-2]            # x = 150 > 149: outside
