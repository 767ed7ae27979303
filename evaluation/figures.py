"""Qualitative figures like the paper's: Fig. 8 (sparse input, each method, ground truth, with
zoomed crops) and Fig. 7 (raw dense intensity L2 vs compensated L3, and the true reflectance).

``make_figures(data, weights, out_dir, mode)`` runs every available method on one test sample and
writes ``fig8_<mode>.png`` and ``fig7_<mode>.png`` (the latter only when a model has a compensated
output). ``superlidar bench densify --fig DIR`` draws the same from the table's first sample.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from superlidar.io.atomic import atomic_path


def pick_crops(gt: np.ndarray, valid: np.ndarray, n: int = 2, size: tuple[int, int] | None = None):
    """``n`` non-overlapping windows ``(r0, c0, h, w)`` where the ground truth has most texture
    (intensity variance over returned pixels, weighted by coverage)."""
    H, W = gt.shape
    h, w = size or (max(8, H // 3), max(8, min(W // 4, 2 * (H // 3))))
    h, w = min(h, H), min(w, W)
    step_r, step_c = max(1, h // 4), max(1, w // 4)
    cand = []
    for r0 in range(0, H - h + 1, step_r):
        for c0 in range(0, W - w + 1, step_c):
            g, v = gt[r0:r0 + h, c0:c0 + w], valid[r0:r0 + h, c0:c0 + w]
            if v.sum() < 4:
                continue
            cand.append((float(g[v].var() * v.mean()), r0, c0))
    cand.sort(reverse=True)
    out = []
    for _, r0, c0 in cand:
        if all(abs(r0 - a) >= h or abs(c0 - b) >= w for a, b, _, _ in out):
            out.append((r0, c0, h, w))
        if len(out) == n:
            break
    return out


def panel_grid(panels: list[tuple[str, np.ndarray]], out_png: str | Path, crops=None, vmax: float | None = None,
               title: str | None = None) -> Path:
    """One row per (label, image): the full image with the crop boxes, then each crop enlarged."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.patches import Rectangle

    crops = list(crops or [])
    H, W = panels[0][1].shape
    if vmax is None:
        vals = np.concatenate([p[np.isfinite(p) & (p > 0)] for _, p in panels if (p > 0).any()] or [np.ones(1)])
        vmax = float(np.percentile(vals, 99.5)) or 1.0
    full_w = 9.0 if W / H > 2.5 else 5.0
    row_h = max(0.9, full_w * H / W)
    crop_w = [row_h * c[3] / c[2] for c in crops]
    fig_w = full_w + sum(crop_w) + 0.3 * len(crops)
    fig = plt.figure(figsize=(fig_w, row_h * len(panels) + 0.3), dpi=110)
    gs = fig.add_gridspec(len(panels), 1 + len(crops), width_ratios=[full_w] + crop_w, wspace=0.04, hspace=0.25)
    colors = ["#ffd400", "#00b7ff", "#ff3b3b", "#3bff6e"]
    for i, (label, img) in enumerate(panels):
        ax = fig.add_subplot(gs[i, 0])
        if i == 0 and title:
            ax.set_title(title, fontsize=9, loc="left")
        ax.imshow(np.clip(img, 0, None), cmap="gray", vmin=0, vmax=vmax, interpolation="nearest", aspect="auto")
        ax.set_ylabel(label, rotation=0, ha="right", va="center", fontsize=8)
        ax.set_xticks([])
        ax.set_yticks([])
        for k, (r0, c0, h, w) in enumerate(crops):
            ax.add_patch(Rectangle((c0 - 0.5, r0 - 0.5), w, h, fill=False, lw=1.0, ec=colors[k % 4]))
            axc = fig.add_subplot(gs[i, 1 + k])
            axc.imshow(np.clip(img[r0:r0 + h, c0:c0 + w], 0, None), cmap="gray", vmin=0, vmax=vmax,
                       interpolation="nearest", aspect="auto")
            axc.set_xticks([])
            axc.set_yticks([])
            for s in axc.spines.values():
                s.set_edgecolor(colors[k % 4])
    out_png = Path(out_png)
    with atomic_path(out_png, suffix=".png") as tmp:
        fig.savefig(tmp, format="png", bbox_inches="tight")
    plt.close(fig)
    return out_png


