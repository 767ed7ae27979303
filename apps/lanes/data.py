"""Lane-detection data: front views of street drives with TuSimple labels, augmentation, targets.

On disk (the dataset builder's layout): ``DIR/manifest.json`` lists the samples, ``DIR/lanes/
<split>.json`` holds TuSimple records whose ``raw_file`` is a sample id. A sample's npz holds the
view images; which pair feeds the network is the *source*:

- ``dense``: ``dense_intensity`` / ``dense_depth`` (the accumulated ground-truth view; "raw" views
  used for pretraining, the analogue of LaneATT's camera pretraining),
- ``reflectance``: the true surface reflectance with ``dense_depth``,
- ``sparse``: ``fused_5_*`` (or ``sparse_5_*`` for static samples), what the sensor gives,
- ``densified``: the sparse 5-sweep view run through the shipped views densifier (L3 and D2):
  what the deployed system sees; ``densified-l2``: the same with the uncompensated L2.

Augmentation is LaneATT's: an affine map (translate x +-25 px, y +-10 px at 640x360, scaled to the
image; rotate +-6 deg; scale 0.85-1.15) and a horizontal flip with p = 0.5 that mirrors the lanes.
"""

from __future__ import annotations

import hashlib
import json
import os
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from apps.lanes.anchors import lane_points_to_target
from apps.lanes.model import encode_input
from apps.lanes.tusimple import read_json_lines, tusimple_to_points
from superlidar.errors import InputError

SOURCES = ("dense", "reflectance", "sparse", "densified", "densified-l2")
MAX_TARGET_LANES = 6


@dataclass
class AugmentConfig:
    translate_x: float = 25.0 / 640.0   # share of the width
    translate_y: float = 10.0 / 360.0   # share of the height
    rotate_deg: float = 6.0
    scale: tuple = (0.85, 1.15)
    flip_p: float = 0.5


def augment(inp: np.ndarray, lanes: list[np.ndarray], rng: np.random.Generator,
            cfg: AugmentConfig = AugmentConfig()) -> tuple[np.ndarray, list[np.ndarray]]:
    """Random affine + horizontal flip (LaneATT's) of a (C, H, W) input and its lanes."""
    C, H, W = inp.shape
    angle = rng.uniform(-cfg.rotate_deg, cfg.rotate_deg)
    scale = rng.uniform(*cfg.scale)
    tx = rng.uniform(-cfg.translate_x, cfg.translate_x) * W
    ty = rng.uniform(-cfg.translate_y, cfg.translate_y) * H
    return apply_affine(inp, lanes, angle, scale, tx, ty, bool(rng.random() < cfg.flip_p))


def apply_affine(inp: np.ndarray, lanes: list[np.ndarray], angle_deg: float, scale: float,
                 tx: float, ty: float, flip: bool) -> tuple[np.ndarray, list[np.ndarray]]:
    """Rotate by ``angle_deg`` and scale about the image centre, shift by (tx, ty) px, then
    mirror left-right if ``flip``; the (M, 2) (x, y) lane polylines follow the image.

    Lane coordinates have pixel centres at integers (the TuSimple labels' and OpenCV's
    convention); channel 0 is resampled bilinearly, the others (depth) by nearest neighbour;
    pixels from outside become 0.
    """
    C, H, W = inp.shape
    M = cv2.getRotationMatrix2D(((W - 1) / 2.0, (H - 1) / 2.0), angle_deg, scale)
    M[:, 2] += (tx, ty)
    out = np.empty_like(inp)
    for c in range(C):
        interp = cv2.INTER_LINEAR if c == 0 else cv2.INTER_NEAREST
        out[c] = cv2.warpAffine(inp[c], M, (W, H), flags=interp, borderMode=cv2.BORDER_CONSTANT,
                                borderValue=0)
    new_lanes = []
    for pts in lanes:
        p = np.asarray(pts, dtype=np.float64).reshape(-1, 2)
        new_lanes.append(p @ M[:, :2].T + M[:, 2])
    if flip:
        out = out[:, :, ::-1].copy()
        new_lanes = [np.stack([W - 1.0 - q[:, 0], q[:, 1]], 1) for q in new_lanes]
    return out, new_lanes


