"""One training loop for every model: the densifier and the lane detector supply a :class:`Task`
(their model, data, loss and validation); the loop owns the rest.

The loop owns seeding, the processes (one, or ``torchrun`` DistributedDataParallel: gloo on the
CPU, nccl on GPUs), bf16 autocast where the hardware has it (:mod:`superlidar.precision`), the
learning rate (:func:`warmup_cosine`), the stop rules (steps and/or wall-clock seconds per
:class:`Phase`), the progress bar, the run's log (``log.jsonl``) and curve, and the checkpoints:
``last.pt`` every ``Task.every`` steps and at the end of each phase, ``best.pt`` whenever the
validation metric improves, both written atomically through :mod:`superlidar.checkpoint`.
``resume`` continues from ``last.pt`` exactly: weights, optimizer, the task's extra state (an
EMA), the torch RNG, the step within its phase, the elapsed time and the log; a step-limited run
resumed after a kill ends with the weights of the uninterrupted run.
"""

from __future__ import annotations

import math
import os
import time
from dataclasses import dataclass, field
from pathlib import Path

def warmup_cosine(base: float, progress: float, step: int, warmup: int = 0, floor: float = 0.0) -> float:
    """``base`` times a linear warm-up over the first ``warmup`` steps (``step`` done before this
    one) times a cosine from 1 to ``floor`` over ``progress`` (clipped to [0, 1])."""
    p = min(max(progress, 0.0), 1.0)
    w = min(1.0, (step + 1) / warmup) if warmup > 0 else 1.0
    return base * w * (floor + (1.0 - floor) * 0.5 * (1.0 + math.cos(math.pi * p)))


@dataclass
class Phase:
    """One stage of a run. ``steps``: the schedule's length (None: time only); ``stop_at``: stop
    after this many steps of the phase (default ``steps``); ``seconds``: the wall-clock budget;
    ``by_time``: the schedule's progress is the larger of the steps' and the time's share;
    ``validate``: whether checkpoints of this phase score the model."""
    name: str
    steps: int | None = None
    seconds: float | None = None
    stop_at: int | None = None
    by_time: bool = False
    validate: bool = True

    @property
    def limit(self) -> int | None:
        return self.steps if self.stop_at is None else (
            self.stop_at if self.steps is None else min(self.steps, self.stop_at))

    def progress(self, phase_step: int, elapsed: float) -> float:
        p = phase_step / max(1, self.steps) if self.steps else 0.0
        if self.seconds and (self.by_time or not self.steps):
            p = max(p, elapsed / self.seconds)
        return p

    def over(self, phase_step: int, elapsed: float) -> bool:
        limit = self.limit
        return (limit is not None and phase_step >= limit) or \
            (self.seconds is not None and elapsed >= self.seconds)


@dataclass
class Runtime:
    """The processes of a run and where it computes."""
    world: int = 1
    rank: int = 0
    local_rank: int = 0
    device: object = None
    bf16: bool = False

    @property
    def main(self) -> bool:
        return self.rank == 0

    def autocast(self):
        import torch

        return torch.autocast(device_type=self.device.type, dtype=torch.bfloat16, enabled=self.bf16)


