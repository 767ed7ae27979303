"""What the bench commands share: the dataset (manifest contract), the methods (IP-basic and every
checkpoint in the weights folder), timing, and the per-image scoring loop.

Checkpoint names in ``--weights DIR`` (``{mode}`` = pano | views), one per Table I row:
``densifier_{mode}.pt`` (ours, the shipped model), ``densifier_noafm_{mode}.pt``,
``densifier_nodcm_{mode}.pt``, ``densifier_noaug_{mode}.pt`` (ours trained without motion
augmentation), ``densifier_{arch}_{mode}.pt`` for arch in s2d, pncnn, lidarnet, released.
Each is the training command's dict ``{"arch", "kwargs", "state_dict", "mode", ...}``. A missing
file skips its row with a note; nothing is ever filled in for it.
"""

from __future__ import annotations

import json
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable

import numpy as np

from evaluation import metrics as M
from superlidar.errors import InputError

REPO = Path(__file__).resolve().parents[1]
DEFAULT_WEIGHTS = REPO / "weights"
DEFAULT_REAL = REPO.parent / "shared" / "data" / "real"
VIEWS = ("front", "left", "back", "right")
FORMAT = "superlidar-dataset/1"

# method key -> (display name, checkpoint file template or None for classical methods)
METHODS: dict[str, tuple[str, str | None]] = {
    "sparse": ("Sparse input (no fill)", None),
    "ip_fast": ("IP-basic (fast)", None),
    "ip_multi": ("IP-basic (multiscale)", None),
    "pncnn": ("pNCNN", "densifier_pncnn_{mode}.pt"),
    "s2d": ("Sparse-to-Dense", "densifier_s2d_{mode}.pt"),
    "lidarnet": ("LiDAR-Net", "densifier_lidarnet_{mode}.pt"),
    "released": ("Released (S2D + quadratic comp.)", "densifier_released_{mode}.pt"),
    "ours_noafm": ("Ours (w/o AFM)", "densifier_noafm_{mode}.pt"),
    "ours_nodcm": ("Ours (w/o DCM)", "densifier_nodcm_{mode}.pt"),
    "ours": ("Ours", "densifier_{mode}.pt"),
    "ours_noaug": ("Ours (no motion aug.)", "densifier_noaug_{mode}.pt"),
}
TABLE1 = ("sparse", "ip_fast", "ip_multi", "pncnn", "s2d", "lidarnet", "released", "ours_noafm",
          "ours_nodcm", "ours")


def parse_methods(text: str, allowed=None) -> list[str]:
    keys = [k.strip() for k in text.split(",") if k.strip()]
    bad = [k for k in keys if k not in METHODS or (allowed is not None and k not in allowed)]
    if bad:
        raise InputError(f"unknown method(s) {', '.join(bad)}; choose from {', '.join(allowed or METHODS)}")
    return keys


def set_threads(n: int) -> str:
    import cv2
    import torch

    if n < 1:
        raise InputError("--threads must be >= 1")
    torch.set_num_threads(n)
    cv2.setNumThreads(n)
    return f"cpu ({n} thread{'s' if n > 1 else ''})"


# --------------------------------------------------------------------------- dataset

@dataclass
class Sample:
    id: str
    split: str
    scene: str
    kind: str
    view: str
    path: Path
    speed: float | None = None
    meta: dict = field(default_factory=dict)

    def load(self) -> dict[str, np.ndarray]:
        try:
            with np.load(self.path) as z:
                return {k: z[k] for k in z.files}
        except (OSError, ValueError) as exc:
            raise InputError(f"cannot read sample {self.id} ({self.path.name}): {exc}") from None


class Dataset:
    """A dataset folder in the manifest contract (DESIGN.md, INTERFACES.md)."""

    def __init__(self, root: str | Path):
        self.root = Path(root)
        self.manifest_path = self.root / "manifest.json"
        if not self.manifest_path.is_file():
            raise InputError(f"no manifest.json in {self.root}")
        try:
            self.manifest = json.loads(self.manifest_path.read_text())
        except json.JSONDecodeError as exc:
            raise InputError(f"{self.manifest_path}: not JSON ({exc.msg})") from None
        if self.manifest.get("format") != FORMAT:
            raise InputError(f"{self.manifest_path}: format {self.manifest.get('format')!r}, expected {FORMAT!r}")
        self.all = []
        for s in self.manifest.get("samples", []):
            try:
                self.all.append(Sample(str(s["id"]), s["split"], s.get("scene", ""), s["kind"], s["view"],
                                       self.root / s["path"], s.get("speed"), s))
            except KeyError as exc:
                raise InputError(f"{self.manifest_path}: a sample lacks {exc}") from None

    def select(self, split: str, kind: str, mode: str, limit: int | None = None) -> list[Sample]:
        views = ("pano",) if mode == "pano" else VIEWS
        out = [s for s in self.all if split in (s.split, "any") and s.kind == kind and s.view in views]
        out.sort(key=lambda s: s.id)
        if not out:
            raise InputError(f"{self.root}: no {kind} {mode} samples in split '{split}'")
        return out[:limit] if limit else out


