"""Self-supervised fine-tune of the panorama densifier on a user's own bags (no dense ground
truth, no reflectance): ``superlidar train densifier --from-bags BAG ... --init WEIGHTS``.

Frames: each bag's sweeps go through KISS-ICP and are fused N at a time (:func:`superlidar.fusion.
fused_frames`, the way ``superlidar densify`` fuses them); every ``keyframe_stride``-th fused frame
is projected to the panorama and kept with its odometry pose.

Objective, per step (:meth:`SelfSupTask.loss`):

* **Hidden returns** (the leave-points-out protocol of ``bench real``): a seeded share ``hide`` of
  a frame's returned pixels is taken out of the input; L2 and D2 are scored (L1, D2 / 40 m) on those
  hidden pixels only, against their measured intensity and range. A pixel fed to the network never
  carries a target (:func:`hide_returns` leaves the targets of fed pixels at zero and the loss masks
  them out): the network cannot copy its input.
* **L3 consistency** (the DCM's job: one surface, one reflectance): two frames of a bag a few metres
  apart (``pair_gap``) see the same surfaces from other ranges and angles. A return of frame b moved
  by the odometry poses into frame a, landing on a pixel where a has a return at the same range
  (within 3 % + 5 cm) and seen at a range at least 15 % different, pairs two pixels
  (:func:`correspondences`); the loss is the L1 of L3 between them. The DCM sees L2 and D2 without
  gradient, so this term trains the DCM alone; its weights are pulled towards the ``--init`` ones
  (``w_anchor``, sum of squares), since a constant L3 would also be consistent.

Training runs in the one loop (:func:`superlidar.training.fit`): resumable exactly, the
checkpoints are densifier checkpoints that ``Densifier.load`` reads. Every ``val_every``-th frame
is held out (with a fixed hidden draw) to pick ``best.pt``.
"""

from __future__ import annotations

import math
import os
import platform
from pathlib import Path

import numpy as np

from superlidar.errors import InputError
from superlidar.training import Task

FRAMES_NAME = "frames.npz"
"""The run folder's copy of the fused frames, pairs and poses (``--resume`` reads it, so a resumed
run trains on exactly the frames of the first)."""
MIN_RATIO = 1.15          # a pair's two ranges differ by at least this factor
DEPTH_TOL = (0.03, 0.05)  # relative, absolute (m): the same surface in both frames


# --------------------------------------------------------------------------- the objective


def hide_returns(intensity: np.ndarray, depth: np.ndarray, share: float, rng: np.random.Generator):
    """Split one frame's returns: ``(input intensity, input depth, target intensity, target depth,
    hidden mask)``. A returned pixel is hidden with probability ``share``; hidden pixels are empty
    in the input and hold the measured values in the targets; every other pixel's target is 0 and
    outside the mask."""
    valid = depth > 0
    hidden = valid & (rng.random(depth.shape) < share)
    keep = valid & ~hidden
    f32 = np.float32
    return (np.where(keep, intensity, 0).astype(f32), np.where(keep, depth, 0).astype(f32),
            np.where(hidden, intensity, 0).astype(f32), np.where(hidden, depth, 0).astype(f32), hidden)


def hidden_loss(out: dict, batch: dict, depth_scale: float = 40.0, w_depth: float = 1.0):
    """(loss, intensity L1, depth L1) of L2 and D2 on the hidden returns only (``batch["hidden"]``)."""
    from densifier.train import masked_l1

    m = batch["hidden"]
    li = masked_l1(out["intensity"].float(), batch["target_intensity"], m)
    ld = masked_l1(out["depth"].float() / depth_scale, batch["target_depth"] / depth_scale, m)
    return li + w_depth * ld, li, ld


def consistency_loss(L3, pairs):
    """Mean |L3_a - L3_b| over the pixel pairs ``pairs`` (K, 4) long: (image a, flat pixel a,
    image b, flat pixel b); None where there are none."""
    if pairs is None or len(pairs) == 0:
        return None
    f = L3.float().reshape(L3.shape[0], -1)
    return (f[pairs[:, 0], pairs[:, 1]] - f[pairs[:, 2], pairs[:, 3]]).abs().mean()


