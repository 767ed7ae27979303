"""Reading the dataset contract (DESIGN.md "Dataset on disk", INTERFACES.md) for the densifier.

``DIR/manifest.json`` lists samples (id, split, scene, kind static|motion, view pano|front|left|
back|right, path to the sample npz, optional ``sweeps`` path to the stop's raw sweeps npz). A sample
npz holds ``sparse_{1,5,10}_{intensity,depth}`` (static) or ``fused_5_{intensity,depth}`` (motion),
``dense_intensity``, ``dense_depth`` and ``reflectance``.

With augmentation on and raw sweeps present, the input is made on the fly: the stop's sweeps go
through :func:`densifier.augment.augment_points` and are projected with the manifest's projection
(:mod:`superlidar.projection`); otherwise the stored ``sparse_N`` (or ``fused_5``) images are used.
"""

from __future__ import annotations

import dataclasses
import json
from collections import OrderedDict
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from densifier.augment import AugmentConfig, Sweeps, augment_points, flip_roll
from superlidar.errors import InputError
from superlidar.projection import PanoramicProjection, VirtualCameraRig

FORMAT = "superlidar-dataset/1"
VIEWS = ("front", "left", "back", "right")
TARGET_KEYS = ("dense_intensity", "dense_depth", "reflectance")


@dataclass
class SampleRecord:
    id: str
    split: str
    scene: str
    kind: str
    view: str
    path: str
    sweeps: str | None = None
    speed: float | None = None


def _filtered(cls, d: dict) -> dict:
    names = {f.name for f in dataclasses.fields(cls)}
    return {k: v for k, v in (d or {}).items() if k in names}


def projections_from_manifest(manifest: dict) -> tuple[PanoramicProjection, VirtualCameraRig]:
    """The panorama and the virtual-camera rig the dataset was built with."""
    proj = manifest.get("projection", {}) or {}
    pano = proj.get("pano") or proj.get("panorama") or proj.get("panoramic") or {}
    views = proj.get("views") or proj.get("virtual_cameras") or proj.get("virtual_camera") or {}
    views = dict(_filtered(VirtualCameraRig, views))
    if "yaws_deg" in views:
        views["yaws_deg"] = tuple(views["yaws_deg"])
    return PanoramicProjection(**_filtered(PanoramicProjection, pano)), VirtualCameraRig(**views)


def read_manifest(root: str | Path) -> dict:
    root = Path(root)
    path = root / "manifest.json"
    if not path.is_file():
        raise InputError(f"{root}: no manifest.json (not a superlidar dataset, or one still being built)")
    try:
        manifest = json.loads(path.read_text())
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: unreadable manifest ({exc})") from None
    if manifest.get("format") != FORMAT:
        raise InputError(f"{path}: format {manifest.get('format')!r}, expected {FORMAT!r}")
    if not isinstance(manifest.get("samples"), list):
        raise InputError(f"{path}: no 'samples' list")
    return manifest


def views_of(mode: str) -> tuple[str, ...]:
    if mode == "pano":
        return ("pano",)
    if mode == "views":
        return VIEWS
    raise InputError(f"mode {mode!r}: choose pano or views")


class DensifierData:
    """Samples of one split (None: every split) and mode; :meth:`get` returns numpy images for
    one sample.

    ``get(i, rng)`` -> dict of float32 (H, W): ``intensity``, ``depth`` (the input L1, D1),
    ``dense_intensity``, ``dense_depth``, ``reflectance`` (targets).
    """

    def __init__(self, root: str | Path, split: str | None, mode: str = "pano", n_sweeps: int = 5,
                 augment: AugmentConfig | None = None, kinds=("static",), cache_stops: int = 6,
                 cache_samples: int = 64):
        self.root = Path(root)
        self.manifest = read_manifest(self.root)
        self.mode, self.n_sweeps, self.augment = mode, int(n_sweeps), augment
        self.pano, self.rig = projections_from_manifest(self.manifest)
        wanted = views_of(mode)
        recs = [SampleRecord(**_filtered(SampleRecord, s)) for s in self.manifest["samples"]]
        self.samples = [r for r in recs if (split is None or r.split == split) and r.view in wanted and r.kind in kinds]
        self._cache: OrderedDict = OrderedDict()
        self._cache_stops = cache_stops
        self._samples: dict = {}
        self._cache_samples = cache_samples

    def __len__(self) -> int:
        return len(self.samples)

    def _npz(self, rel: str, keys=None) -> dict:
        """The arrays of ``root/rel`` (only ``keys`` where given: the others are not decompressed)."""
        path = self.root / rel
        try:
            with np.load(path) as z:
                return {k: z[k] for k in z.files if keys is None or k in keys}
        except (OSError, ValueError, KeyError) as exc:
            raise InputError(f"{path}: unreadable sample ({exc})") from None

    def _sample(self, rel: str, inputs: bool = True) -> dict:
        """The targets of sample ``rel`` and, with ``inputs``, its stored input images (cached)."""
        z = self._samples.get(rel)
        if z is not None and (not inputs or z.get("_inputs")):
            return z
        keep = set(TARGET_KEYS) | ({f"{k}_{c}" for k in (f"sparse_{self.n_sweeps}", "fused_5")
                                    for c in ("intensity", "depth")} if inputs else set())
        z = {**self._npz(rel, keep), "_inputs": inputs}
        if len(self._samples) < self._cache_samples or rel in self._samples:
            self._samples[rel] = z
        return z

    def _sweeps(self, rel: str) -> Sweeps:
        if rel in self._cache:
            self._cache.move_to_end(rel)
            return self._cache[rel]
        z = self._npz(rel)
        try:
            sw = Sweeps(z["xyz"].astype(np.float32), z["intensity"].astype(np.float32),
                        z["sweep"].astype(np.int32), z["time"].astype(np.float64),
                        z.get("reflectance"))
        except KeyError as exc:
            raise InputError(f"{self.root / rel}: raw sweeps npz lacks {exc}") from None
        self._cache[rel] = sw
        while len(self._cache) > self._cache_stops:
            self._cache.popitem(last=False)
        return sw

    def project(self, xyz: np.ndarray, intensity: np.ndarray, view: str):
        if view == "pano":
            return self.pano.project(xyz, intensity)
        return self.rig.project_view(xyz, intensity, view)

    def input_key(self, rec: SampleRecord) -> str:
        return "fused_5" if rec.kind == "motion" else f"sparse_{self.n_sweeps}"

    def get(self, i: int, rng: np.random.Generator | None = None) -> dict:
        rec = self.samples[i]
        made = self.augment is not None and rec.sweeps and rng is not None   # input from the sweeps
        z = self._sample(rec.path, inputs=not made)
        missing = [k for k in TARGET_KEYS if k not in z]
        if missing:
            raise InputError(f"{self.root / rec.path}: lacks {', '.join(missing)}")
        out = {k: np.asarray(z[k], np.float32) for k in TARGET_KEYS}
        if made:
            cfg = self.augment.with_(n_sweeps=self.n_sweeps)
            xyz, inten, _ = augment_points(self._sweeps(rec.sweeps), cfg, rng)
            p = self.project(xyz, inten, rec.view)
            out["intensity"], out["depth"] = p.intensity, p.depth
        else:
            key = self.input_key(rec)
            if f"{key}_intensity" not in z:
                raise InputError(f"{self.root / rec.path}: lacks {key}_intensity")
            out["intensity"] = np.asarray(z[f"{key}_intensity"], np.float32)
            out["depth"] = np.asarray(z[f"{key}_depth"], np.float32)
        if self.augment is not None and rng is not None:
            out = flip_roll(out, "pano" if rec.view == "pano" else "view", rng, self.augment.flip_roll)
        return out


