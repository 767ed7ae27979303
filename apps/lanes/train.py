"""Train the LaneATT-style lane detector: pretrain on raw views, fine-tune on densified views.

Stage 1 ("pretrain") learns on the dataset's accumulated dense views (``--pretrain-source``,
default ``dense``), the analogue of the paper's TuSimple pretraining; stage 2 ("finetune") on what
the deployed system sees: the 5-sweep fused views densified by the shipped densifier
(``--finetune-source densified``), the paper's "fine-tuned on our dataset". Adam, cosine learning
rate over each stage's share of ``--steps`` (or, without it, of ``--minutes``) after an optional
linear warm-up (``--warmup``), LaneATT augmentation (affine + flip); with ``--ema`` the weights
validated and kept are an exponential moving average of the trained ones. The anchors
kept (``--topk-anchors``) are the ones most often matched by the training lanes. Every
``--val-every`` steps the model is scored on the val split with the TuSimple metric; at the end the
confidence threshold is tuned on val. Writes ``RUN/last.pt`` (resumable with ``--resume``),
``RUN/best.pt`` (best val score), ``RUN/log.jsonl`` and ``RUN/curve.png``. Multi-process with
``torchrun --nproc_per_node N -m superlidar.cli train lanes ...`` (DDP, gloo on the CPU).
"""

from __future__ import annotations

import json
import math
import os
import time
from pathlib import Path

import numpy as np

from superlidar.errors import InputError
from superlidar.precision import bf16_or_auto, use_bf16

SOURCES = ("dense", "reflectance", "sparse", "densified", "densified-l2")


# -- one optimisation step (shared with the tests) -------------------------------------------
def train_step(model, optimizer, inputs, targets, bf16: bool | None = None, core=None) -> dict:
    """Forward, LaneATT loss, backward, Adam step; returns the loss parts."""
    import torch

    from apps.lanes.model import laneatt_loss

    core = core or model
    model.train()
    with torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16_or_auto(bf16)):
        out = model(inputs)
    loss, parts = laneatt_loss(core, out, targets)
    optimizer.zero_grad(set_to_none=True)
    loss.backward()
    torch.nn.utils.clip_grad_norm_(model.parameters(), 10.0)
    optimizer.step()
    parts["loss"] = float(loss.detach())
    return parts


class WeightAverage:
    """Exponential moving average (Polyak averaging) of a model: after each step every
    floating-point parameter and buffer ``a <- decay * a + (1 - decay) * w``; integer buffers
    (counters, anchor indices) are copied. ``model`` is a copy to validate and save."""

    def __init__(self, model, decay: float):
        import copy

        if not 0.0 < decay < 1.0:
            raise ValueError(f"decay must be in (0, 1), got {decay}")
        self.decay = decay
        self.model = copy.deepcopy(model).eval()
        for p in self.model.parameters():
            p.requires_grad_(False)

    def update(self, model) -> None:
        import torch

        with torch.no_grad():
            pairs = zip(self.model.state_dict().values(), model.state_dict().values(), strict=True)
            for avg, w in pairs:
                if avg.is_floating_point():
                    avg.lerp_(w.detach(), 1.0 - self.decay)
                else:
                    avg.copy_(w)


def learning_rate(base: float, frac: float, stage_step: int, warmup: int) -> float:
    """Cosine from ``base`` to 0 over the stage (``frac`` of it done), times a linear warm-up
    over its first ``warmup`` steps (``stage_step`` steps done before this one)."""
    lr = base * 0.5 * (1 + math.cos(math.pi * frac))
    return lr * min(1.0, (stage_step + 1) / warmup) if warmup > 0 else lr


def predict(model, inputs: np.ndarray, batch: int = 8, bf16: bool | None = None, conf_threshold=None):
    """Decoded lanes (list per image, see :meth:`LaneATT.decode`) of (N, C, H, W) inputs."""
    import torch

    model.eval()
    out_all = []
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16_or_auto(bf16)):
        for i in range(0, len(inputs), batch):
            x = torch.from_numpy(np.asarray(inputs[i:i + batch], dtype=np.float32))
            out_all += model.decode(model(x), conf_threshold=conf_threshold)
    return out_all


