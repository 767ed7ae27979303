"""Train a densifier (ours or a learned baseline) on a superlidar dataset.

Losses (masked to pixels where the dense ground truth has a return): L1 of L2 against the dense
intensity, L1 of D2 / 40 m against the dense depth, and L1 of L3 against the true surface
reflectance (where it is known). Inputs are motion-augmented sweeps (paper Eq. 5) projected on the
fly, unless --no-augment. Seeded: every step draws its samples and augmentation from (seed, step,
rank), so --resume continues exactly (same weights as an uninterrupted run) when the run is
step-limited; with --minutes the learning-rate schedule follows the wall-clock budget.
Runs as one process or under `torchrun --nproc_per_node N -m superlidar.cli train densifier ...` (DistributedDataParallel; gloo on CPU,
nccl on GPU). Writes RUN/last.pt, RUN/best.pt (lowest validation loss), RUN/curve.png, RUN/log.json, and with
``keep_every`` RUN/steps/step_N.pt (the learning curve's points, ``evaluation.learning_curve``).
Data: one dataset split by its manifest, or many worlds (``--data W.. --val-data V..``: every
sample of each). ``crop: [H, W]`` trains on random full-height crops of the panorama
(:func:`densifier.data.crop_columns`, taken across the azimuth seam) with the crop's side edges
zero-padded, and validates on whole panoramas with the azimuth wrapped.
The loop (seeding, processes, resume, checkpoints, schedule, progress) is the shared one,
:func:`superlidar.training.fit`; :class:`DensifierTask` is what the densifier brings to it.
"""

from __future__ import annotations

import math
import os
import platform
from pathlib import Path

import numpy as np

from superlidar.errors import InputError
from superlidar.training import Task


def masked_l1(pred, target, mask):
    import torch

    m = mask.to(pred.dtype)
    return (torch.abs(pred - target) * m).sum() / torch.clamp(m.sum(), min=1.0)


def masked_rmse(pred, target, mask):
    import torch

    m = mask.to(pred.dtype)
    mse = ((pred - target) ** 2 * m).sum() / torch.clamp(m.sum(), min=1.0)
    return torch.sqrt(mse + 1e-8)


def losses(out: dict, batch: dict, depth_scale: float = 40.0, w_depth: float = 1.0,
           w_comp: float = 1.0, w_empty: float = 0.0, intensity_loss: str = "l1",
           w_conf: float = 0.0) -> dict:
    """Masked losses of one batch: ``{"total", "intensity", "depth", "compensated"}`` and,
    with ``w_empty > 0``, ``"empty"``: L2 against 0 where the dense ground truth has no return
    (sky, beyond range), so the dense image stays dark there as the ground truth is, instead of
    painting texture into the sky (the paper's loss covers every pixel). Depth and L3 are L1;
    L2 is L1 or, with ``intensity_loss="rmse"``, the root mean square error, whose minimum is
    the conditional mean and so the highest PSNR (L1's is the median). A network with an output
    ``"confidence"`` (pNCNN) also gets its own probabilistic loss
    (:func:`densifier.baselines.pncnn.prob_loss`) with weight ``w_conf``, ``"confidence"``."""
    import torch

    valid = batch["dense_depth"] > 0
    intensity_fn = {"l1": masked_l1, "rmse": masked_rmse}[intensity_loss]
    li = intensity_fn(out["intensity"].float(), batch["dense_intensity"], valid)
    ld = masked_l1(out["depth"].float() / depth_scale, batch["dense_depth"] / depth_scale, valid)
    total = li + w_depth * ld
    res = {"intensity": li, "depth": ld}
    if w_empty > 0:
        le = masked_l1(out["intensity"].float(), torch.zeros_like(batch["dense_intensity"]), ~valid)
        total = total + w_empty * le
        res["empty"] = le
    if "compensated" in out and w_comp > 0:
        rv = valid & (batch["reflectance"] > 0)
        lc = masked_l1(out["compensated"].float(), batch["reflectance"], rv)
        total = total + w_comp * lc
        res["compensated"] = lc
    if "confidence" in out and w_conf > 0:
        from densifier.baselines.pncnn import prob_loss

        lp = prob_loss(out, batch["dense_intensity"], valid)
        total = total + w_conf * lp
        res["confidence"] = lp
    res["total"] = total
    return res