def open_dataset(args, motion: bool = False) -> Dataset:
    """``--data DIR``, or ``--seed S``: build fresh test data from that seed (cached); a seed-built
    set is all test data (fresh layouts of the test-split scenes drawn from world S, with stops
    and noise drawn from S), so every sample of it is scored whatever its split label."""
    if args.data is not None and args.seed is not None:
        raise InputError("give --data or --seed, not both")
    if args.data is not None:
        return Dataset(args.data)
    if args.seed is None:
        raise InputError("give --data DIR or --seed S")
    out = Path(args.cache or Path.home() / ".cache" / "superlidar" / "bench" /
               f"world_{args.seed}_gt{args.seed_sweeps_gt}_{'motion' if motion else 'static'}")
    build_test_data(args.seed, out, args.seed_scenes, args.seed_sweeps_gt, motion)
    args.split = "any"
    return Dataset(out)


def build_test_data(seed: int, out: Path, scenes: list[str] | None = None, sweeps_gt: int = 500,
                    motion: bool = False) -> None:
    """Build (or finish) a test-only dataset from ``seed`` with the dataset builder: fresh layouts
    (world ``seed``, :func:`superlidar.sim.scenes.make_world`) of, by default, the scenes of the
    builder's test split, one static stop each, and (``motion``) one moving sequence at each of
    0.7 and 1.5 m/s."""
    from superlidar.sim import dataset as ds
    from superlidar.sim import scenes as sc

    if scenes is None:
        names = list(sc.DEFAULT_SCENES)
        street = {n for n in names if ds.scene_setup(n, 0)["street"]}
        scenes = [n for n, split in ds.split_scenes(names, street).items() if split == "test"]
    cfg = ds.BuildConfig(scenes=list(scenes), seed=int(seed), world=int(seed), stops_per_scene=1,
                         sweeps_gt=int(sweeps_gt), motion_seqs=2 if motion else 0)
    ds.build_dataset(out, cfg, progress=True)


# --------------------------------------------------------------------------- methods

@dataclass
class Method:
    key: str
    name: str
    run: Callable[[np.ndarray, np.ndarray], dict]
    device: str
    arch: str | None = None
    path: Path | None = None


def _build(arch: str, kwargs: dict):
    try:
        from densifier.registry import build_model
        return build_model(arch, **kwargs)
    except ImportError:
        pass
    from densifier.baselines.lidarnet import LidarNet
    from densifier.baselines.pncnn import PNCNN
    from densifier.baselines.released import ReleasedNet
    from densifier.baselines.s2d import SparseToDense
    local = {"s2d": SparseToDense, "pncnn": PNCNN, "lidarnet": LidarNet, "released": ReleasedNet}
    if arch == "ours":
        from densifier.model import SuperDensifier
        return SuperDensifier(**kwargs)
    if arch not in local:
        raise InputError(f"unknown arch {arch!r} in checkpoint")
    return local[arch](**kwargs)


def load_checkpoint(path: Path, device: str = "cpu"):
    """Rebuild a model from a training checkpoint; InputError if it is not one or does not fit."""
    from densifier.infer import load_checkpoint as load

    ck = load(path)
    try:
        model = _build(ck["arch"], dict(ck.get("kwargs") or {}))
        model.load_state_dict(ck["state_dict"])
    except (RuntimeError, TypeError, ValueError) as exc:
        raise InputError(f"{path.name}: weights do not fit arch {ck['arch']!r}: "
                         f"{' '.join(str(exc).split())[:160]}") from None
    return model.to(device).eval(), ck