def raw_outputs(model, inputs: np.ndarray, batch: int = 8, bf16: bool | None = None) -> list[dict]:
    import torch

    model.eval()
    res = []
    with torch.no_grad(), torch.autocast("cpu", dtype=torch.bfloat16, enabled=bf16_or_auto(bf16)):
        for i in range(0, len(inputs), batch):
            x = torch.from_numpy(np.asarray(inputs[i:i + batch], dtype=np.float32))
            res.append({k: v.float() for k, v in model(x).items()})
    return res


def score_lanes(detections: list[list[dict]], records: list[dict], img_w: int):
    """TuSimple scores of decoded lanes against their label records."""
    from apps.lanes.tusimple import detection_to_tusimple, evaluate

    preds = [{"raw_file": r["raw_file"], "h_samples": r["h_samples"],
              "lanes": [l for l in (detection_to_tusimple(d, r["h_samples"], img_w) for d in det)
                        if any(v >= 0 for v in l)]}
             for det, r in zip(detections, records)]
    return evaluate(preds, records, img_w)


def _combined(s) -> float:
    """One number to pick the best checkpoint and the confidence threshold: the TuSimple F1
    (the mean of accuracy, 1 - FDR and 1 - FNR would prefer a model that detects nothing, whose
    FDR is 0, to a weak one that finds a few lanes)."""
    return float(s.f1)


def tune_confidence(model, inputs, records, thresholds=(0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8),
                    bf16: bool | None = None):
    """The decoding confidence with the best combined val score, and that score."""
    outs = raw_outputs(model, inputs, bf16=bf16)
    best = None
    for c in thresholds:
        dets = [d for o in outs for d in model.decode(o, conf_threshold=c)]
        s = score_lanes(dets, records, model.cfg.img_w)
        if best is None or _combined(s) > _combined(best[1]):
            best = (c, s)
    return best