def anchor_loss(module, anchor: dict):
    """Sum of squared differences of ``module``'s weights from ``anchor`` (name -> tensor)."""
    tot = None
    for k, p in module.named_parameters():
        if k in anchor:
            d = ((p - anchor[k].to(p.device)) ** 2).sum()
            tot = d if tot is None else tot + d
    return tot


# --------------------------------------------------------------------------- frames from bags


def correspondences(xyz_b: np.ndarray, flat_b: np.ndarray, a_T_b: np.ndarray, depth_a: np.ndarray,
                    pano, min_ratio: float = MIN_RATIO, tol=DEPTH_TOL):
    """Pixels of frame a and frame b that see the same surface: ``(flat_a, flat_b)`` int64.

    ``xyz_b`` (N, 3): the returns of b (sensor frame) at its returned pixels ``flat_b``; ``a_T_b``
    moves them into a's frame, where they must land on a pixel of ``depth_a`` holding a return at
    their range (within ``tol``: relative, absolute metres), seen at a range that differs from b's by
    ``min_ratio`` or more."""
    p = xyz_b @ a_T_b[:3, :3].T + a_T_b[:3, 3]
    r_a = np.linalg.norm(p, axis=1)
    r_b = np.linalg.norm(xyz_b, axis=1)
    rf, cf = pano.pixel_coords(p)
    row, col = np.floor(rf).astype(np.int64), np.floor(cf).astype(np.int64)
    H, W = depth_a.shape
    ok = (row >= 0) & (row < H) & (col >= 0) & (col < W) & (r_a > 0)
    fa = np.where(ok, row * W + col, 0)
    d = depth_a.reshape(-1)[fa]
    ok &= (d > 0) & (np.abs(d - r_a) < tol[0] * r_a + tol[1])
    ratio = np.maximum(r_a, r_b) / np.maximum(np.minimum(r_a, r_b), 1e-6)
    ok &= ratio >= min_ratio
    return fa[ok].astype(np.int64), np.asarray(flat_b)[ok].astype(np.int64)


def pair_frames(positions: np.ndarray, groups: np.ndarray, gap, allowed: np.ndarray,
                per_frame: int = 2) -> list[tuple[int, int]]:
    """Frame pairs (a, b), a < b, of one group (bag) whose positions lie ``gap`` = (min, max)
    metres apart: for each allowed frame a, the first ``per_frame`` later allowed frames in range."""
    out = []
    n = len(positions)
    for a in range(n):
        if not allowed[a]:
            continue
        got = 0
        for b in range(a + 1, n):
            if groups[b] != groups[a] or got >= per_frame:
                break
            if not allowed[b]:
                continue
            dist = float(np.linalg.norm(positions[b] - positions[a]))
            if gap[0] <= dist <= gap[1]:
                out.append((a, b))
                got += 1
            elif dist > gap[1]:
                break
    return out


def frames_from_scan_lists(scan_lists, sweeps: int, stride: int, gap, val_every: int,
                           progress: bool = True) -> dict:
    """The training frames of several sweep streams (each a list of :class:`~superlidar.scan.Scan`
    of one bag): panorama images, poses, held-out flags and the consistency pairs
    (see :func:`save_frames` for the arrays)."""
    from superlidar.fusion import fused_frames
    from superlidar.projection import PanoramicProjection

    pano = PanoramicProjection()
    I, D, P, G, pts = [], [], [], [], []
    for g, scans in enumerate(scan_lists):
        it = fused_frames(scans, sweeps, "odometry")
        if progress:
            from tqdm import tqdm

            it = tqdm(it, total=max(0, len(scans) - sweeps + 1), desc=f"odometry {g + 1}/{len(scan_lists)}",
                      unit="sweep", leave=False)
        for i, _scan, fused, T in it:
            if (i - (sweeps - 1)) % stride or len(fused) < 100:
                continue
            p = pano.project(fused.xyz, fused.intensity)
            if (p.depth > 0).sum() < 100:
                continue
            flat = np.flatnonzero(p.index.reshape(-1) >= 0)
            I.append(p.intensity)
            D.append(p.depth)
            P.append(np.asarray(T, np.float64))
            G.append(g)
            pts.append((np.asarray(fused.xyz, np.float32)[p.index.reshape(-1)[flat]], flat))
    if not I:
        raise InputError("the bags gave no fused frame with returns")
    P, G = np.stack(P), np.array(G, np.int64)
    n = len(I)
    held = (np.arange(n) % val_every == val_every - 1) if n >= val_every else np.zeros(n, bool)
    pairs = pair_frames(P[:, :3, 3], G, gap, ~held)
    pa, pb, fa, fb, cnt = [], [], [], [], []
    for a, b in pairs:
        xa, xb = correspondences(pts[b][0], pts[b][1], np.linalg.inv(P[a]) @ P[b], D[a], pano)
        if len(xa) == 0:
            continue
        pa.append(a)
        pb.append(b)
        fa.append(xa)
        fb.append(xb)
        cnt.append(len(xa))
    return {"intensity": np.stack(I).astype(np.float32), "depth": np.stack(D).astype(np.float32),
            "pose": P, "group": G, "held": held,
            "pair_a": np.array(pa, np.int64), "pair_b": np.array(pb, np.int64),
            "pair_count": np.array(cnt, np.int64),
            "flat_a": np.concatenate(fa) if fa else np.zeros(0, np.int64),
            "flat_b": np.concatenate(fb) if fb else np.zeros(0, np.int64)}