def lanes_to_targets(lanes: list[np.ndarray], img_h: int, img_w: int, n_offsets: int = 72,
                     max_lanes: int = MAX_TARGET_LANES) -> np.ndarray:
    """(max_lanes, S + 2) float32 targets (:func:`lane_points_to_target`) of up to ``max_lanes``
    polylines; unused slots are NaN."""
    t = np.full((max_lanes, n_offsets + 2), np.nan, np.float32)
    rows = [lane_points_to_target(p, img_h, img_w, n_offsets) for p in lanes]
    rows = [r for r in rows if np.isfinite(r[-1])]
    for i, r in enumerate(rows[:max_lanes]):
        t[i] = r
    return t


class LaneDataset(torch.utils.data.Dataset):
    """In-memory views + lanes. ``inputs`` (N, C, H, W) float16/32, ``lanes`` per image a list of
    (M, 2) polylines; yields ``(input float32 (C, H, W), targets (L, S), index)``."""

    def __init__(self, inputs: np.ndarray, lanes: list[list[np.ndarray]], augment_data: bool = False,
                 seed: int = 0, n_offsets: int = 72):
        self.inputs, self.lanes = inputs, lanes
        self.augment_data, self.seed, self.n_offsets = augment_data, seed, n_offsets
        self.epoch = 0

    def __len__(self) -> int:
        return len(self.inputs)

    def set_epoch(self, epoch: int) -> None:
        self.epoch = epoch

    def __getitem__(self, i: int):
        inp = np.asarray(self.inputs[i], dtype=np.float32)
        lanes = self.lanes[i]
        if self.augment_data:
            rng = np.random.default_rng((self.seed, self.epoch, i))
            inp, lanes = augment(inp, lanes, rng)
        H, W = inp.shape[1:]
        tgt = lanes_to_targets(lanes, H, W, self.n_offsets)
        return torch.from_numpy(np.ascontiguousarray(inp)), torch.from_numpy(tgt), i


# -- the dataset builder's layout --------------------------------------------------------------
def read_manifest(root: str | os.PathLike) -> dict:
    path = Path(root) / "manifest.json"
    try:
        man = json.loads(path.read_text())
    except FileNotFoundError:
        raise InputError(f"no dataset at {root} (manifest.json missing)") from None
    except (OSError, json.JSONDecodeError) as exc:
        raise InputError(f"cannot read {path}: {exc}") from None
    if not str(man.get("format", "")).startswith("superlidar-dataset/"):
        raise InputError(f"{path} is not a superlidar dataset manifest")
    return man


def lane_records(root: str | os.PathLike, split: str) -> list[dict]:
    path = Path(root) / "lanes" / f"{split}.json"
    if not path.exists():
        raise InputError(f"no lane labels for split '{split}' at {path}")
    return read_json_lines(path)


def _sparse_pair(z) -> tuple[np.ndarray, np.ndarray]:
    for key in ("fused_5", "sparse_5"):
        if f"{key}_intensity" in z:
            return z[f"{key}_intensity"], z[f"{key}_depth"]
    raise InputError("sample has neither fused_5_* nor sparse_5_* images")


