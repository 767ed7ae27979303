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
The loop is the shared one (:func:`superlidar.training.fit`, the densifier's too); the stages are
its phases and :class:`LaneTask` is what the lane model brings to it.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from superlidar.errors import InputError
from superlidar.precision import bf16_or_auto
from superlidar.training import Task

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
    over its first ``warmup`` steps (``stage_step`` steps done before this one):
    :func:`superlidar.training.warmup_cosine`."""
    from superlidar.training import warmup_cosine

    return warmup_cosine(base, frac, stage_step, warmup)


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


class LaneTask(Task):
    """The lane model for :func:`superlidar.training.fit`: one phase per stage, each over its own
    source's epochs (shuffled per epoch from the seed; batch ``k`` of a stage is a function of
    ``k``, so a resumed stage goes on where it stopped); the LaneATT loss; the TuSimple F1 on val
    every ``val_every`` steps of the last stage, the highest kept; with ``ema`` the average is what
    is scored and kept."""
    kind = "lanes"
    clip = 10.0
    metric, higher_is_better = "val_f1", True

    def __init__(self, tc, args, stages, densifier, extra, build):
        from superlidar.training import Phase

        self.tc, self.args, self.stages, self.densifier, self.extra, self._build = \
            tc, args, stages, densifier, extra, build
        self.lr, self.warmup, self.every = tc.lr, tc.warmup, tc.val_every
        self.phases = [Phase(name, steps=max_steps, seconds=budget, validate=i == len(stages) - 1)
                       for i, (name, _, budget, max_steps) in enumerate(stages)]
        self.val_cache, self.ema, self.last_loss = {}, None, float("nan")

    def build(self, rt, ckpt):
        self.rt = rt
        self.core = self._build(ckpt)
        if self.tc.ema and rt.main:
            self.ema = WeightAverage(self.core, self.tc.ema)
        return self.core

    @property
    def scored(self):
        """What is validated and kept as best.pt: the average, or the trained weights."""
        return self.ema.model if self.ema is not None else self.core

    def state_dict(self):
        return {"ema_state_dict": self.ema.model.state_dict()} if self.ema is not None else {}

    def load_state_dict(self, ckpt):
        if self.ema is not None and "ema_state_dict" in ckpt:
            self.ema.model.load_state_dict(ckpt["ema_state_dict"])

    def payload(self, model, best, metrics):
        m = self.scored if best else self.core
        body = {"arch": "laneatt", "config": m.config_dict(), "state_dict": m.state_dict(), **self.extra}
        if best:
            body["ema"] = self.tc.ema
            if metrics:
                body["val"] = self.score.as_dict()
        else:
            body.update(self.state_dict())
        return body

    def val_data(self, source):
        from apps.lanes import data as D

        if source not in self.val_cache:
            inputs, _, recs = D.load_split(self.args.data, "val", source, self.densifier,
                                           cache_dir=self.args.out, limit=self.tc.val_limit or None,
                                           progress=self.show)
            self.val_cache.clear()
            self.val_cache[source] = (inputs, recs)
        return self.val_cache[source]

    def begin_phase(self, index, rt):
        import torch

        from apps.lanes import data as D

        inputs, lanes, _ = D.load_split(self.args.data, "train", self.stages[index][1], self.densifier,
                                        cache_dir=self.args.out, limit=self.tc.train_limit,
                                        progress=self.show)
        self.ds = D.LaneDataset(inputs, lanes, augment_data=self.tc.augment, seed=self.args.seed)
        self.sampler = (torch.utils.data.distributed.DistributedSampler(self.ds, rt.world, rt.rank,
                                                                        seed=self.args.seed)
                        if rt.world > 1 else None)
        self.epoch_order = (None, None)

    def batch(self, rt, step, phase_step):
        import torch

        b = self.tc.batch
        n = len(self.sampler) if self.sampler is not None else len(self.ds)
        per_epoch = n // b if n >= b else 1            # the last short batch is dropped
        epoch, k = divmod(phase_step, per_epoch)
        if self.epoch_order[0] != epoch:
            self.ds.set_epoch(epoch)
            if self.sampler is not None:
                self.sampler.set_epoch(epoch)
                order = list(self.sampler)
            else:   # as a shuffling DataLoader draws it: a base seed, then the permutation
                g = torch.Generator().manual_seed(self.args.seed * 1000 + epoch)
                torch.empty((), dtype=torch.int64).random_(generator=g)
                order = list(torch.utils.data.RandomSampler(self.ds, generator=g))
            self.epoch_order = (epoch, order)
        items = [self.ds[i] for i in self.epoch_order[1][k * b:(k + 1) * b]]
        return torch.utils.data.default_collate(items)

    def forward(self, net, batch):
        return net(batch[0])

    def loss(self, out, batch):
        from apps.lanes.model import laneatt_loss

        return laneatt_loss(self.core, out, batch[1])

    def after_step(self):
        if self.ema is not None:
            self.ema.update(self.core)

    def validate(self, rt):
        vin, vrec = self.val_data(self.stages[-1][1])
        self.score = s = score_lanes(predict(self.scored, vin, bf16=rt.bf16), vrec, self.core.cfg.img_w)
        return {"val_accuracy": s.accuracy, "val_fdr": s.fdr, "val_fnr": s.fnr, "val_f1": s.f1}

    def train_record(self, step, phase, parts, lr, smooth, elapsed):
        self.last_loss = parts["loss"]
        return {"step": step, "stage": phase.name, **parts, "lr": lr, "stage_seconds": round(elapsed, 1)}

    def val_record(self, step, phase, metrics):
        return {"step": step, "stage": phase.name, **metrics}

    def check_line(self, step, phase, metrics, smooth, seconds):
        s = self.score
        return (f"step {step} ({phase.name}, {self.state.seconds / 60:.1f} min): loss {self.last_loss:.3f}, "
                f"val accuracy {s.accuracy:.4f} FDR {s.fdr:.4f} FNR {s.fnr:.4f} F1 {s.f1:.4f}")

    def plot(self, path, log):
        _plot(log, path)


def train(args) -> int:
    """Train from the options of ``superlidar train lanes`` (``superlidar/cli/train.py``):
    ``args.config`` the :class:`~apps.lanes.config.LaneTrainConfig`, the rest where the data, the
    run folder and the machine are."""
    from apps.lanes import data as D
    from apps.lanes.model import (LaneATT, LaneATTConfig, anchor_frequency, load_checkpoint,
                                  save_checkpoint, topk_anchor_ids)
    from superlidar import training

    tc = args.config
    if tc.minutes <= 0:
        raise InputError("minutes must be > 0")
    if not 0 <= tc.pretrain_share < 1:
        raise InputError("pretrain_share must be in [0, 1)")
    if tc.warmup < 0:
        raise InputError("warmup must be >= 0")
    if tc.ema and not 0 < tc.ema < 1:
        raise InputError(f"ema must be in (0, 1), got {tc.ema}")
    rt = training.start("cpu", max(1, args.threads), args.precision)
    out = Path(args.out)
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
    if args.resume:
        state = training.read_last(out, "lanes")
        if state.get("stage_names") != [s[0] for s in stages]:
            raise InputError("--resume: the checkpoint was trained with other stages")
        if "best" not in state:   # a run saved before the shared loop
            state = {**state, "best": state.get("best_score")}
    else:
        probe = D.load_split(args.data, "train", stages[0][1], densifier, limit=1, progress=False)[0]
        H, W = probe.shape[2:]
    init = args.init if state is None else state.get("init")   # a resumed run keeps its start
    init_model = None
    if state is None and args.init:
        init_model, _ = load_checkpoint(args.init)
        if (init_model.cfg.img_h, init_model.cfg.img_w) != (H, W):
            raise InputError(f"--init: {args.init} takes {init_model.cfg.img_h}x{init_model.cfg.img_w} "
                             f"images, the dataset has {H}x{W}")

    def build(ckpt):
        if ckpt is not None:      # its weights are loaded by the loop
            return LaneATT(LaneATTConfig(**ckpt["config"]))
        if init_model is not None:
            return init_model
        cfg = LaneATTConfig(img_h=H, img_w=W, backbone=tc.backbone, topk_anchors=tc.topk_anchors)
        model = LaneATT(cfg)
        lanes_xs = [D.lanes_to_targets([D.tusimple_to_points(l, r["h_samples"]) for l in r["lanes"]],
                                       H, W)[:, :-2] for r in train_recs]
        freq = anchor_frequency(model.all_anchors, lanes_xs, cfg.t_pos * cfg.px_scale)
        model.set_anchors(topk_anchor_ids(freq, model.n_anchors))
        return model

    if rt.main:  # the run's record of what it trains with
        from superlidar.config import record

        record(tc, out)
    extra = {"stage_names": [s[0] for s in stages], "sources": [s[1] for s in stages],
             "projection": man.get("projection"), "data": str(args.data), "init": init}
    task = LaneTask(tc, args, stages, densifier, extra, build)
    task.seed = args.seed + rt.rank
    task.show = not args.no_progress and rt.main
    st = training.fit(task, rt, out, state, progress=not args.no_progress, desc="train lanes")
    if rt.main:
        best_path = out / "best.pt"
        if not best_path.exists():
            task.save(best_path, {**task.payload(task.core, True, {}), "step": st.step, "log": st.log})
        best, ck = load_checkpoint(best_path)
        vin, vrec = task.val_data(stages[-1][1])
        conf, s = tune_confidence(best, vin, vrec, bf16=rt.bf16)
        best.cfg.conf_threshold = conf
        save_checkpoint(best_path, best, **{k: v for k, v in ck.items()
                                            if k not in ("arch", "config", "state_dict", "val_tuned")},
                        val_tuned=s.as_dict())
        print(f"lanes: {st.step} steps; best val accuracy {s.accuracy:.4f} FDR {s.fdr:.4f} "
              f"FNR {s.fnr:.4f} (confidence {conf}); {best_path}")
    training.stop(rt)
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
