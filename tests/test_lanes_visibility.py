"""benchmarks/lanes_visibility.py: paint vs asphalt at a label, worked out by hand."""

import importlib.util
from pathlib import Path

import numpy as np

_spec = importlib.util.spec_from_file_location(
    "lanes_visibility", Path(__file__).resolve().parents[1] / "benchmarks" / "lanes_visibility.py")
vis = importlib.util.module_from_spec(_spec)
_spec.loader.exec_module(vis)


def test_line_against_the_asphalt_beside_it():
    img = np.full((4, 60), 0.1, np.float32)
    img[2, 30:32] = 0.8                       # a 2-pixel line at x = 30..31 on row 2
    img[2, 20] = 0.5                          # one bright speck 10 px left: the median ignores it
    assert vis.line_vs_asphalt(img, 30.4, 2, None) == (np.float32(0.8), np.float32(0.1))
    assert vis.line_vs_asphalt(img, 32.0, 2, None)[0] == np.float32(0.8)   # within +-1 px
    assert vis.line_vs_asphalt(img, 33.0, 2, None)[0] == np.float32(0.1)   # 2 px off: not on it
    assert vis.line_vs_asphalt(img, 5.0, 2, None) is None                  # too near the border


def test_sparse_view_uses_returns_only():
    img = np.zeros((3, 60), np.float32)
    valid = np.zeros((3, 60), bool)
    img[1, 31], valid[1, 31] = 0.6, True      # the line's only return
    assert vis.line_vs_asphalt(img, 30.0, 1, valid) == (np.float32(0.6), None)   # no asphalt returns
    img[1, [19, 41, 42]] = (0.1, 0.2, 0.3)
    valid[1, [19, 41, 42]] = True
    assert vis.line_vs_asphalt(img, 30.0, 1, valid) == (np.float32(0.6), np.float32(0.2))
    assert vis.line_vs_asphalt(img, 45.0, 1, valid) is None    # no return within +-1 px