def step_seed(seed: int, step: int, rank: int) -> int:
    return int(np.random.SeedSequence([seed, step, rank]).generate_state(1)[0])


def plot_curve(path: Path, history: list[dict]) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from superlidar.io.atomic import atomic_path

    fig, ax = plt.subplots(figsize=(6, 3.5), dpi=100)
    tr = [(h["step"], h["train"]) for h in history if "train" in h]
    va = [(h["step"], h["val"]) for h in history if "val" in h]
    if tr:
        ax.plot(*zip(*tr), label="train (masked L1, total)", lw=1)
    if va:
        ax.plot(*zip(*va), "o-", label="val", ms=3)
    ax.set_xlabel("step")
    ax.set_ylabel("loss")
    ax.set_yscale("log")
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, format="png")
    plt.close(fig)


def save_checkpoint(path: Path, ckpt: dict) -> None:
    """A densifier checkpoint (:mod:`superlidar.checkpoint`): weights, optimizer state, step."""
    from superlidar.checkpoint import save_checkpoint as save

    save(path, "densifier", ckpt)


RESUMED_SETTINGS = ("seed", "batch", "lr", "sweeps", "w_depth", "w_comp", "w_empty", "intensity_loss",
                    "augment_scale", "crop", "w_conf")
"""The training options ``--resume`` takes from the run's checkpoint, whatever the command line
says (with the mode and the augmentation): what the steps after it draw and how they learn."""


def resume_settings(cfg, args, ckpt: dict):
    """``cfg`` (a :class:`~densifier.config.TrainConfig`) and ``args.seed`` set to the settings
    of the run that saved ``ckpt`` (:data:`RESUMED_SETTINGS`, the mode, the augmentation), so that
    ``--resume`` continues that run exactly; ``steps`` may still change the length of its
    schedule. Returns the new config."""
    import dataclasses

    info = ckpt.get("train", {})
    if "seed" in info:
        args.seed = type(args.seed)(info["seed"])
    changes = {k: type(getattr(cfg, k))(info[k]) for k in RESUMED_SETTINGS if k != "seed" and k in info}
    if "w_conf" not in info:   # a run saved before pNCNN's own loss was added: trained without it
        changes["w_conf"] = 0.0
    changes["mode"] = ckpt.get("mode", cfg.mode)
    if "augment" in info:
        changes["augment"] = bool(info["augment"])
        changes["augment_off"] = list(info.get("augment_off", []))
    return dataclasses.replace(cfg, **changes)


WIDENING_KWARGS = ("prefill", "passthrough")
"""The constructor arguments ``--init`` may change: they widen a tensor or two, nothing else."""


def init_from(model, path, arch: str, kwargs: dict) -> None:
    """Load the weights of the densifier checkpoint ``path`` into ``model`` (``--init``), which
    was built as ``arch`` with ``kwargs``: the same as the checkpoint's but for
    :data:`WIDENING_KWARGS`.

    Equal shapes are copied. A tensor that the new model has larger (the first convolution's
    input channels with ``--prefill``, the head's gate outputs with ``--passthrough``) keeps the
    old values in its leading slice; the extra input channels of a convolution start at zero, so
    the new inputs begin silent and the network starts where the old one ended; extra outputs keep
    their fresh initialisation. Anything else that does not fit is an InputError."""
    import torch

    from densifier.infer import load_checkpoint

    ckpt = load_checkpoint(path)
    differ = sorted(k for k in set(kwargs) | set(ckpt["kwargs"])
                    if k not in WIDENING_KWARGS and kwargs.get(k) != ckpt["kwargs"].get(k))
    if ckpt["arch"] != arch or differ:
        raise InputError(f"--init: {path} is another network ({ckpt['arch']} against {arch}"
                         + (f"; {', '.join(differ)} differ" if differ else "") + ")")
    old, new = ckpt["state_dict"], model.state_dict()
    missing = sorted(set(new) - set(old))
    unused = sorted(set(old) - set(new))
    if unused or missing:
        raise InputError(f"--init: {path} does not fit this network (unused: {', '.join(unused[:3]) or '-'}; "
                         f"missing: {', '.join(missing[:3]) or '-'})")
    with torch.no_grad():
        for k, t in new.items():
            o = old[k]
            if o.shape == t.shape:
                t.copy_(o)
                continue
            if o.dim() != t.dim() or any(a > b for a, b in zip(o.shape, t.shape)):
                raise InputError(f"--init: {path}: {k} is {tuple(o.shape)}, this network's {tuple(t.shape)}")
            if t.dim() == 4 and t.shape[1] > o.shape[1]:   # new input channels: silent at first
                t[:, o.shape[1]:] = 0
            t[tuple(slice(0, n) for n in o.shape)] = o