# -- the run ---------------------------------------------------------------------------------
def _plot(log: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from superlidar.io.atomic import atomic_path

    tr = [r for r in log if "loss" in r]
    va = [r for r in log if "val_accuracy" in r]
    fig, ax = plt.subplots(1, 2, figsize=(10, 3.5))
    if tr:
        ax[0].plot([r["step"] for r in tr], [r["loss"] for r in tr], lw=0.8)
    ax[0].set(xlabel="step", ylabel="loss", yscale="log", title="training loss")
    for key in ("val_accuracy", "val_fdr", "val_fnr"):
        ax[1].plot([r["step"] for r in va], [r[key] for r in va], marker="o", label=key[4:])
    ax[1].set(xlabel="step", title="val (TuSimple metric)", ylim=(0, 1))
    ax[1].legend()
    fig.tight_layout()
    with atomic_path(path, suffix=".png") as tmp:
        fig.savefig(tmp, dpi=100)
    plt.close(fig)


def _ddp():
    import torch.distributed as dist

    world = int(os.environ.get("WORLD_SIZE", "1"))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("gloo")
    rank = dist.get_rank() if world > 1 else 0
    return world, rank


def train(args) -> int:
    """Train from the options of ``superlidar train lanes`` (``superlidar/cli/train.py``):
    ``args.config`` the :class:`~apps.lanes.config.LaneTrainConfig`, the rest where the data, the
    run folder and the machine are."""
    import torch

    from apps.lanes import data as D
    from apps.lanes.model import (LaneATT, LaneATTConfig, anchor_frequency, load_checkpoint,
                                  save_checkpoint, topk_anchor_ids)

    tc = args.config
    if tc.minutes <= 0:
        raise InputError("minutes must be > 0")
    if not 0 <= tc.pretrain_share < 1:
        raise InputError("pretrain_share must be in [0, 1)")
    if tc.warmup < 0:
        raise InputError("warmup must be >= 0")
    if tc.ema and not 0 < tc.ema < 1:
        raise InputError(f"ema must be in (0, 1), got {tc.ema}")
    world, rank = _ddp()
    torch.set_num_threads(max(1, args.threads))
    torch.manual_seed(args.seed + rank)
    out = Path(args.out)
    bf16 = use_bf16(args.precision)
    progress = not args.no_progress and rank == 0
    man = D.read_manifest(args.data)

    # (name, source, seconds, steps or None); --steps is shared like --minutes
    share = tc.pretrain_share
    pre_steps = None if tc.steps is None else int(round(tc.steps * share))
    stages = []
    if share > 0 and (pre_steps is None or pre_steps > 0):
        stages.append(("pretrain", tc.pretrain_source, tc.minutes * 60 * share, pre_steps))
    stages.append(("finetune", tc.finetune_source, tc.minutes * 60 * (1 - share),
                   None if tc.steps is None else tc.steps - (pre_steps or 0)))
    need_densifier = any(st[1].startswith("densified") for st in stages)
    densifier = D.load_densifier(args.densifier) if need_densifier else None

    # the labels first (cheap): image size, anchors
    train_recs = D.lane_records(args.data, "train")
    if tc.train_limit:
        train_recs = train_recs[:tc.train_limit]
    if not train_recs:
        raise InputError("no training lane labels")

    state = None
    last = out / "last.pt"
    if args.resume:
        if not last.exists():
            raise InputError(f"--resume: no checkpoint at {last}")
        model, state = load_checkpoint(last)
        if state.get("stage_names") != [s[0] for s in stages]:
            raise InputError("--resume: the checkpoint was trained with other stages")
    else:
        probe = D.load_split(args.data, "train", stages[0][1], densifier, limit=1, progress=False)[0]
        H, W = probe.shape[2:]
    init = args.init if state is None else state.get("init")   # a resumed run keeps its start
    if state is None and args.init:
        model, _ = load_checkpoint(args.init)
        if (model.cfg.img_h, model.cfg.img_w) != (H, W):
            raise InputError(f"--init: {args.init} takes {model.cfg.img_h}x{model.cfg.img_w} images, "
                             f"the dataset has {H}x{W}")
    elif state is None:
        cfg = LaneATTConfig(img_h=H, img_w=W, backbone=tc.backbone, topk_anchors=tc.topk_anchors)
        model = LaneATT(cfg)
        lanes_xs = [D.lanes_to_targets([D.tusimple_to_points(l, r["h_samples"]) for l in r["lanes"]],
                                       H, W)[:, :-2] for r in train_recs]
        freq = anchor_frequency(model.all_anchors, lanes_xs, cfg.t_pos * cfg.px_scale)
        model.set_anchors(topk_anchor_ids(freq, model.n_anchors))
    core = model
    if world > 1:
        model = torch.nn.parallel.DistributedDataParallel(core)
    if rank == 0:  # the run's record of what it trains with
        from superlidar.config import record

        record(tc, out)
    opt = torch.optim.Adam(model.parameters(), lr=tc.lr)
    ema = WeightAverage(core, tc.ema) if tc.ema and rank == 0 else None
    if ema is not None and state is not None and "ema_state_dict" in state:
        ema.model.load_state_dict(state["ema_state_dict"])
    scored = ema.model if ema is not None else core     # what is validated and kept as best.pt
    log, stage_i, stage_elapsed, stage_step, step, best_score = [], 0, 0.0, 0, 0, -1.0
    if state is not None:
        opt.load_state_dict(state["optimizer"])
        log, stage_i = state.get("log", []), state["stage"]
        stage_elapsed, step, best_score = state["stage_elapsed"], state["step"], state.get("best_score", -1.0)
        stage_step = state.get("stage_step", 0)
        ended = state.get("ended_stage")          # (elapsed s, steps) of the stage that ended last
        if stage_i >= len(stages) and ended is not None:
            # a finished run resumed with a larger --steps or --minutes goes on with its last stage
            _, _, budget, max_steps = stages[-1]
            if ended[0] < budget and (max_steps is None or ended[1] < max_steps):
                stage_i, (stage_elapsed, stage_step) = len(stages) - 1, ended

    val_cache: dict = {}

    def val_data(source):
        if source not in val_cache:
            inputs, _, recs = D.load_split(args.data, "val", source, densifier, cache_dir=out,
                                           limit=tc.val_limit or None, progress=progress)
            val_cache.clear()
            val_cache[source] = (inputs, recs)
        return val_cache[source]

    def save(name, model=None, **extra):
        if ema is not None and model is None:
            extra["ema_state_dict"] = ema.model.state_dict()
        save_checkpoint(out / name, core if model is None else model, optimizer=opt.state_dict(), stage=stage_i,
                        stage_elapsed=stage_elapsed, stage_step=stage_step, step=step, log=log, best_score=best_score,
                        stage_names=[s[0] for s in stages], sources=[s[1] for s in stages],
                        projection=man.get("projection"), data=str(args.data), init=init, **extra)

    if rank == 0:
        out.mkdir(parents=True, exist_ok=True)
    from tqdm import tqdm

    total = sum(st[2] for st in stages)
    done_before = sum(st[2] for st in stages[:stage_i]) + stage_elapsed
    bar = tqdm(total=int(total), initial=int(done_before), unit="s", disable=None if progress else True,
               desc="train lanes")
    while stage_i < len(stages):
        name, source, budget, max_steps = stages[stage_i]
        inputs, lanes, _ = D.load_split(args.data, "train", source, densifier, cache_dir=out,
                                        limit=tc.train_limit, progress=progress)
        ds = D.LaneDataset(inputs, lanes, augment_data=tc.augment, seed=args.seed)
        sampler = (torch.utils.data.distributed.DistributedSampler(ds, world, rank, seed=args.seed)
                   if world > 1 else None)
        epoch = stage_step // max(1, len(ds) // tc.batch)
        t_stage0 = time.perf_counter() - stage_elapsed
        while True:
            ds.set_epoch(epoch)
            if sampler is not None:
                sampler.set_epoch(epoch)
            g = torch.Generator().manual_seed(args.seed * 1000 + epoch)
            loader = torch.utils.data.DataLoader(ds, batch_size=tc.batch, sampler=sampler,
                                                 shuffle=sampler is None, generator=g, drop_last=len(ds) >= tc.batch)
            finished = False
            for x, y, _ in loader:
                # cosine over the stage: by steps when --steps is given (reproducible), else by time
                frac = (stage_step / max_steps if max_steps else
                        min(1.0, (time.perf_counter() - t_stage0) / budget))
                for grp in opt.param_groups:
                    grp["lr"] = learning_rate(tc.lr, frac, stage_step, tc.warmup)
                parts = train_step(model, opt, x, y, bf16=bf16, core=core)
                if ema is not None:
                    ema.update(core)
                step += 1
                stage_step += 1
                stage_elapsed = time.perf_counter() - t_stage0
                over = stage_elapsed >= budget or (max_steps is not None and stage_step >= max_steps)
                if world > 1:  # every rank stops at the same step
                    flag = torch.tensor([float(over)])
                    torch.distributed.all_reduce(flag, op=torch.distributed.ReduceOp.MAX)
                    over = bool(flag.item())
                if rank == 0:
                    log.append({"step": step, "stage": name, **parts, "lr": opt.param_groups[0]["lr"],
                                "stage_seconds": round(stage_elapsed, 1)})
                    bar.n = int(min(total, sum(st[2] for st in stages[:stage_i]) + stage_elapsed))
                    bar.set_postfix(stage=name, loss=f"{parts['loss']:.3f}", pos=f"{parts['positives']:.0f}")
                    if (step % tc.val_every == 0 or over) and stage_i == len(stages) - 1:
                        vin, vrec = val_data(stages[-1][1])
                        s = score_lanes(predict(scored, vin, bf16=bf16), vrec, core.cfg.img_w)
                        log.append({"step": step, "stage": name, "val_accuracy": s.accuracy,
                                    "val_fdr": s.fdr, "val_fnr": s.fnr, "val_f1": s.f1})
                        if bar.disable and progress:  # no terminal (a log file): one line per check
                            print(f"step {step} ({name}, {stage_elapsed / 60:.1f} min): loss "
                                  f"{parts['loss']:.3f}, val accuracy {s.accuracy:.4f} FDR {s.fdr:.4f} "
                                  f"FNR {s.fnr:.4f} F1 {s.f1:.4f}", flush=True)
                        if _combined(s) > best_score:
                            best_score = _combined(s)
                            save("best.pt", model=scored, val=s.as_dict(), ema=tc.ema)
                    if step % tc.val_every == 0 or over:
                        save("last.pt")
                        _plot(log, out / "curve.png")
                        with open(out / "log.jsonl", "w") as f:
                            f.writelines(json.dumps(r) + "\n" for r in log)
                if over:
                    finished = True
                    break
            epoch += 1
            if finished:
                break
        stage_i += 1
        ended = (stage_elapsed, stage_step)
        stage_elapsed, stage_step = 0.0, 0
        if rank == 0:
            save("last.pt", ended_stage=ended)
    bar.close()
    if rank == 0:
        best_path = out / "best.pt"
        if not best_path.exists():
            save("best.pt", model=scored, ema=tc.ema)
        best, ck = load_checkpoint(best_path)
        vin, vrec = val_data(stages[-1][1])
        conf, s = tune_confidence(best, vin, vrec, bf16=bf16)
        best.cfg.conf_threshold = conf
        save_checkpoint(best_path, best, **{k: v for k, v in ck.items()
                                            if k not in ("arch", "config", "state_dict", "val_tuned")},
                        val_tuned=s.as_dict())
        print(f"lanes: {step} steps; best val accuracy {s.accuracy:.4f} FDR {s.fdr:.4f} "
              f"FNR {s.fnr:.4f} (confidence {conf}); {best_path}")
    if world > 1:
        torch.distributed.destroy_process_group()
    return 0


def training_seconds(log: list[dict]) -> float:
    """Wall time of the optimisation steps in a run's log: the last ``stage_seconds`` of each stage."""
    last: dict = {}
    for r in log:
        if "stage_seconds" in r:
            last[r["stage"]] = r["stage_seconds"]
    return float(sum(last.values()))


def ship_weights(src, dst, notes: str = "", half: bool = True) -> None:
    """Copy a lane checkpoint without optimizer state and log to ``dst`` and write its model card
    (``dst`` with ``.md``) from what the checkpoint records. ``half``: floating-point tensors
    stored as float16 (half the size in the repository; they load into the float32 model)."""
    from superlidar.checkpoint import load_checkpoint, save_checkpoint
    from superlidar.io.atomic import write_text

    ck = load_checkpoint(src, "lanes")
    log = ck.get("log", [])
    keep = {k: ck[k] for k in ("arch", "config", "state_dict", "projection", "sources", "stage_names",
                               "step", "val", "val_tuned", "data", "init", "ema") if k in ck}
    if half:
        keep["state_dict"] = {k: (v.half() if v.is_floating_point() else v)
                              for k, v in keep["state_dict"].items()}
    save_checkpoint(dst, "lanes", keep)
    cfg = ck["config"]
    v = ck.get("val_tuned") or ck.get("val") or {}
    lines = [f"# Lane model `{Path(dst).name}`", "",
             f"LaneATT (apps/lanes/model.py), backbone {cfg['backbone']} (random init, no ImageNet), "
             f"input {cfg['img_h']}x{cfg['img_w']} (intensity, depth / 40 m), "
             f"{cfg['topk_anchors']} anchors, confidence threshold {cfg['conf_threshold']}.", "",
             f"- trained: {ck.get('step', '?')} steps, stages {ck.get('stage_names')} on sources "
             f"{ck.get('sources')}, dataset `{ck.get('data')}`"
             + (f", started from `{ck['init']}` (`--init`)" if ck.get("init") else ""),
             *([f"- weights: the exponential moving average of the trained ones (`--ema {ck['ema']}`)"]
               if ck.get("ema") else []),
             f"- training time: {training_seconds(log) / 60:.1f} min of optimisation steps "
             f"(val scoring included, data loading not)",
             f"- val (TuSimple metric, 480 px): accuracy {v.get('accuracy', float('nan')):.4f}, "
             f"FDR {v.get('fdr', float('nan')):.4f}, FNR {v.get('fnr', float('nan')):.4f}",
             "- use: `superlidar lanes BAG --out DIR` (default weights), `superlidar bench lanes`",
             f"- int8 (CPUs without native bf16): `superlidar quantize lanes --data DATA --weights "
             f"{dst}` writes the calibration the lane commands need for it (until then they run fp32)"]
    if notes:
        lines += ["", notes]
    write_text(Path(dst).with_suffix(".md"), "\n".join(lines) + "\n")