def view_pair(z, source: str, densifier=None, stored: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """(intensity [0, 1], depth m) of one sample npz for ``source`` (see module doc).

    ``stored``: take the densified views the lane dataset builder saved in the npz
    (``densified_intensity``, ``densified_raw_intensity``, ``densified_depth``) where present
    instead of running the densifier (the caller checks they come from the same weights)."""
    if stored and source in ("densified", "densified-l2") and "densified_intensity" in z:
        key = "densified_intensity" if source == "densified" else "densified_raw_intensity"
        return z[key], z["densified_depth"]
    if source == "dense":
        return z["dense_intensity"], z["dense_depth"]
    if source == "reflectance":
        return z["reflectance"], z["dense_depth"]
    if source == "sparse":
        return _sparse_pair(z)
    if source in ("densified", "densified-l2"):
        if densifier is None:
            raise ValueError(f"source '{source}' needs a densifier")
        d = densifier.densify(*_sparse_pair(z))
        return (d.intensity if source == "densified" else d.raw_intensity), d.depth
    raise InputError(f"unknown image source '{source}'; choose one of {', '.join(SOURCES)}")


def load_densifier(path: str | None = None, int8: bool = False):
    """The views densifier (shipped weights when ``path`` is None); with ``int8``, its inner
    blocks in int8 where a calibration lies beside the weights (``densifier/int8.py``), else in
    floating point (bf16 where native, else fp32: the datasets and the training see float views)."""
    try:
        from densifier import Densifier
        from densifier.infer import SHIPPED
        from densifier.int8 import load_calibration
        from superlidar.precision import use_bf16
    except ImportError as exc:
        raise InputError(f"the densifier is not available ({exc})") from None
    weights = SHIPPED["views"] if path is None else Path(path)
    precision = "int8" if int8 and weights.is_file() and load_calibration(weights, say_stale=True) \
        is not None else ("bf16" if use_bf16("auto") else "fp32")
    return Densifier.load(weights, mode="views", precision=precision)


def stored_densified_ok(manifest: dict, densifier=None) -> bool:
    """True when the dataset's stored densified views were made by ``densifier``'s weights (the
    shipped views densifier when None): the manifest's ``densifier.sha256`` equals the file's."""
    sha = (manifest.get("densifier") or {}).get("sha256")
    if not sha:
        return False
    path = getattr(densifier, "path", None) if densifier is not None else None
    if path is None:
        from densifier.infer import SHIPPED

        path = SHIPPED["views"]
    path = Path(str(path))
    if not path.is_file():
        return False
    return hashlib.sha256(path.read_bytes()).hexdigest() == sha


def load_split(root: str | os.PathLike, split: str, source: str, densifier=None,
               cache_dir: str | os.PathLike | None = None, limit: int | None = None,
               progress: bool = True) -> tuple[np.ndarray, list[list[np.ndarray]], list[dict]]:
    """Inputs (N, 2, H, W) float16, lane polylines per image and the label records of a split.

    ``densified`` inputs come from the views the lane dataset builder stored in the npz when
    they were made with the same densifier weights (:func:`stored_densified_ok`); otherwise the
    densifier runs, and with ``cache_dir`` its (slow to make) outputs are cached there, keyed by
    the split's labels and the densifier weights.
    """
    from tqdm import tqdm

    root = Path(root)
    man = read_manifest(root)
    by_id = {s["id"]: s for s in man.get("samples", [])}
    recs = lane_records(root, split)
    if limit:
        recs = recs[:limit]
    missing = [r["raw_file"] for r in recs if r["raw_file"] not in by_id]
    if missing:
        raise InputError(f"lanes/{split}.json names {len(missing)} sample(s) not in the manifest, "
                         f"e.g. {missing[0]}")
    lanes = [[tusimple_to_points(l, r["h_samples"]) for l in r["lanes"]] for r in recs]
    stored = source.startswith("densified") and stored_densified_ok(man, densifier)
    cache = None
    if cache_dir is not None and source.startswith("densified") and not stored:
        h = hashlib.sha1(json.dumps([r["raw_file"] for r in recs]).encode())
        wpath = Path(str(getattr(densifier, "path", "") or ""))
        stat = wpath.stat() if wpath.is_file() else None
        h.update(json.dumps([str(wpath), stat.st_size if stat else 0, stat.st_mtime if stat else 0,
                             str(getattr(densifier, "info", ""))[:2000]]).encode())
        cache = Path(cache_dir) / f"views_{split}_{source}_{h.hexdigest()[:12]}.npy"
        if cache.exists():
            return np.load(cache), lanes, recs
    inputs = None
    it = tqdm(recs, desc=f"load {split} ({source})", disable=None if progress else True, leave=False)
    for i, r in enumerate(it):
        npz = root / by_id[r["raw_file"]]["path"]
        try:
            with np.load(npz) as z:
                inten, depth = view_pair(z, source, densifier, stored=stored)
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"cannot read sample {npz}: {exc}") from None
        x = encode_input(inten, depth)
        if inputs is None:
            inputs = np.empty((len(recs),) + x.shape, np.float16)
        inputs[i] = x
    if inputs is None:
        raise InputError(f"split '{split}' has no lane records")
    if cache is not None:
        from superlidar.io.atomic import atomic_path

        with atomic_path(cache, suffix=".npy") as tmp:
            np.save(tmp, inputs)
    return inputs, lanes, recs