class DataSets:
    """Several datasets' samples as one (:class:`DensifierData` each, in the order given), for
    training on many worlds. ``manifest``, ``pano`` and ``rig`` are the first's; every folder must
    have been built with the same projection."""

    def __init__(self, parts: list[DensifierData]):
        if not parts:
            raise InputError("no dataset folders")
        self.parts = parts
        self.manifest, self.pano, self.rig = parts[0].manifest, parts[0].pano, parts[0].rig
        for p in parts[1:]:
            if p.manifest.get("projection") != self.manifest.get("projection"):
                raise InputError(f"{p.root}: another projection than {parts[0].root} "
                                 "(every dataset of a run must share one)")
        self.offsets = np.cumsum([0] + [len(p) for p in parts])
        for p in parts:   # the caches' memory stays that of one dataset however many worlds
            p._cache_samples = max(1, p._cache_samples // len(parts))
            p._cache_stops = max(1, p._cache_stops // len(parts))

    def __len__(self) -> int:
        return int(self.offsets[-1])

    def get(self, i: int, rng: np.random.Generator | None = None) -> dict:
        if not 0 <= i < len(self):
            raise IndexError(i)
        k = int(np.searchsorted(self.offsets, i, side="right")) - 1
        return self.parts[k].get(int(i - self.offsets[k]), rng)


def manifest_sha256(root: str | Path) -> str:
    """The sha256 of ``root/manifest.json``: which build of a dataset a run trained on."""
    import hashlib

    return hashlib.sha256((Path(root) / "manifest.json").read_bytes()).hexdigest()


def training_sets(data: list, val_data: list, mode: str, n_sweeps: int,
                  augment: AugmentConfig | None) -> tuple[DataSets, DataSets]:
    """(train, val) of a run. With ``val_data``: every sample of the ``data`` folders trains and
    every sample of the ``val_data`` folders validates (whole worlds held out); without: each
    ``data`` folder's manifest splits it (its train and val splits). A folder in both is an
    InputError; so is one without a manifest (still being built)."""
    data, val_data = [Path(d) for d in data], [Path(d) for d in val_data]
    if not data:
        raise InputError("no training data: give --data DIR [DIR ...] (or the config key data)")
    both = {d.resolve() for d in data} & {d.resolve() for d in val_data}
    if both:
        raise InputError(f"{sorted(both)[0]}: both training and validation data")
    if val_data:
        train = [DensifierData(d, None, mode, n_sweeps, augment=augment) for d in data]
        val = [DensifierData(d, None, mode, n_sweeps, augment=None) for d in val_data]
    else:
        train = [DensifierData(d, "train", mode, n_sweeps, augment=augment) for d in data]
        val = [DensifierData(d, "val", mode, n_sweeps, augment=None) for d in data]
    return DataSets(train), DataSets(val)


def crop_columns(images: dict, width: int, start: int) -> dict:
    """Columns ``start .. start + width - 1`` of every (H, W) panorama in ``images``, taken modulo
    W: a crop that runs past the last column goes on from the first, as the azimuth does."""
    W = next(iter(images.values())).shape[-1]
    cols = (int(start) + np.arange(int(width))) % W
    return {k: np.ascontiguousarray(np.take(a, cols, axis=-1)) for k, a in images.items()}


def collate(items: list[dict]):
    """Stack sample dicts into torch tensors (B, 1, H, W)."""
    import torch

    return {k: torch.from_numpy(np.stack([it[k] for it in items])[:, None].copy()) for k in items[0]}