def frames_from_bags(bags, topic, sweeps: int, stride: int, gap, val_every: int,
                     progress: bool = True) -> dict:
    """:func:`frames_from_scan_lists` of the bags' sweeps (InputError: a bag that is missing or
    unreadable, or with fewer than ``sweeps`` non-empty sweeps)."""
    from superlidar.io import read_scans

    lists = []
    for b in bags:
        if not Path(b).exists():
            raise InputError(f"bag not found: {b}")
        scans = [s for s in read_scans(b, topic) if len(s)]
        if len(scans) < sweeps:
            raise InputError(f"{b}: only {len(scans)} non-empty sweeps (need {sweeps})")
        lists.append(scans)
    return frames_from_scan_lists(lists, sweeps, stride, gap, val_every, progress)


def save_frames(path: Path, frames: dict) -> None:
    """Write the frames (``intensity``, ``depth`` (K, H, W), ``pose`` (K, 4, 4), ``group``,
    ``held``, the pairs ``pair_a``, ``pair_b``, ``pair_count`` and their pixels ``flat_a``,
    ``flat_b``) atomically."""
    from superlidar.io.atomic import save_npz

    save_npz(path, **frames)


def load_frames(path: Path) -> dict:
    try:
        with np.load(path) as z:
            return {k: z[k] for k in z.files}
    except (OSError, ValueError) as exc:
        raise InputError(f"{path}: unreadable frames ({exc})") from None


# --------------------------------------------------------------------------- the task