def fig8(sparse: np.ndarray, outputs: list[tuple[str, np.ndarray]], gt: np.ndarray, valid: np.ndarray,
         out_png: str | Path, title: str | None = None) -> Path:
    """Fig. 8: sparse input, each method's dense intensity (L2), ground truth; crops where the
    ground truth has most texture."""
    panels = [("Input (sparse)", sparse)] + list(outputs) + [("Ground truth", gt)]
    return panel_grid(panels, out_png, pick_crops(gt, valid), title=title)


def fig7(raw: np.ndarray, compensated: np.ndarray, out_png: str | Path, reflectance: np.ndarray | None = None,
         title: str | None = None) -> Path:
    """Fig. 7: raw dense intensity (L2) vs compensated (L3), and the true reflectance when known.
    L2 and L3 are on different scales, so each row is scaled to its own 99.5th percentile."""
    panels = [("Raw dense (L2)", raw), ("Compensated (L3)", compensated)]
    if reflectance is not None:
        panels.append(("True reflectance", reflectance))
    ref = reflectance if reflectance is not None else raw
    crops = pick_crops(ref, ref > 0)
    scaled = []
    for label, img in panels:
        pos = img[img > 0]
        s = float(np.percentile(pos, 99.5)) if pos.size else 1.0
        scaled.append((label, img / (s or 1.0)))
    return panel_grid(scaled, out_png, crops, vmax=1.0, title=title)


def figures_from_outputs(first, methods, out_dir: str | Path, mode: str, frames: int = 5) -> list[Path]:
    """Draw Fig. 8 (and Fig. 7 if a method has a compensated output) from one scored sample:
    ``first = (sample, arrays, {method key: output})`` as ``runner.run_methods`` keeps it."""
    sample, arr, outs = first
    out_dir = Path(out_dir)
    key = f"sparse_{frames}_intensity" if f"sparse_{frames}_intensity" in arr else \
        next(k for k in arr if k.endswith("_intensity") and not k.startswith("dense"))
    gt = arr["dense_intensity"]
    valid = arr["dense_depth"] > 0
    shown = [(m.name, outs[m.key]["intensity"]) for m in methods if m.key != "sparse"]
    paths = [fig8(arr[key], shown, gt, valid, out_dir / f"fig8_{mode}.png",
                  title=f"{sample.id} ({sample.scene}, {sample.view}); grey scale 0 .. 99.5th percentile")]
    comp = [m for m in methods if "compensated" in outs[m.key]]
    pick = next((m for m in comp if m.key == "ours"), comp[0] if comp else None)
    if pick is not None:
        o = outs[pick.key]
        refl = arr.get("reflectance")
        paths.append(fig7(o["intensity"], o["compensated"], out_dir / f"fig7_{mode}.png",
                          refl if refl is not None and (refl > 0).any() else None,
                          title=f"{pick.name} on {sample.id}"))
    return paths


def make_figures(data: str | Path, weights: str | Path | None = None, out_dir: str | Path = "docs/img",
                 mode: str = "pano", sample: int = 0, frames: int = 5, methods=None, device: str = "cpu",
                 split: str = "test") -> list[Path]:
    """Run the Table I methods available in ``weights`` on test sample number ``sample`` of the
    dataset ``data`` and write ``fig8_<mode>.png`` / ``fig7_<mode>.png`` into ``out_dir``."""
    from evaluation import runner as R

    notes: list[str] = []
    keys = list(methods or [k for k in R.TABLE1 if k != "sparse"]) + ["sparse"]
    ms = R.make_methods(keys, Path(weights or R.DEFAULT_WEIGHTS), mode, device, "cpu", notes)
    samples = R.Dataset(data).select(split, "static", mode)
    s = samples[min(sample, len(samples) - 1)]
    _, first = R.run_methods(ms, [s], f"sparse_{frames}", keep_first=True, desc="figures")
    return figures_from_outputs(first, ms, out_dir, mode, frames)
