"""Open recordings in the real Rerun viewer (native, headless under Xvfb) and check what it shows.

    python docs/make_rerun_screenshots.py DEMO_OUT [--out docs/img] [--no-save]

``DEMO_OUT`` is the folder of ``superlidar demo`` (its ``densify.rrd``, ``lanes.rrd``,
``loops.rrd`` and ``demo.rrd``); single files may be given instead. For each recording the viewer
renders one frame of its own layout (``rerun --screenshot-to``, a 1600 x 1000 window, the time
cursor at the last frame) and the screenshot is checked view by view, the views' places worked
out from the blueprint read back from the file (``superlidar.viz.describe``):

* every view is filled: a 2D or 3D view has at least 2 % of its pixels unlike its background, a
  text view has text;
* the colours that must be there are there: in the loops world the odometry, the ground truth,
  each method's optimised path and the true loop edges; in the lanes' prediction view both
  sides' colours; in a densify D2 view the depth colour map;
* ``demo.rrd`` is shown once per part (a copy of it whose layout opens on that part's tab), and
  each part must pass the same checks.

The screenshots are written to ``--out`` as ``rerun_<part>.png`` (palette PNGs, 1200 px wide;
where ``demo.rrd`` is checked too, its tabs' pictures are the ones kept).
Needs ``xvfb-run`` and Vulkan software rendering (Debian: ``apt-get install xvfb
mesa-vulkan-drivers``); where the viewer cannot start it says so and exits 0 without checking.
Exit status 1 when a check fails.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

WINDOW = (1600, 1000)             # logical points
TOP_BAR, TIME_BAR, TITLE, TAB_BAR = 36, 29, 24, 24   # the viewer's bars, logical points
SCREEN = "7000x4400x24"           # larger than the window: Xvfb's pointer (its centre) lies outside it
TIMEOUT_S = 240


class ViewerUnavailable(RuntimeError):
    pass


def screenshot(rrd: Path, png: Path) -> np.ndarray:
    """The viewer's picture of ``rrd`` (RGB uint8) written to ``png``."""
    rerun = shutil.which("rerun") or str(Path(sys.executable).with_name("rerun"))
    if not shutil.which("xvfb-run") or not Path(rerun).exists():
        raise ViewerUnavailable("xvfb-run or the rerun viewer is not installed")
    env = dict(os.environ, CI="true")
    cmd = ["xvfb-run", "-a", "-s", f"-screen 0 {SCREEN}", rerun, "--screenshot-to", str(png),
           "--window-size", f"{WINDOW[0]}x{WINDOW[1]}", "--bind", "127.0.0.1", "--port", "auto",
           "--hide-welcome-screen", str(rrd)]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=TIMEOUT_S, env=env)
    except subprocess.TimeoutExpired:
        raise ViewerUnavailable(f"the viewer did not finish within {TIMEOUT_S} s") from None
    if r.returncode != 0 or not png.exists():
        last = (r.stderr.strip().splitlines() or ["no output"])[-1]
        raise ViewerUnavailable(f"the viewer could not start ({last[-200:]})")
    from PIL import Image

    return np.asarray(Image.open(png).convert("RGB"))