def start(device: str = "cpu", threads: int | None = None, precision: str = "auto",
          require_native: bool = False) -> Runtime:
    """The run's processes from the ``torchrun`` environment (WORLD_SIZE, RANK, LOCAL_RANK);
    ``device`` auto, cpu or cuda; ``threads`` per process (None: the CPUs shared out);
    ``precision`` auto, bf16 or fp32 (``require_native``: bf16 without hardware support is an
    InputError)."""
    import torch
    import torch.distributed as dist

    from superlidar.errors import InputError
    from superlidar.precision import bf16_supported, use_bf16

    world = int(os.environ.get("WORLD_SIZE", "1"))
    rank = int(os.environ.get("RANK", "0"))
    local_rank = int(os.environ.get("LOCAL_RANK", "0"))
    kind = ("cuda" if torch.cuda.is_available() else "cpu") if device == "auto" else device
    if kind == "cuda":
        torch.cuda.set_device(local_rank)
        dev = torch.device("cuda", local_rank)
    else:
        dev = torch.device("cpu")
        torch.set_num_threads(threads or max(1, (os.cpu_count() or 2) // world))
    if world > 1 and not dist.is_initialized():
        dist.init_process_group("nccl" if kind == "cuda" else "gloo")
    if world > 1:
        rank = dist.get_rank()
    bf16 = use_bf16(precision, kind)
    if require_native and precision == "bf16" and not bf16_supported(kind):
        raise InputError("--precision bf16: this device has no bf16 support")
    return Runtime(world, rank, local_rank, dev, bf16)


def stop(rt: Runtime) -> None:
    """End the processes of a run (all ranks wait for each other first)."""
    import torch.distributed as dist

    if rt.world > 1 and dist.is_initialized():
        dist.barrier()
        dist.destroy_process_group()


class Task:
    """What one model brings to :func:`fit`. Set the attributes; override the methods marked."""
    kind: str = ""                 # superlidar.checkpoint kind of its checkpoints
    phases: list[Phase]
    seed: int = 0                  # torch seed before build()
    lr: float = 1e-3
    warmup: int = 0                # warm-up steps of each phase
    floor: float = 0.0             # the cosine ends at floor * lr
    clip: float | None = None      # gradient norm clip
    every: int = 100               # steps between checkpoints (and validations)
    metric: str = "val"            # the validation entry that picks best.pt ...
    higher_is_better: bool = False  # ... and which way
    plot_every_s: float = 0.0      # at most one curve per this many seconds (and at the end)
    ddp_kwargs: dict = {}

    # -- the model --------------------------------------------------------------------------
    def build(self, rt: Runtime, ckpt: dict | None):
        """The model on ``rt.device`` (``ckpt``: the run resumed; its weights are loaded after)."""
        raise NotImplementedError

    def optimizer(self, model):
        import torch

        return torch.optim.Adam(model.parameters(), lr=self.lr)

    def state_dict(self) -> dict:
        """Extra state for ``last.pt`` (an EMA); :meth:`load_state_dict` restores it."""
        return {}

    def load_state_dict(self, ckpt: dict) -> None:
        pass

    def payload(self, model, best: bool, metrics: dict) -> dict:
        """The task's entries of a checkpoint (weights, architecture, settings)."""
        raise NotImplementedError

    def save(self, path: Path, payload: dict) -> None:
        from superlidar.checkpoint import save_checkpoint

        save_checkpoint(path, self.kind, payload)

    # -- the data and the loss --------------------------------------------------------------
    def begin_phase(self, index: int, rt: Runtime) -> None:
        """Called before the first step of each phase run (a resumed one included)."""

    def batch(self, rt: Runtime, step: int, phase_step: int):
        """The batch of ``step`` (the loop's count, ``phase_step`` within the phase)."""
        raise NotImplementedError

    def forward(self, net, batch):
        raise NotImplementedError

    def loss(self, out, batch):
        """(loss tensor, dict of numbers to log)."""
        raise NotImplementedError

    def after_step(self) -> None:
        """After each optimizer step (an EMA update)."""

    # -- validation and records ------------------------------------------------------------
    def validate(self, rt: Runtime) -> dict:
        """Metrics of the model now (rank 0 only); {} when there is nothing to score."""
        return {}

    def train_record(self, step: int, phase: Phase, parts: dict, lr: float, smooth: float,
                     elapsed: float) -> dict | None:
        """The log entry of a step (None: none)."""
        return {"step": step, "loss": parts["loss"], "lr": lr}

    def val_record(self, step: int, phase: Phase, metrics: dict) -> dict:
        return {"step": step, **metrics}

    def check_line(self, step: int, phase: Phase, metrics: dict, smooth: float, seconds: float) -> str:
        """The line printed per validation when there is no terminal."""
        return f"step {step}: loss {smooth:.4f}, " + ", ".join(f"{k} {v:.4f}" for k, v in metrics.items())

    def plot(self, path: Path, log: list[dict]) -> None:
        """Draw the run's curve."""

    def finish(self, rt: Runtime, state: "State") -> None:
        """After the last phase (every rank)."""


@dataclass
class State:
    """Where a run is."""
    step: int = 0
    stage: int = 0
    stage_step: int = 0
    stage_elapsed: float = 0.0
    ended_stage: tuple | None = None
    best: float | None = None
    log: list[dict] = field(default_factory=list)
    steps_this_run: int = 0
    seconds: float = 0.0           # of the phase now, or of the one that ended last


def read_last(out: str | Path, kind: str) -> dict:
    """The ``last.pt`` of the run in ``out``, for ``resume`` (InputError if there is none)."""
    from superlidar.checkpoint import load_checkpoint
    from superlidar.errors import InputError

    path = Path(out) / "last.pt"
    if not path.is_file():
        raise InputError(f"--resume: {path} does not exist")
    return load_checkpoint(path, kind)


def _resumed_state(ckpt: dict, phases: list[Phase]) -> State:
    st = State(step=int(ckpt["step"]), stage=int(ckpt.get("stage", 0)),
               stage_step=int(ckpt.get("stage_step", ckpt["step"])),
               stage_elapsed=float(ckpt.get("stage_elapsed", 0.0)),
               ended_stage=ckpt.get("ended_stage"), best=ckpt.get("best"), log=list(ckpt.get("log", [])))
    if st.stage >= len(phases) and st.ended_stage is not None:
        # a finished run resumed with more steps or time goes on with its last phase
        elapsed, done = float(st.ended_stage[0]), int(st.ended_stage[1])
        if not phases[-1].over(done, elapsed):
            st.stage, st.stage_elapsed, st.stage_step = len(phases) - 1, elapsed, done
    st.seconds = st.stage_elapsed if st.ended_stage is None or st.stage_step else float(st.ended_stage[0])
    return st


def fit(task: Task, rt: Runtime, out: str | Path, resume: dict | None = None, progress: bool = True,
        desc: str = "train") -> State:
    """Train ``task`` in the run folder ``out`` (``resume``: its ``last.pt``, :func:`read_last`)."""
    import torch
    import torch.distributed as dist
    from tqdm import tqdm

    from superlidar.io.atomic import write_text

    out = Path(out)
    phases = task.phases
    torch.manual_seed(task.seed)
    model = task.build(rt, resume)
    opt = task.optimizer(model)
    if resume is not None:
        model.load_state_dict(resume["state_dict"])
        opt.load_state_dict(resume["optimizer"])
        task.load_state_dict(resume)
        if "torch_rng" in resume:
            torch.set_rng_state(resume["torch_rng"])
        st = _resumed_state(resume, phases)
    else:
        st = State()
    task.state = st
    if rt.main:
        out.mkdir(parents=True, exist_ok=True)
    net = torch.nn.parallel.DistributedDataParallel(model, **task.ddp_kwargs) if rt.world > 1 else model
    show = progress and rt.main
    limits = [p.limit for p in phases]
    total = None if any(v is None for v in limits) else sum(limits)
    bar = tqdm(total=total, initial=st.step, disable=None if show else True, desc=desc, dynamic_ncols=True)
    t_run0 = time.perf_counter()
    last_plot = [-math.inf]
    smooth = None

    def decide(phase: Phase, elapsed: float) -> tuple[float, bool]:
        """(schedule progress, stop now), rank 0's for every rank."""
        p, over = phase.progress(st.stage_step, elapsed), phase.over(st.stage_step, elapsed)
        if rt.world > 1:
            t = torch.tensor([p, 1.0 if over else 0.0], dtype=torch.float64)
            dist.broadcast(t, 0)
            p, over = float(t[0]), bool(t[1] > 0)
        return p, over

    def checkpoint(phase: Phase, final: bool) -> None:
        metrics = task.validate(rt) if phase.validate else {}
        if metrics:
            st.log.append(task.val_record(st.step, phase, metrics))
            if bar.disable and progress:   # no terminal (a log file): one line per check
                print(task.check_line(st.step, phase, metrics, smooth if smooth is not None else math.nan,
                                      time.perf_counter() - t_run0), flush=True)
        loop = {"step": st.step, "optimizer": opt.state_dict(), "torch_rng": torch.get_rng_state(),
                "log": st.log, "stage": st.stage, "stage_step": st.stage_step,
                "stage_elapsed": st.stage_elapsed, "ended_stage": st.ended_stage}
        score = metrics.get(task.metric)
        improved = score is not None and (st.best is None or (
            score > st.best if task.higher_is_better else score < st.best))
        if improved:
            st.best = float(score)
        if improved or not (out / "best.pt").exists():
            task.save(out / "best.pt", {**task.payload(model, True, metrics), **loop, "best": st.best})
        task.save(out / "last.pt", {**task.payload(model, False, metrics), **loop, "best": st.best})
        write_text(out / "log.jsonl", "".join(_json(r) + "\n" for r in st.log))
        if final or time.perf_counter() - last_plot[0] >= task.plot_every_s:
            task.plot(out / "curve.png", st.log)
            last_plot[0] = time.perf_counter()

    while st.stage < len(phases):
        phase = phases[st.stage]
        task.begin_phase(st.stage, rt)
        t0 = time.perf_counter() - st.stage_elapsed
        progress_now, over = decide(phase, st.stage_elapsed)
        ended = False
        while not over:
            lr = warmup_cosine(task.lr, progress_now, st.stage_step, task.warmup, task.floor)
            for g in opt.param_groups:
                g["lr"] = lr
            batch = task.batch(rt, st.step, st.stage_step)
            net.train()
            with rt.autocast():
                y = task.forward(net, batch)
            loss, parts = task.loss(y, batch)
            opt.zero_grad(set_to_none=True)
            loss.backward()
            if task.clip is not None:
                torch.nn.utils.clip_grad_norm_(model.parameters(), task.clip)
            opt.step()
            task.after_step()
            st.step += 1
            st.stage_step += 1
            st.steps_this_run += 1
            v = float(loss.detach())
            if not math.isfinite(v):
                raise RuntimeError(f"loss is {v} at step {st.step}")
            parts = {**parts, "loss": v}
            smooth = v if smooth is None else 0.95 * smooth + 0.05 * v
            st.stage_elapsed = st.seconds = time.perf_counter() - t0
            progress_now, over = decide(phase, st.stage_elapsed)
            if rt.main:
                rec = task.train_record(st.step, phase, parts, lr, smooth, st.stage_elapsed)
                if rec is not None:
                    st.log.append(rec)
                bar.update(1)
                bar.set_postfix(**({"stage": phase.name} if len(phases) > 1 else {}),
                                loss=f"{smooth:.4f}", lr=f"{lr:.1e}")
            if over:   # the phase ends with this step: its checkpoint says so
                _end_phase(st)
                ended = True
            if st.step % task.every == 0 or over:
                if rt.main:
                    checkpoint(phase, final=over and st.stage == len(phases))
                if rt.world > 1:
                    dist.barrier()
        if not ended:   # over before a step of this run (its steps or time were spent)
            _end_phase(st)
    bar.close()
    task.finish(rt, st)
    return st


def _end_phase(st: State) -> None:
    st.stage, st.ended_stage = st.stage + 1, (st.stage_elapsed, st.stage_step)
    st.stage_step, st.stage_elapsed = 0, 0.0


def _json(rec: dict) -> str:
    """One strict JSON line (``null`` for a NaN loss)."""
    from superlidar.io.atomic import dumps_json

    return dumps_json(rec)