def torch_runner(model, device: str, bf16: bool = False) -> Callable:
    """numpy (H, W) in, numpy out; the time it takes is end to end (copies included, CUDA
    synchronised)."""
    import contextlib

    import torch

    cuda = str(device).startswith("cuda")

    def run(inten: np.ndarray, depth: np.ndarray) -> dict:
        ti = torch.from_numpy(np.ascontiguousarray(inten, np.float32))[None, None].to(device)
        td = torch.from_numpy(np.ascontiguousarray(depth, np.float32))[None, None].to(device)
        amp = torch.autocast("cuda" if cuda else "cpu", dtype=torch.bfloat16) if bf16 else contextlib.nullcontext()
        with torch.inference_mode(), amp:
            out = model(ti, td)
        res = {k: out[k][0, 0].float().cpu().numpy() for k in ("intensity", "depth", "compensated") if k in out}
        if cuda:
            torch.cuda.synchronize()
        return res

    return run


def device_name(device: str, cpu_label: str) -> str:
    if str(device).startswith("cuda"):
        import torch
        return f"{torch.cuda.get_device_name(torch.device(device))} (GPU)"
    return cpu_label


def prepare_static(args):
    """What the static-sample benches share: threads, dataset, samples, methods and a note list.

    Returns ``(data, samples, methods, notes)``.
    """
    keys = parse_methods(args.methods)
    cpu = set_threads(args.threads)
    data = open_dataset(args)
    samples = data.select(args.split, "static", args.mode, args.limit)
    notes: list[str] = []
    methods = make_methods(keys, args.weights, args.mode, args.device, cpu, notes, args.bf16,
                           args.int8)
    return data, samples, methods, notes


def checkpoint_summary(ck: dict) -> str:
    """What a learned row was trained with, so rows trained for different lengths are not
    compared blindly: e.g. ``step 1100 of 3000, motion augmentation on``."""
    train = ck.get("train") or {}
    steps = train.get("steps")
    text = f"step {ck.get('step', '?')}" + (f" of {steps}" if steps else "")
    if "augment" in train:
        text += ", motion augmentation " + ("on" if train["augment"] else "off")
    return text


def make_methods(keys: list[str], weights: Path, mode: str, device: str, cpu_label: str,
                 notes: list[str], bf16: bool = False, int8: bool = False) -> list[Method]:
    """The methods asked for that can run; a learned one without its checkpoint is skipped with a
    note. ``int8``: our rows' calibrated blocks in int8 where a calibration lies beside their weights
    (``densifier/int8.py``; a note says which ran in fp32 for want of one)."""
    from densifier.baselines import ip_basic

    wrap = mode == "pano"
    out: list[Method] = []
    for key in keys:
        name, tmpl = METHODS[key]
        if key == "sparse":
            out.append(Method(key, name, lambda i, d: {"intensity": i, "depth": d}, "-"))
        elif key in ("ip_fast", "ip_multi"):
            m = "fast" if key == "ip_fast" else "multiscale"
            out.append(Method(key, name, lambda i, d, m=m: dict(zip(("intensity", "depth"),
                                                                  ip_basic(i, d, wrap=wrap, mode=m))),
                              cpu_label))
        else:
            path = Path(weights) / tmpl.format(mode=mode)
            if not path.is_file():
                notes.append(f"{name}: skipped, no checkpoint {path}")
                continue
            model, ck = load_checkpoint(path, device)
            if ck.get("mode") not in (None, mode):
                notes.append(f"{name}: checkpoint {path.name} was trained for mode {ck.get('mode')!r}")
            notes.append(f"{name}: {path.name}, {checkpoint_summary(ck)}")
            dev = device_name(device, cpu_label) + (", bf16" if bf16 else "")
            if int8 and key.startswith("ours") and _to_int8(model, path, device, notes, name):
                dev = device_name(device, cpu_label) + ", int8"
            out.append(Method(key, name, torch_runner(model, device, bf16), dev, ck.get("arch"), path))
    return out


def _to_int8(model, path: Path, device: str, notes: list[str], name: str) -> bool:
    """Quantize ``model``'s calibrated blocks in place from the calibration beside ``path``; False
    (with a note) where there is none and it stays fp32."""
    import torch

    from densifier.int8 import apply_calibration, calibration_path

    if str(device) != "cpu":
        raise InputError("--int8 runs on the CPU (--device cpu)")
    blocks = apply_calibration(model, path)
    if blocks is None:
        notes.append(f"{name}: fp32, no int8 calibration for {path.name} (looked for "
                     f"{calibration_path(path).name})")
        return False
    model.to(memory_format=torch.channels_last)
    notes.append(f"{name}: int8 blocks {' '.join(blocks)}")
    return True


def timed(method: Method, inten: np.ndarray, depth: np.ndarray) -> tuple[dict, float]:
    t0 = time.perf_counter()
    out = method.run(inten, depth)
    return out, (time.perf_counter() - t0) * 1e3