def validate(model, data, n: int, device, precision_ctx, cfg) -> dict:
    import torch

    from densifier.data import collate

    if len(data) == 0:
        return {}
    idx = np.linspace(0, len(data) - 1, min(n, len(data))).round().astype(int)
    tot, li, psnr = [], [], []
    model.eval()
    with torch.no_grad():
        for i in idx:
            b = {k: v.to(device) for k, v in collate([data.get(int(i))]).items()}
            with precision_ctx():
                out = model(b["intensity"], b["depth"])
            ls = losses(out, b, w_depth=cfg.w_depth, w_comp=cfg.w_comp, w_empty=cfg.w_empty,
                        intensity_loss=cfg.intensity_loss, w_conf=cfg.w_conf)
            tot.append(float(ls["total"]))
            valid = b["dense_depth"] > 0
            li.append(float(masked_l1(out["intensity"].float(), b["dense_intensity"], valid)))
            mse = float(((out["intensity"].float() - b["dense_intensity"]) ** 2)[valid].mean()) \
                if valid.any() else float("nan")
            psnr.append(10 * math.log10(1.0 / max(mse, 1e-12)))
    model.train()
    return {"val": float(np.mean(tot)), "val_intensity_l1": float(np.mean(li)),
            "val_psnr_l2": float(np.mean(psnr))}


class StepBatches:
    """The batch of every step as a pure function of (seed, step, rank): its samples, their
    augmentation and, with ``crop``, the crops' columns. Indexed by step, so that DataLoader
    workers (``workers``) make the same batches as the training process would, in any order."""

    def __init__(self, data, batch: int, seed: int, rank: int, crop_w: int | None):
        self.data, self.size, self.seed, self.rank, self.crop_w = data, int(batch), seed, rank, crop_w

    def __len__(self) -> int:
        return UNLIMITED

    def __getitem__(self, step: int) -> dict:
        import time

        from densifier.data import collate, crop_columns

        rng = np.random.default_rng(step_seed(self.seed, step, self.rank))
        idx = rng.integers(len(self.data), size=self.size)
        items = [self.data.get(int(i), rng) for i in idx]
        if self.crop_w:
            items = [crop_columns(it, self.crop_w, rng.integers(it["dense_depth"].shape[-1])) for it in items]
        b = collate(items)
        b["_cpu"] = (_worker_id(), time.process_time())
        return b


def _worker_id() -> int:
    import torch.utils.data as tud

    info = tud.get_worker_info()
    return -1 if info is None else int(info.id)


def _quiet_worker(_):
    import torch

    torch.set_num_threads(1)