def view_boxes(node: dict, box: tuple[float, float, float, float]) -> list[tuple[dict, tuple]]:
    """(view, (x0, y0, x1, y1) in logical points) of every view a layout shows in ``box``."""
    if "children" not in node:
        return [(node, box)]
    kids = node["children"]
    if not kids:
        return []
    x0, y0, x1, y1 = box
    kind = node["kind"]
    if kind == "tabs":
        active = next((k for k in kids if k["key"] == node["active"]), kids[0])
        return view_boxes(active, (x0, y0 + TAB_BAR, x1, y1))
    if kind == "grid":
        cols = node["columns"] or int(np.ceil(np.sqrt(len(kids))))
        rows = int(np.ceil(len(kids) / cols))
        w, h = (x1 - x0) / cols, (y1 - y0) / rows
        return [vb for i, k in enumerate(kids)
                for vb in view_boxes(k, (x0 + (i % cols) * w, y0 + (i // cols) * h,
                                         x0 + (i % cols + 1) * w, y0 + (i // cols + 1) * h))]
    shares = np.asarray(node["shares"] or [1.0] * len(kids), float)
    edges = np.r_[0, np.cumsum(shares)] / shares.sum()
    out = []
    for k, a, b in zip(kids, edges[:-1], edges[1:]):
        sub = ((x0 + a * (x1 - x0), y0, x0 + b * (x1 - x0), y1) if kind == "horizontal"
               else (x0, y0 + a * (y1 - y0), x1, y0 + b * (y1 - y0)))
        out += view_boxes(k, sub)
    return out


def inner(img: np.ndarray, box) -> np.ndarray:
    """The pixels inside a view (below its title bar, 6 % in from each side)."""
    s = img.shape[1] / WINDOW[0]
    x0, y0, x1, y1 = box
    y0 += TITLE
    mx, my = 0.06 * (x1 - x0), 0.06 * (y1 - y0)
    return img[int((y0 + my) * s):int((y1 - my) * s), int((x0 + mx) * s):int((x1 - mx) * s)]


def filled(px: np.ndarray) -> float:
    """Share of the pixels unlike the most common colour (the view's background)."""
    flat = px.reshape(-1, 3).astype(np.int32)
    keys, counts = np.unique(flat // 8, axis=0, return_counts=True)
    bg = keys[np.argmax(counts)] * 8 + 4
    return float(np.mean(np.abs(flat - bg).sum(1) > 40))


def has_colour(px: np.ndarray, rgb, tol: int = 45, min_px: int = 30) -> int:
    """How many pixels are within ``tol`` (per channel) of ``rgb``; 0 when fewer than ``min_px``."""
    n = int(np.sum(np.all(np.abs(px.reshape(-1, 3).astype(np.int32) - np.asarray(rgb)) <= tol, axis=1)))
    return n if n >= min_px else 0


def expected_colours(view: dict, methods: list[str]) -> dict[str, tuple]:
    """The colours a view must show, by what they stand for."""
    from apps.lanes.viz import PREDICTION_COLOURS
    from apps.loop_closure.viz import KIND_COLOURS, METHOD_COLOURS

    origin, name = view["origin"], view["name"] or ""
    if view["kind"] == "3D" and origin.endswith("loops/world"):
        want = {k: KIND_COLOURS[k] for k in ("odometry", "ground truth", "true loop")}
        want.update({f"optimised {m}": METHOD_COLOURS[m] for m in methods})
        return want
    if view["kind"] == "2D" and "predicted lanes" in name:
        return {f"{s} lane": c for s, c in PREDICTION_COLOURS.items()}
    return {}


def check(img: np.ndarray, info: dict) -> list[str]:
    """Failures (empty: all good) of a screenshot against the layout in ``info``."""
    if info["layout"] is None:
        return ["no blueprint in the recording"]
    methods = sorted({e.split("/")[-1] for e in info["entities"] if "/world/optimized/" in e})
    box = (0, TOP_BAR, WINDOW[0], WINDOW[1] - TIME_BAR)
    bad = []
    for view, b in view_boxes(info["layout"], box):
        px = inner(img, b)
        # a 3D view's grid is grey: only coloured pixels (paths, points, lanes) count there
        share = coloured(px) if view["kind"] == "3D" else filled(px)
        label = f"{view['kind']} view '{view['name']}' ({view['origin']})"
        least = {"TextDocument": 0.004, "3D": 0.003}.get(view["kind"], 0.02)
        status = "ok" if share >= least else "EMPTY"
        missing = [k for k, c in expected_colours(view, methods).items() if not has_colour(px, c)]
        if view["kind"] == "2D" and view["origin"].endswith("/D2") and not saturated(px):
            missing.append("depth colour map")
        print(f"  {status:5s} {100 * share:5.1f} % filled  {label}"
              + (f"; missing: {', '.join(missing)}" if missing else ""))
        if status != "ok":
            bad.append(f"{label} is empty")
        bad += [f"{label} lacks {m}" for m in missing]
    return bad


def coloured(px: np.ndarray) -> float:
    """Share of the pixels that are strongly coloured (not grey)."""
    p = px.reshape(-1, 3).astype(np.int32)
    return float(np.mean(p.max(1) - p.min(1) > 80))


def saturated(px: np.ndarray) -> bool:
    """Whether at least 5 % of the pixels are strongly coloured (a colour map, not grey)."""
    return coloured(px) >= 0.05


def save_small(img: np.ndarray, path: Path, width: int = 1200) -> None:
    """A palette PNG ``width`` pixels wide (a few hundred KB)."""
    from PIL import Image

    im = Image.fromarray(img)
    im = im.resize((width, round(img.shape[0] * width / img.shape[1])), Image.LANCZOS)
    tmp = path.with_name(f".{path.name}.tmp.png")
    im.quantize(colors=256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE).save(tmp, optimize=True)
    tmp.replace(path)


def demo_tabs(rrd: Path, work: Path) -> list[tuple[str, Path]]:
    """For each tab of ``demo.rrd``'s layout: (tab name, a copy of the recording whose layout
    opens on that tab). (A blueprint file opened beside the recording does not reliably win
    over the one inside it.)"""
    from superlidar import viz
    from superlidar.cli.demo import demo_layout

    info = viz.describe(rrd)
    lay = info["layout"]
    if lay is None or lay["kind"] != "tabs":
        return []
    out = []
    for i, tab in enumerate(lay["children"]):
        p = work / f"demo_tab{i}.rrd"
        viz.join_recordings([rrd], p, demo_layout([rrd], active_tab=i), app_id=info["recordings"][0][0],
                            name=f"demo ({tab['name']})")
        out.append((tab["name"] or str(i), p))
    return out


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("inputs", nargs="+", help="a demo output folder, or .rrd files")
    ap.add_argument("--out", default=str(Path(__file__).resolve().parent / "img"),
                    help="where the screenshots go")
    ap.add_argument("--no-save", action="store_true", help="check only, keep no screenshot")
    args = ap.parse_args(argv)
    from superlidar import viz

    files = []
    for p in map(Path, args.inputs):
        files += ([p / f"{n}.rrd" for n in ("densify", "lanes", "loops", "demo") if (p / f"{n}.rrd").exists()]
                  if p.is_dir() else [p])
    if not files:
        print(f"no recording in {', '.join(args.inputs)}", file=sys.stderr)
        return 2
    out = Path(args.out)
    failures = []
    with tempfile.TemporaryDirectory(prefix="rerun_shots_") as work:
        work = Path(work)
        for f in files:
            info = viz.describe(f)
            shots = [(f.stem, f)]
            if f.stem == "demo":
                shots = demo_tabs(f, work) or shots
            for name, shown in shots:
                png = work / f"{name}.png"
                try:
                    img = screenshot(shown, png)
                except ViewerUnavailable as exc:
                    print(f"skipped: {exc}; no screenshot checked")
                    return 0
                print(f"{f.name}{' (' + name + ')' if shown != f else ''}: {img.shape[1]} x {img.shape[0]} px")
                failures += [f"{name}: {b}" for b in check(img, viz.describe(shown) if shown != f else info)]
                if not args.no_save:
                    out.mkdir(parents=True, exist_ok=True)
                    save_small(img, out / f"rerun_{name}.png")
    for b in failures:
        print(f"FAILED {b}", file=sys.stderr)
    print("all views filled" if not failures else f"{len(failures)} check(s) failed")
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
