"""Train a densifier (ours or a learned baseline) on a superlidar dataset.

Losses (masked to pixels where the dense ground truth has a return): L1 of L2 against the dense
intensity, L1 of D2 / 40 m against the dense depth, and L1 of L3 against the true surface
reflectance (where it is known). Inputs are motion-augmented sweeps (paper Eq. 5) projected on the
fly, unless --no-augment. Seeded: every step draws its samples and augmentation from (seed, step,
rank), so --resume continues exactly (same weights as an uninterrupted run) when the run is
step-limited; with --minutes the learning-rate schedule follows the wall-clock budget.
Runs as one process or under `torchrun --nproc_per_node N -m superlidar.cli train densifier ...` (DistributedDataParallel; gloo on CPU,
nccl on GPU). Writes RUN/last.pt, RUN/best.pt (lowest validation loss), RUN/curve.png, RUN/log.json.
"""

from __future__ import annotations

import math
import os
import platform
import time
from pathlib import Path

import numpy as np

from superlidar.errors import InputError
from superlidar.precision import bf16_supported, use_bf16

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
           w_comp: float = 1.0, w_empty: float = 0.0, intensity_loss: str = "l1") -> dict:
    """Masked losses of one batch: ``{"total", "intensity", "depth", "compensated"}`` and,
    with ``w_empty > 0``, ``"empty"``: L2 against 0 where the dense ground truth has no return
    (sky, beyond range), so the dense image stays dark there as the ground truth is, instead of
    painting texture into the sky (the paper's loss covers every pixel). Depth and L3 are L1;
    L2 is L1 or, with ``intensity_loss="rmse"``, the root mean square error, whose minimum is
    the conditional mean and so the highest PSNR (L1's is the median)."""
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
    res["total"] = total
    return res


def lr_at(step: int, steps: int, base: float, frac_time: float | None = None, warmup: int = 50) -> float:
    """Linear warm-up then cosine to 5 % of ``base``; progress is the larger of step/steps and
    the share of the time budget used."""
    p = step / max(1, steps)
    if frac_time is not None:
        p = max(p, frac_time)
    p = min(max(p, 0.0), 1.0)
    return base * min(1.0, (step + 1) / warmup) * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * p)))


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
                    "augment_scale")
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
                        intensity_loss=cfg.intensity_loss)
            tot.append(float(ls["total"]))
            valid = b["dense_depth"] > 0
            li.append(float(masked_l1(out["intensity"].float(), b["dense_intensity"], valid)))
            mse = float(((out["intensity"].float() - b["dense_intensity"]) ** 2)[valid].mean()) \
                if valid.any() else float("nan")
            psnr.append(10 * math.log10(1.0 / max(mse, 1e-12)))
    model.train()
    return {"val": float(np.mean(tot)), "val_intensity_l1": float(np.mean(li)),
            "val_psnr_l2": float(np.mean(psnr))}