class DensifierTask(Task):
    """The densifier for :func:`superlidar.training.fit`: every step draws its samples and
    augmentation from (seed, step, rank); masked losses (:func:`losses`); validation loss and
    PSNR on ``val_samples`` val samples every ``ckpt_every`` steps, the lowest loss kept."""
    kind = "densifier"
    warmup, floor, clip = 50, 0.05, 1.0
    plot_every_s = 60.0                        # matplotlib is slow: a curve once a minute
    ddp_kwargs = {"broadcast_buffers": False}

    def __init__(self, cfg, args, data, val, arch, kwargs, model_version, steps, info):
        from superlidar.training import Phase

        self.cfg, self.args, self.data, self.val = cfg, args, data, val
        self.arch, self.kwargs, self.model_version, self.steps, self.info = arch, kwargs, model_version, steps, info
        self.seed, self.lr, self.every = args.seed, cfg.lr, cfg.ckpt_every
        budget = cfg.minutes * 60.0 if cfg.minutes else None
        self.phases = [Phase("train", steps=None if steps >= UNLIMITED else steps, seconds=budget,
                             stop_at=cfg.stop_at, by_time=True)]

    def build(self, rt, ckpt):
        import time

        from densifier.registry import build_model

        self.rt = rt
        crop_w = self.cfg.crop[1] if self.cfg.crop else None
        # crops: the network trains zero-padding the crop's side edges (they are not neighbours:
        # wrapping them would join columns W apart) and validates on whole panoramas wrapped as
        # they are at inference; the same weights (the padding has no parameters)
        kw = {**self.kwargs, "circular": False} if crop_w and self.kwargs.get("circular") else self.kwargs
        self.model = self._place(build_model(self.arch, **kw), rt)
        if crop_w and hasattr(self.model, "pano_width"):
            self.model.pano_width = int(self.data.pano.width)   # DCM bearings: the crop's columns
        self.eval_model = self._place(build_model(self.arch, **self.kwargs), rt) if kw is not self.kwargs else None
        if self.args.init and ckpt is None:
            init_from(self.model, self.args.init, self.arch, self.kwargs)
        self.batches = StepBatches(self.data, self.cfg.batch, self.seed, rt.rank, crop_w)
        self._loader, self._next = None, None
        self._cpu_workers, self._cpu_done = {}, 0.0
        self._cpu0 = time.process_time()
        prior = [h["cpu_s"] for h in (ckpt or {}).get("log", []) if "cpu_s" in h]
        self._cpu_base = float(prior[-1]) if prior else 0.0
        return self.model

    @staticmethod
    def _place(model, rt):
        import torch

        model = model.to(rt.device)
        return model.to(memory_format=torch.channels_last) if rt.device.type == "cpu" else model

    def cpu_seconds(self) -> float:
        """CPU-seconds of the run so far: this process and its loader workers (resumed runs
        add on to the run they continue; under torchrun, rank 0's alone)."""
        import time

        return self._cpu_base + time.process_time() - self._cpu0 + self._cpu_done + sum(self._cpu_workers.values())

    def payload(self, model, best, metrics):
        info = {**self.info, "wall_s": self.state.seconds}
        return {"model_version": self.model_version, "arch": self.arch, "kwargs": self.kwargs,
                "mode": self.cfg.mode,
                "state_dict": {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()},
                "train": info, "projection": self.data.manifest.get("projection", {}), "val": metrics}

    def save(self, path, payload):
        save_checkpoint(path, payload)
        step = int(payload.get("step", 0))
        if path.name == "last.pt" and self.cfg.keep_every and step and step % self.cfg.keep_every == 0:
            kept = path.parent / "steps" / f"step_{step:07d}.pt"
            kept.parent.mkdir(exist_ok=True)
            save_checkpoint(kept, {k: v for k, v in payload.items() if k != "optimizer"})

    def batch(self, rt, step, phase_step):
        import torch

        torch.manual_seed(step_seed(self.seed, step, rt.rank))
        if self.cfg.workers == 0:
            b = self.batches[step]
        else:
            if self._loader is None or self._next != step:
                self._loader = iter(torch.utils.data.DataLoader(
                    self.batches, batch_size=None, sampler=range(step, UNLIMITED), num_workers=self.cfg.workers,
                    prefetch_factor=4, worker_init_fn=_quiet_worker, multiprocessing_context="fork"))
                self._cpu_done += sum(self._cpu_workers.values())
                self._cpu_workers = {}
            b = next(self._loader)
            self._next = step + 1
        wid, cpu = b.pop("_cpu")
        if int(wid) >= 0:
            self._cpu_workers[int(wid)] = float(cpu)
        return {k: v.to(rt.device) for k, v in b.items()}

    def forward(self, net, batch):
        return net(batch["intensity"], batch["depth"])

    def loss(self, out, batch):
        c = self.cfg
        ls = losses(out, batch, w_depth=c.w_depth, w_comp=c.w_comp, w_empty=c.w_empty,
                    intensity_loss=c.intensity_loss, w_conf=c.w_conf)
        return ls["total"], {}

    def validate(self, rt):
        model = self.model
        if self.eval_model is not None:
            self.eval_model.load_state_dict(self.model.state_dict())
            model = self.eval_model
        return validate(model, self.val, self.cfg.val_samples, rt.device, rt.autocast, self.cfg)

    def val_record(self, step, phase, metrics):
        return {"step": step, **metrics, "wall_s": round(self.state.seconds, 3),
                "cpu_s": round(self.cpu_seconds(), 3)}


    def train_record(self, step, phase, parts, lr, smooth, elapsed):
        return {"step": step, "train": smooth, "lr": lr} if step % 10 == 0 or step == self.steps else None

    def check_line(self, step, phase, metrics, smooth, seconds):
        return (f"step {step}/{self.steps}: train loss {smooth:.4f}, val loss {metrics['val']:.4f}, "
                f"val PSNR(L2) {metrics.get('val_psnr_l2', float('nan')):.2f} dB, {seconds:.0f} s")

    def plot(self, path, log):
        plot_curve(path, log)