def crop_columns(width: int, crop: int, centre: int) -> np.ndarray:
    """The ``crop`` panorama columns centred on ``centre`` (wrapping the azimuth)."""
    return (centre - crop // 2 + np.arange(crop)) % width


class SelfSupTask(Task):
    """The self-supervised fine-tune for :func:`superlidar.training.fit` (see the module)."""
    kind = "densifier"
    warmup, floor, clip = 20, 0.05, 1.0
    plot_every_s = 60.0

    def __init__(self, cfg, seed: int, frames: dict, init_ckpt: dict, steps: int, info: dict):
        from superlidar.training import Phase

        self.cfg, self.ss, self.frames, self.init_ckpt = cfg, cfg.selfsup, frames, init_ckpt
        self.seed, self.lr, self.every, self.steps, self.info = seed, cfg.lr, cfg.ckpt_every, steps, info
        self.phases = [Phase("selfsup", steps=steps, stop_at=cfg.stop_at)]
        held = frames["held"].astype(bool)
        self.train_idx = np.flatnonzero(~held)
        self.val_idx = np.flatnonzero(held)
        off = np.concatenate([[0], np.cumsum(frames["pair_count"])])
        self.pair_px = [(frames["flat_a"][off[k]:off[k + 1]], frames["flat_b"][off[k]:off[k + 1]])
                        for k in range(len(frames["pair_a"]))]
        self.anchor = None

    def build(self, rt, ckpt):
        import torch

        from densifier.infer import build_from_checkpoint

        self.rt = rt
        self.model = build_from_checkpoint(self.init_ckpt, self.info.get("init", "--init")).train().to(rt.device)
        if rt.device.type == "cpu":
            self.model = self.model.to(memory_format=torch.channels_last)
        dcm = getattr(self.model, "dcm", None)
        self.anchor = None if dcm is None else \
            {k: v.detach().clone() for k, v in dcm.named_parameters()}
        return self.model

    def state_dict(self):
        return {"anchor": self.anchor} if self.anchor is not None else {}

    def load_state_dict(self, ckpt):
        if ckpt.get("anchor") is not None:
            self.anchor = {k: v.clone() for k, v in ckpt["anchor"].items()}

    def payload(self, model, best, metrics):
        c = self.init_ckpt
        return {"model_version": c.get("model_version", 1), "arch": c["arch"], "kwargs": c["kwargs"],
                "mode": "pano",
                "state_dict": {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()},
                "train": {**self.info, "wall_s": self.state.seconds}, "projection": c.get("projection", {}),
                "val": metrics}

    def save(self, path, payload):
        from densifier.train import save_checkpoint

        save_checkpoint(path, payload)

    def _draw(self, rng, k: int, centre: int | None):
        """One frame ``k`` with hidden returns, cropped around ``centre`` (None: random): arrays
        and the crop's columns."""
        I, D = self.frames["intensity"][k], self.frames["depth"][k]
        W, crop = I.shape[1], self.ss.crop_width
        cols = None
        if crop and crop < W:
            if centre is None:
                vc = np.flatnonzero((D > 0).any(0))
                centre = int(rng.choice(vc)) if len(vc) else int(rng.integers(W))
            cols = crop_columns(W, crop, centre + int(rng.integers(-crop // 8, crop // 8 + 1)))
            I, D = I[:, cols], D[:, cols]
        return hide_returns(I, D, self.ss.hide, rng), cols

    def batch(self, rt, step, phase_step):
        import torch

        from densifier.train import step_seed

        rng = np.random.default_rng(step_seed(self.seed, step, rt.rank))
        torch.manual_seed(step_seed(self.seed, step, rt.rank))
        W = self.frames["intensity"].shape[2]
        items, pairs, cols_list = [], [], []
        n_pairs = self.cfg.batch // 2 if len(self.pair_px) and self.ss.w_consist > 0 else 0
        for _ in range(n_pairs):
            q = int(rng.integers(len(self.pair_px)))
            fa, fb = self.pair_px[q]
            j = int(rng.integers(len(fa)))
            ca, cb = int(fa[j] % W), int(fb[j] % W)
            (xa, cols_a), (xb, cols_b) = self._draw(rng, int(self.frames["pair_a"][q]), ca), \
                self._draw(rng, int(self.frames["pair_b"][q]), cb)
            ia, ib = len(items), len(items) + 1
            items += [xa, xb]
            cols_list += [cols_a, cols_b]
            pa, pb = self._in_crop(fa, cols_a, W), self._in_crop(fb, cols_b, W)
            ok = (pa >= 0) & (pb >= 0)
            pairs.append(np.stack([np.full(ok.sum(), ia), pa[ok], np.full(ok.sum(), ib), pb[ok]], 1))
        while len(items) < self.cfg.batch:
            x, cols = self._draw(rng, int(rng.choice(self.train_idx)), None)
            items.append(x)
            cols_list.append(cols)
        b = self._collate(items, np.concatenate(pairs) if pairs else None, rt.device)
        if cols_list[0] is not None:   # the crops' own pixel bearings, for the DCM's normals
            full = self._bearings(rt.device)
            b["bearings"] = torch.stack([full[:, :, torch.from_numpy(c).to(rt.device)] for c in cols_list])
        return b

    def _bearings(self, device):
        """(3, H, W) unit bearings of the whole panorama's pixels."""
        H, W = self.frames["intensity"].shape[1:]
        return self.model.bearings(H, W, device)[0]

    @staticmethod
    def _in_crop(flat, cols, W):
        """Flat indices of the full panorama as flat indices of its crop (-1 outside)."""
        if cols is None:
            return flat
        crop = len(cols)
        where = np.full(W, -1, np.int64)
        where[cols] = np.arange(crop)
        r, c = flat // W, where[flat % W]
        return np.where(c >= 0, r * crop + c, -1)

    @staticmethod
    def _collate(items, pairs, device):
        import torch

        names = ("intensity", "depth", "target_intensity", "target_depth", "hidden")
        b = {n: torch.from_numpy(np.stack([it[i] for it in items])[:, None].copy()).to(device)
             for i, n in enumerate(names)}
        b["pairs"] = None if pairs is None else torch.from_numpy(pairs.astype(np.int64)).to(device)
        return b

    def forward(self, net, batch):
        """The network on the batch; on crops, the DCM gets the crops' true bearings (a crop is
        no 360 deg panorama of its own width)."""
        if batch.get("bearings") is None or getattr(net, "dcm", None) is None:
            return net(batch["intensity"], batch["depth"])
        L2, D2 = net.unet(batch["intensity"], batch["depth"])
        L3, _ = net.dcm(L2, D2, batch["bearings"])
        return {"intensity": L2, "depth": D2, "compensated": L3}

    def loss(self, out, batch):
        total, li, ld = hidden_loss(out, batch, w_depth=self.cfg.w_depth)
        parts = {"hidden_l1": float(li.detach())}
        if "compensated" in out and self.ss.w_consist > 0:
            lc = consistency_loss(out["compensated"], batch["pairs"])
            if lc is not None:
                total = total + self.ss.w_consist * lc
                parts["consist"] = float(lc.detach())
        if self.anchor is not None and self.ss.w_anchor > 0:
            total = total + self.ss.w_anchor * anchor_loss(self.model.dcm, self.anchor)
        return total, parts

    def validate(self, rt):
        """Hidden-return L1 and PSNR of L2 on the held-out frames (a fixed hidden draw)."""
        import torch

        idx = self.val_idx if len(self.val_idx) else self.train_idx
        idx = idx[np.linspace(0, len(idx) - 1, min(self.cfg.val_samples, len(idx))).round().astype(int)]
        l1, psnr = [], []
        self.model.eval()
        with torch.no_grad():
            for k in idx:
                rng = np.random.default_rng([self.seed, 7, int(k)])
                x = hide_returns(self.frames["intensity"][k], self.frames["depth"][k], self.ss.hide, rng)
                b = self._collate([x], None, rt.device)
                with rt.autocast():
                    out = self.model(b["intensity"], b["depth"])
                _, li, _ = hidden_loss(out, b, w_depth=self.cfg.w_depth)
                m = b["hidden"]
                mse = float(((out["intensity"].float() - b["target_intensity"]) ** 2)[m].mean())
                l1.append(float(li))
                psnr.append(10 * math.log10(1.0 / max(mse, 1e-12)))
        self.model.train()
        return {"val": float(np.mean(l1)), "val_psnr_hidden": float(np.mean(psnr))}

    def train_record(self, step, phase, parts, lr, smooth, elapsed):
        return {"step": step, "train": smooth, "lr": lr, **parts}

    def check_line(self, step, phase, metrics, smooth, seconds):
        return (f"step {step}/{self.steps}: loss {smooth:.4f}, held-out hidden-return L1 {metrics['val']:.4f}, "
                f"PSNR {metrics['val_psnr_hidden']:.2f} dB, {seconds:.0f} s")

    def plot(self, path, log):
        from densifier.train import plot_curve

        plot_curve(path, log)


def checked_init(cfg, init) -> dict:
    """The ``--init`` checkpoint, once the settings and it are fit for a fine-tune (else
    InputError, before any work)."""
    from densifier.infer import load_checkpoint

    c = cfg.selfsup
    if c.crop_width % 16:
        raise InputError(f"selfsup.crop_width {c.crop_width}: a multiple of 16 (or 0)")
    if len(c.pair_gap) != 2 or not 0 <= c.pair_gap[0] <= c.pair_gap[1]:
        raise InputError(f"selfsup.pair_gap {c.pair_gap}: two distances, min <= max")
    if cfg.batch < 1:
        raise InputError("batch must be >= 1")
    ckpt = load_checkpoint(init)
    if ckpt.get("arch") != "ours":
        raise InputError(f"--init {init}: --from-bags fine-tunes our densifier (arch ours), "
                         f"not {ckpt.get('arch')!r}")
    if ckpt.get("mode", "pano") != "pano":
        raise InputError(f"--init {init}: --from-bags fine-tunes panorama weights, not "
                         f"'{ckpt.get('mode')}'")
    return ckpt


DEFAULT_STEPS = 300


def fine_tune(cfg, frames: dict, init: str | Path, out: str | Path, seed: int = 0,
              resume: bool = False, device: str = "cpu", threads: int | None = None,
              precision: str = "auto", progress: bool = True):
    """Fine-tune the densifier ``init`` on ``frames`` (:func:`frames_from_bags`) into the run
    folder ``out``; ``resume``: continue ``out/last.pt`` (its frames, settings and init).
    Returns the loop's :class:`~superlidar.training.State`."""
    import dataclasses

    from densifier.config import SelfSupConfig
    from superlidar import training

    out = Path(out)
    rt = training.start(device, threads, precision, require_native=True)
    if rt.world > 1:
        raise InputError("--from-bags trains in one process (no torchrun)")
    ckpt = None
    if resume:
        ckpt = training.read_last(out, "densifier")
        t = ckpt.get("train", {})
        if "selfsup" not in t:
            raise InputError(f"--resume: {out / 'last.pt'} is no --from-bags run")
        seed, init = int(t["seed"]), t["init"]
        cfg = dataclasses.replace(cfg, batch=int(t["batch"]), lr=float(t["lr"]), sweeps=int(t["sweeps"]),
                                  w_depth=float(t["w_depth"]), selfsup=SelfSupConfig(**t["selfsup"]))
        if cfg.steps is None:
            cfg = dataclasses.replace(cfg, steps=int(t["steps"]))
    init_ckpt = checked_init(cfg, init)
    c = cfg.selfsup
    if not np.any(~frames["held"].astype(bool)):
        raise InputError("every frame is held out: give a longer bag or a larger selfsup.val_every")
    steps = cfg.steps if cfg.steps is not None else DEFAULT_STEPS
    info = {"seed": seed, "steps": steps, "batch": cfg.batch, "lr": cfg.lr, "sweeps": cfg.sweeps,
            "w_depth": cfg.w_depth, "init": str(init), "selfsup": dataclasses.asdict(c),
            "objective": "self-supervised (hidden returns + L3 consistency)",
            "frames": int(len(frames["intensity"])), "held_out": int(frames["held"].sum()),
            "pairs": int(len(frames["pair_a"])), "pair_pixels": int(frames["pair_count"].sum()),
            "precision": "bf16" if rt.bf16 else "fp32", "device": str(rt.device),
            "machine": f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cpus".strip()}
    task = SelfSupTask(cfg, seed, frames, init_ckpt, steps, info)
    st = training.fit(task, rt, out, ckpt, progress=progress, desc="fine-tune (self-supervised)")
    training.stop(rt)
    return st


def train_from_bags(args) -> int:
    """``superlidar train densifier --from-bags``: frames from the bags (or, with ``--resume``,
    the run's ``frames.npz``), then :func:`fine_tune`."""
    import time

    from densifier.infer import SHIPPED
    from superlidar.config import record

    cfg = args.config
    c = cfg.selfsup
    out = Path(args.out)
    init = args.init or str(SHIPPED["pano"])
    t0 = time.perf_counter()
    if args.resume:
        if not (out / FRAMES_NAME).is_file():
            raise InputError(f"--resume: {out / FRAMES_NAME} does not exist")
        frames = load_frames(out / FRAMES_NAME)
    else:
        checked_init(cfg, init)
        frames = frames_from_bags(args.from_bags, args.topic, cfg.sweeps, c.keyframe_stride,
                                  tuple(c.pair_gap), c.val_every, progress=not args.no_progress)
        out.mkdir(parents=True, exist_ok=True)
        save_frames(out / FRAMES_NAME, frames)
        record(cfg, out)
    st = fine_tune(cfg, frames, init, out, args.seed, args.resume, args.device, args.threads,
                   args.precision, progress=not args.no_progress)
    last = next((h for h in reversed(st.log) if "val" in h), {})
    print(f"fine-tuned {init} on {len(frames['intensity'])} frames ({int(frames['held'].sum())} held out, "
          f"{len(frames['pair_a'])} pairs) to step {st.step} ({time.perf_counter() - t0:.0f} s); "
          f"held-out hidden-return PSNR {last.get('val_psnr_hidden', float('nan')):.2f} dB; "
          f"checkpoints {out / 'last.pt'} and {out / 'best.pt'}")
    return 0