def train(args) -> int:
    """Train from the options of ``superlidar train densifier`` (``superlidar/cli/train.py``):
    ``args.config`` the :class:`~densifier.config.TrainConfig`, the rest where the data, the run
    folder and the machine are."""
    import contextlib

    import torch
    import torch.distributed as dist
    from tqdm import tqdm

    from densifier.augment import AugmentConfig
    from densifier.config import AUGMENT_PARTS
    from densifier.data import DensifierData, collate
    from densifier.model import eta_constants
    from densifier.registry import ARCHS, build_model, default_kwargs

    cfg = args.config
    if cfg.stop_at is not None and cfg.stop_at < 1:
        raise InputError(f"stop_at must be >= 1, got {cfg.stop_at}")
    if cfg.arch not in ARCHS:
        raise InputError(f"unknown arch {cfg.arch!r}; choose one of {', '.join(ARCHS)}")
    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    if args.device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    else:
        device = args.device
    if device == "cuda":
        torch.cuda.set_device(local_rank)
        dev = torch.device("cuda", local_rank)
    else:
        dev = torch.device("cpu")
        torch.set_num_threads(args.threads or max(1, (os.cpu_count() or 2) // world))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if device == "cuda" else "gloo")
    main = rank == 0
    bf16 = use_bf16(args.precision, device)
    if args.precision == "bf16" and not bf16_supported(device):
        raise InputError("--precision bf16: this device has no bf16 support")

    def precision_ctx():
        return torch.autocast(device_type=dev.type, dtype=torch.bfloat16) if bf16 \
            else contextlib.nullcontext()

    out_dir = Path(args.out)
    last_path, best_path = out_dir / "last.pt", out_dir / "best.pt"
    resume_ckpt = None
    if args.resume:
        if not last_path.is_file():
            raise InputError(f"--resume: {last_path} does not exist")
        from densifier.infer import load_checkpoint

        resume_ckpt = load_checkpoint(last_path)
        cfg = resume_settings(cfg, args, resume_ckpt)
    off = {s.strip() for s in cfg.augment_off if s.strip()}
    bad = off - set(AUGMENT_PARTS)
    if bad:
        raise InputError(f"augment_off: unknown part(s) {', '.join(sorted(bad))}")
    if cfg.augment_scale <= 0:
        raise InputError(f"augment_scale must be > 0 (got {cfg.augment_scale:g})")
    aug = None if not cfg.augment else \
        AugmentConfig(n_sweeps=cfg.sweeps, **{k: False for k in off}).scaled(cfg.augment_scale)
    train = DensifierData(args.data, "train", cfg.mode, cfg.sweeps, augment=aug)
    val = DensifierData(args.data, "val", cfg.mode, cfg.sweeps, augment=None)
    if len(train) == 0:
        raise InputError(f"{args.data}: no static {cfg.mode} samples in the train split")
    if len(val) == 0:
        val = DensifierData(args.data, "train", cfg.mode, cfg.sweeps, augment=None)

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
            pano, rig = train.pano, train.rig
            src = pano if cfg.mode == "pano" else rig
            kwargs.update(fov_up_deg=float(src.fov_up_deg), fov_down_deg=float(src.fov_down_deg))
            if cfg.mode == "views":
                kwargs["hfov_deg"] = float(rig.hfov_deg)
    from densifier.model import MODEL_VERSION, V1_KWARGS
    model_version = MODEL_VERSION
    if resume_ckpt is not None and arch == "ours" and int(resume_ckpt.get("model_version", 1)) == 1:
        kwargs, model_version = {**V1_KWARGS, **kwargs}, 1
    torch.manual_seed(args.seed)
    model = build_model(arch, **kwargs).to(dev)
    if dev.type == "cpu":
        model = model.to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(model.parameters(), lr=cfg.lr)
    start, history, best_val, wall_before = 0, [], float("inf"), 0.0
    init_path = (resume_ckpt or {}).get("train", {}).get("init") if resume_ckpt else args.init
    if args.init and resume_ckpt is None:
        init_from(model, args.init, arch, kwargs)
    if resume_ckpt is not None:
        model.load_state_dict(resume_ckpt["state_dict"])
        opt.load_state_dict(resume_ckpt["optimizer"])
        start, history = int(resume_ckpt["step"]), list(resume_ckpt.get("history", []))
        best_val = float(resume_ckpt.get("best_val", float("inf")))
        wall_before = float(resume_ckpt.get("train", {}).get("wall_s", 0.0))
        if "torch_rng" in resume_ckpt:
            torch.set_rng_state(resume_ckpt["torch_rng"])
    net = torch.nn.parallel.DistributedDataParallel(model, broadcast_buffers=False) if world > 1 else model
    steps = cfg.steps if cfg.steps is not None else (10 ** 9 if cfg.minutes else 3000)
    if resume_ckpt is not None and cfg.steps is None:
        steps = int(resume_ckpt.get("train", {}).get("steps", steps))
    stop_at = steps if cfg.stop_at is None else min(steps, cfg.stop_at)
    budget = cfg.minutes * 60.0 if cfg.minutes else None
    if main:  # the run's record of what it trains with (--resume: the resumed run's settings)
        from superlidar.config import record

        record(cfg, out_dir)
    t_start = time.perf_counter()
    bar = tqdm(total=None if budget and cfg.steps is None else stop_at, initial=start,
               disable=True if (not main or args.no_progress) else None, desc=f"train {arch}/{cfg.mode}",
               dynamic_ncols=True)
    ema = None

    last_plot = [time.perf_counter()]

    def checkpoint(step: int, val_stats: dict, final: bool = False) -> None:
        nonlocal best_val
        info = {"seed": args.seed, "steps": steps, "batch": cfg.batch, "world_size": world,
                "precision": "bf16" if bf16 else "fp32", "device": str(dev),
                "wall_s": wall_before + time.perf_counter() - t_start,
                "machine": f"{platform.machine()} {platform.processor() or ''} "
                           f"{os.cpu_count()} cpus".strip(),
                "data": str(Path(args.data).resolve()), "augment": aug is not None,
                "augment_off": sorted(off), "augment_scale": cfg.augment_scale, "sweeps": cfg.sweeps,
                "lr": cfg.lr,
                "w_depth": cfg.w_depth, "w_comp": cfg.w_comp, "w_empty": cfg.w_empty,
                "intensity_loss": cfg.intensity_loss, "minutes": cfg.minutes, "init": init_path}
        ckpt = {"model_version": model_version, "arch": arch,
                "kwargs": kwargs, "mode": cfg.mode,
                "state_dict": {k: v.detach().cpu().contiguous() for k, v in model.state_dict().items()},
                "step": step, "optimizer": opt.state_dict(), "torch_rng": torch.get_rng_state(),
                "best_val": best_val, "history": history, "train": info,
                "projection": train.manifest.get("projection", {}), "val": val_stats}
        if val_stats and val_stats["val"] < best_val:
            best_val = val_stats["val"]
            ckpt["best_val"] = best_val
            save_checkpoint(best_path, ckpt)
        elif not best_path.exists():
            save_checkpoint(best_path, ckpt)
        save_checkpoint(last_path, ckpt)
        if final or time.perf_counter() - last_plot[0] > 60:  # matplotlib is slow: once a minute
            plot_curve(out_dir / "curve.png", history)
            last_plot[0] = time.perf_counter()

    def validate_and_save(step: int, final: bool) -> None:
        vs = validate(model, val, cfg.val_samples, dev, precision_ctx, cfg)
        history.append({"step": step, **vs})
        checkpoint(step, vs, final=final)
        if bar.disable and not args.no_progress:  # no terminal (a log file): one line per check
            print(f"step {step}/{steps}: train loss {ema:.4f}, val loss {vs['val']:.4f}, "
                  f"val PSNR(L2) {vs.get('val_psnr_l2', float('nan')):.2f} dB, "
                  f"{time.perf_counter() - t_start:.0f} s", flush=True)

    step = start
    last_ckpt = start
    while step < stop_at:
        frac = None
        stop = False
        if budget is not None:
            used = time.perf_counter() - t_start
            frac = (wall_before + used) / budget  # the budget counts earlier runs of a resume
            stop = frac >= 1.0
        if world > 1:
            t = torch.tensor([frac if frac is not None else -1.0, 1.0 if stop else 0.0], dtype=torch.float64)
            dist.broadcast(t, 0)
            frac = None if t[0] < 0 else float(t[0])
            stop = bool(t[1] > 0)
        if stop:
            break
        rng = np.random.default_rng(step_seed(args.seed, step, rank))
        torch.manual_seed(step_seed(args.seed, step, rank))
        idx = rng.integers(len(train), size=cfg.batch)
        batch = {k: v.to(dev) for k, v in collate([train.get(int(i), rng) for i in idx]).items()}
        lr = lr_at(step, steps, cfg.lr, frac)
        for g in opt.param_groups:
            g["lr"] = lr
        with precision_ctx():
            out = net(batch["intensity"], batch["depth"])
        ls = losses(out, batch, w_depth=cfg.w_depth, w_comp=cfg.w_comp, w_empty=cfg.w_empty,
                    intensity_loss=cfg.intensity_loss)
        opt.zero_grad(set_to_none=True)
        ls["total"].backward()
        torch.nn.utils.clip_grad_norm_(model.parameters(), 1.0)
        opt.step()
        step += 1
        v = ls["total"].item()
        if not math.isfinite(v):
            raise RuntimeError(f"loss is {v} at step {step}")
        ema = v if ema is None else 0.95 * ema + 0.05 * v
        if main:
            bar.update(1)
            bar.set_postfix(loss=f"{ema:.4f}", lr=f"{lr:.1e}")
        if step % 10 == 0 or step == steps:
            history.append({"step": step, "train": ema, "lr": lr})
        if step % cfg.ckpt_every == 0 or step == steps:
            if main:
                validate_and_save(step, final=step == steps)
            last_ckpt = step
            if world > 1:
                dist.barrier()
    if main and step != last_ckpt:
        validate_and_save(step, final=True)
    elif main and step == last_ckpt and step != steps:
        plot_curve(out_dir / "curve.png", history)
    bar.close()
    if main:
        from superlidar.io.atomic import write_json
        write_json(out_dir / "log.json", {"arch": arch, "kwargs": kwargs, "mode": cfg.mode,
                                          "steps_done": step, "best_val": best_val,
                                          "history": history})
        last = next((h for h in reversed(history) if "val" in h), {})
        print(f"trained {arch}/{cfg.mode} to step {step} "
              f"({time.perf_counter() - t_start:.0f} s); val loss {last.get('val', float('nan')):.4f}, "
              f"val PSNR(L2) {last.get('val_psnr_l2', float('nan')):.2f} dB; "
              f"checkpoints {last_path} and {best_path}")
    if world > 1:
        dist.barrier()
        dist.destroy_process_group()
    return 0