# --------------------------------------------------------------------------- scoring

@dataclass
class Tally:
    """Per-image scores of one method on one group of samples."""

    scores: list = field(default_factory=list)        # L2 vs dense intensity
    comp: list = field(default_factory=list)          # L3 vs reflectance
    raw_refl: list = field(default_factory=list)      # L2 vs reflectance
    depth_rmse: list = field(default_factory=list)    # metres, on GT returns
    ms: list = field(default_factory=list)

    def add(self, out: dict, arr: dict, ms: float | None) -> None:
        gt, gd = arr["dense_intensity"], arr["dense_depth"]
        valid = gd > 0
        self.scores.append(M.score(out["intensity"], gt, valid))
        if valid.any():
            self.depth_rmse.append(M.rmse(out["depth"], gd, valid))
        refl = arr.get("reflectance")
        if "compensated" in out and refl is not None and (refl > 0).any():
            self.comp.append(M.score(out["compensated"], refl, refl > 0))
            self.raw_refl.append(M.score(out["intensity"], refl, refl > 0))
        if ms is not None:
            self.ms.append(ms)


def rows_of(method: Method, tally: Tally, **fields) -> list[dict]:
    """Table rows (masked and paper protocol) of one method; extra rows for the compensated
    output against the true reflectance where the method has one."""
    ms = float(np.median(tally.ms)) if tally.ms and method.key != "sparse" else None
    dev = method.device if method.key != "sparse" else None
    rows = []

    def block(label, scores, target):
        if not scores:
            return
        mean = M.mean_scores(scores)
        for proto in M.PROTOCOLS:
            ps = [s[proto]["psnr"] for s in scores]
            rows.append({"method": label, "protocol": proto, **mean[proto], "ms": ms, "device": dev,
                         "target": target, "n": len(scores), "psnr_min": float(np.min(ps)),
                         "psnr_max": float(np.max(ps)), **fields})

    block(method.name, tally.scores, "dense_intensity")
    if rows and tally.depth_rmse:
        for r in rows:
            r["depth_rmse_m"] = float(np.mean(tally.depth_rmse))
    block(f"{method.name}: L2 vs reflectance", tally.raw_refl, "reflectance")
    block(f"{method.name}: L3 (compensated) vs reflectance", tally.comp, "reflectance")
    return rows


def log_images(rec, index: int, prefix: str, images: dict[str, np.ndarray]) -> None:
    """One frame of the Rerun recording: each [0, 1] intensity image under ``prefix/<name>``."""
    if rec is None:
        return
    from superlidar.viz import log_image, set_frame

    set_frame(rec, index)
    for name, img in images.items():
        log_image(rec, f"{prefix}/{name}", img)


def run_methods(methods: list[Method], samples: list[Sample], input_key: str,
                group: Callable[[Sample], object] = lambda s: None, keep_first: bool = False,
                desc: str = "scoring", rec=None, prefix: str = "bench"):
    """Score every method on every sample; returns ``{group: {method key: Tally}}`` and, when
    ``keep_first``, the first sample's arrays and outputs (for figures)."""
    from tqdm import tqdm

    res: dict = {}
    first = None
    warm = set()
    for si, s in enumerate(tqdm(samples, desc=desc, unit="img", leave=False)):
        arr = s.load()
        ki, kd = f"{input_key}_intensity", f"{input_key}_depth"
        for k in (ki, kd, "dense_intensity", "dense_depth"):
            if k not in arr:
                raise InputError(f"sample {s.id} ({s.path.name}) lacks {k}")
        inten, depth = arr[ki].astype(np.float32), arr[kd].astype(np.float32)
        g = res.setdefault(group(s), {})
        outs = {}
        for m in methods:
            if m.key not in warm and m.key != "sparse":
                m.run(inten, depth)  # warm-up: first call allocates
            warm.add(m.key)
            out, ms = timed(m, inten, depth)
            g.setdefault(m.key, Tally()).add(out, arr, ms)
            outs[m.key] = out
        if rec is not None:
            imgs = {"input": inten, "ground_truth": arr["dense_intensity"]}
            for k, o in outs.items():
                imgs[k] = o["intensity"]
                if "compensated" in o:
                    imgs[f"{k}_compensated"] = o["compensated"]
            log_images(rec, si, f"{prefix}/{s.view}", imgs)
        if keep_first and si == 0:
            first = (s, arr, outs)
    return res, first