UNLIMITED = 10 ** 9
"""The step count of a run limited by its minutes only."""


def check_crop(cfg, data) -> None:
    """``crop`` is empty or [H, W] of a panorama: H its full height (a row's elevation is fixed,
    and the DCM's bearings with it), W a multiple of 16 (the U-Net's four halvings) up to its
    width. InputError otherwise."""
    if not cfg.crop:
        return
    if cfg.mode != "pano":
        raise InputError("crop: panoramas only (mode=pano)")
    if len(cfg.crop) != 2:
        raise InputError(f"crop: [H, W], got {list(cfg.crop)}")
    h, w = (int(v) for v in cfg.crop)
    H, W = data.pano.height, data.pano.width
    if h != H or not 16 <= w <= W or w % 16:
        raise InputError(f"crop [{h}, {w}]: H must be the panorama's height {H} and W a multiple "
                         f"of 16 from 16 to its width {W}")


def train(args) -> int:
    """Train from the options of ``superlidar train densifier`` (``superlidar/cli/train.py``):
    ``args.config`` the :class:`~densifier.config.TrainConfig`, the rest where the data, the run
    folder and the machine are."""
    import dataclasses
    import time

    from densifier.augment import AugmentConfig
    from densifier.config import AUGMENT_PARTS
    from densifier.data import manifest_sha256, training_sets
    from densifier.model import MODEL_VERSION, V1_KWARGS, eta_constants
    from densifier.registry import ARCHS, default_kwargs
    from superlidar import training

    cfg = args.config
    if cfg.stop_at is not None and cfg.stop_at < 1:
        raise InputError(f"stop_at must be >= 1, got {cfg.stop_at}")
    if cfg.arch not in ARCHS:
        raise InputError(f"unknown arch {cfg.arch!r}; choose one of {', '.join(ARCHS)}")
    ours_only = [k for k, v in (("afm", not cfg.afm), ("dcm", not cfg.dcm), ("passthrough", cfg.passthrough),
                                ("prefill", bool(cfg.prefill))) if v]
    if cfg.arch != "ours" and ours_only:
        raise InputError(f"{', '.join(ours_only)}: options of arch=ours, not of {cfg.arch}")
    rt = training.start(args.device, args.threads, args.precision, require_native=True)
    out_dir = Path(args.out)
    resume_ckpt = None
    if args.resume:
        resume_ckpt = training.read_last(out_dir, "densifier")
        cfg = resume_settings(cfg, args, resume_ckpt)
    off = {s.strip() for s in cfg.augment_off if s.strip()}
    bad = off - set(AUGMENT_PARTS)
    if bad:
        raise InputError(f"augment_off: unknown part(s) {', '.join(sorted(bad))}")
    if cfg.augment_scale <= 0:
        raise InputError(f"augment_scale must be > 0 (got {cfg.augment_scale:g})")
    aug = None if not cfg.augment else \
        AugmentConfig(n_sweeps=cfg.sweeps, **{k: False for k in off}).scaled(cfg.augment_scale)
    data_dirs = list(args.data or cfg.data)
    val_dirs = list(getattr(args, "val_data", None) or cfg.val_data)
    data, val = training_sets(data_dirs, val_dirs, cfg.mode, cfg.sweeps, aug)
    if len(data) == 0:
        raise InputError(f"{', '.join(map(str, data_dirs))}: no static {cfg.mode} samples to train on")
    if len(val) == 0:
        if val_dirs:
            raise InputError(f"{', '.join(map(str, val_dirs))}: no static {cfg.mode} samples to validate on")
        val = training_sets(data_dirs, [], cfg.mode, cfg.sweeps, None)[0]
    check_crop(cfg, data)
    cfg = dataclasses.replace(cfg, data=[str(d) for d in data_dirs], val_data=[str(d) for d in val_dirs])
    if cfg.keep_every and cfg.keep_every % cfg.ckpt_every:
        raise InputError(f"keep_every ({cfg.keep_every}) must be a multiple of ckpt_every ({cfg.ckpt_every})")

    if resume_ckpt is not None:
        kwargs, arch = resume_ckpt["kwargs"], resume_ckpt["arch"]
    else:
        arch = cfg.arch
        kwargs = default_kwargs(arch, cfg.mode, cfg.width, afm=cfg.afm, dcm=cfg.dcm,
                                passthrough=cfg.passthrough, prefill=cfg.prefill)
        if arch == "ours":
            kwargs["eta_params"] = eta_constants()
            if cfg.width is None:
                kwargs["width"] = 16
            pano, rig = data.pano, data.rig
            src = pano if cfg.mode == "pano" else rig
            kwargs.update(fov_up_deg=float(src.fov_up_deg), fov_down_deg=float(src.fov_down_deg))
            if cfg.mode == "views":
                kwargs["hfov_deg"] = float(rig.hfov_deg)
    model_version = MODEL_VERSION
    if resume_ckpt is not None and arch == "ours" and int(resume_ckpt.get("model_version", 1)) == 1:
        kwargs, model_version = {**V1_KWARGS, **kwargs}, 1
    steps = cfg.steps if cfg.steps is not None else (UNLIMITED if cfg.minutes else 3000)
    if resume_ckpt is not None and cfg.steps is None:
        steps = int(resume_ckpt.get("train", {}).get("steps", steps))
    init_path = resume_ckpt.get("train", {}).get("init") if resume_ckpt else args.init
    info = {"seed": args.seed, "steps": steps, "batch": cfg.batch, "world_size": rt.world,
            "precision": "bf16" if rt.bf16 else "fp32", "device": str(rt.device),
            "machine": f"{platform.machine()} {platform.processor() or ''} {os.cpu_count()} cpus".strip(),
            "data": [str(Path(d).resolve()) for d in data_dirs],
            "val_data": [str(Path(d).resolve()) for d in val_dirs],
            "data_sha256": {str(Path(d).resolve()): manifest_sha256(d) for d in data_dirs + val_dirs},
            "train_samples": len(data), "val_samples": len(val), "crop": list(cfg.crop),
            "workers": cfg.workers, "augment": aug is not None,
            "augment_off": sorted(off), "augment_scale": cfg.augment_scale, "sweeps": cfg.sweeps,
            "lr": cfg.lr, "w_depth": cfg.w_depth, "w_comp": cfg.w_comp, "w_empty": cfg.w_empty,
            "intensity_loss": cfg.intensity_loss, "w_conf": cfg.w_conf, "minutes": cfg.minutes, "init": init_path}
    if resume_ckpt is not None and "log" not in resume_ckpt:   # a run saved before the shared loop
        resume_ckpt = {**resume_ckpt, "log": resume_ckpt.get("history", []), "best": resume_ckpt.get("best_val"),
                       "stage_elapsed": float(resume_ckpt.get("train", {}).get("wall_s", 0.0))}
    if rt.main:  # the run's record of what it trains with (--resume: the resumed run's settings)
        from superlidar.config import record

        record(cfg, out_dir)
    task = DensifierTask(cfg, args, data, val, arch, kwargs, model_version, steps, info)
    t0 = time.perf_counter()
    st = training.fit(task, rt, out_dir, resume_ckpt, progress=not args.no_progress,
                      desc=f"train {arch}/{cfg.mode}")
    if rt.main:
        from superlidar.io.atomic import write_json

        best = st.best if st.best is not None else float("inf")
        write_json(out_dir / "log.json", {"arch": arch, "kwargs": kwargs, "mode": cfg.mode,
                                          "steps_done": st.step, "best_val": best, "history": st.log})
        last = next((h for h in reversed(st.log) if "val" in h), {})
        print(f"trained {arch}/{cfg.mode} to step {st.step} ({time.perf_counter() - t0:.0f} s); "
              f"val loss {last.get('val', float('nan')):.4f}, "
              f"val PSNR(L2) {last.get('val_psnr_l2', float('nan')):.2f} dB; "
              f"checkpoints {out_dir / 'last.pt'} and {out_dir / 'best.pt'}")
    training.stop(rt)
    return 0
