"""benchmarks/lanes_misses.py: each failed lane put in its class, worked out by hand."""

import importlib.util
from pathlib import Path

import numpy as np

_spec = importlib.util.spec_from_file_location(
    "lanes_misses", Path(__file__).resolve().parents[1] / "benchmarks" / "lanes_misses.py")
M = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(M)

H = np.arange(160, 240, 2, dtype=np.float64)          # 40 rows
GT = np.full(40, 200.0)                               # a vertical lane: tolerance 7.5 px at 480


def _counts():
    return dict.fromkeys(("matched", "absent", "off the line", "short", "false, beside a lane",
                          "false, spurious"), 0)


def test_tolerance_is_tusimple_at_480_px():
    from apps.lanes.tusimple import lane_threshold

    assert np.isclose(lane_threshold(GT, H, 480), 7.5)


def test_each_class():
    counts, fifths = _counts(), np.zeros((5, 2))
    on = GT + 3.0                                    # every point within 7.5 px: matched
    M.classify([on], [GT], H, 480, counts, fifths)
    beside = GT.copy()
    beside[:8] += 12.0                               # the far fifth drawn 12 px off: 32/40 = 0.8
    M.classify([beside], [GT], H, 480, counts, fifths)
    short = GT.copy()
    short[:10] = -2.0                                # the far quarter left out: 30/40 = 0.75
    M.classify([short], [GT], H, 480, counts, fifths)
    far = GT + 40.0                                  # over 3 tolerances away: absent, and false
    M.classify([far], [GT], H, 480, counts, fifths)
    assert counts == {"matched": 1, "absent": 1, "off the line": 1, "short": 1,
                      "false, beside a lane": 0, "false, spurious": 1}
    # the near misses' points by fifth: 8 rows each; the off-line lane's far fifth all beyond,
    # the short lane drew none of its first fifth and 6 of its second
    assert fifths.tolist() == [[8, 8], [14, 0], [16, 0], [16, 0], [16, 0]]


def test_a_duplicate_beside_a_matched_lane_is_a_false_lane_beside_it():
    counts = _counts()
    M.classify([GT + 1.0, GT + 14.0], [GT], H, 480, counts, np.zeros((5, 2)))
    assert counts["matched"] == 1 and counts["false, beside a lane"] == 1


def test_lanes_binned_by_angle():
    by_angle = np.zeros((len(M.ANGLE_BINS) - 1, 2))
    level = 100.0 + 5.0 * (H - H[0])                  # 10 px per 2-row sample: atan(5) = 78.7 deg
    M.classify([GT], [GT, level], H, 480, _counts(), np.zeros((5, 2)), by_angle)
    assert by_angle.tolist() == [[1, 0], [0, 0], [0, 0], [0, 0], [1, 1]]


def test_a_missing_dataset_is_one_line_and_status_2(tmp_path, capsys):
    assert M.cli(["--data", str(tmp_path / "none")]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "no lane labels for split 'val'" in err[0]
