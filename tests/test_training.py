"""The shared training loop (superlidar/training.py) on a toy regression task: the schedule by hand,
the stop rules, best.pt by the metric's direction, resume after a crash equal to the uninterrupted
run over two phases, and 2-process DDP equal to one process given the same batches."""

import math
from pathlib import Path

import numpy as np
import pytest
import torch

from superlidar import training as T

torch.set_num_threads(1)


class Toy(T.Task):
    """Least squares y = x . w on seeded rows; an extra state (a step counter and a running mean
    of the weight) stands for an EMA."""
    kind = "densifier"
    lr, warmup, floor, clip, every = 0.2, 3, 0.05, 5.0, 2

    def __init__(self, phases, seed=0, crash_at=None, same_batches=False):
        self.phases, self.seed, self.crash_at, self.same_batches = phases, seed, crash_at, same_batches
        rng = np.random.default_rng(7)
        self.x = torch.tensor(rng.normal(size=(32, 3)), dtype=torch.float32)
        self.y = self.x @ torch.tensor([1.0, -2.0, 0.5]) + 0.3
        self.begun = []

    def build(self, rt, ckpt):
        self.model = torch.nn.Linear(3, 1)
        self.count, self.avg = 0, self.model.weight.detach().clone()
        return self.model

    def state_dict(self):
        return {"count": self.count, "avg": self.avg.clone()}

    def load_state_dict(self, ckpt):
        self.count, self.avg = ckpt["count"], ckpt["avg"]

    def payload(self, model, best, metrics):
        return {"arch": "toy", "kwargs": {}, "state_dict": {k: v.detach().clone() for k, v in model.state_dict().items()},
                **({} if best else self.state_dict())}

    def save(self, path, payload):
        super().save(path, payload)
        if self.crash_at is not None and path.name == "last.pt" and payload["step"] >= self.crash_at:
            raise KeyboardInterrupt("crash")

    def begin_phase(self, index, rt):
        self.begun.append(index)

    def batch(self, rt, step, phase_step):
        rank = 0 if self.same_batches else rt.rank
        idx = np.random.default_rng([self.seed, step, rank]).integers(len(self.x), size=4)
        return self.x[idx], self.y[idx]

    def forward(self, net, batch):
        return net(batch[0])[:, 0]

    def loss(self, out, batch):
        loss = ((out - batch[1]) ** 2).mean()
        return loss, {}

    def after_step(self):
        self.count += 1
        self.avg = 0.5 * self.avg + 0.5 * self.model.weight.detach()

    def validate(self, rt):
        with torch.no_grad():
            return {"val": float(((self.model(self.x)[:, 0] - self.y) ** 2).mean())}


def _phases(n1=5, n2=6):
    return [T.Phase("a", steps=n1, validate=False), T.Phase("b", steps=n2)]


def _load(path):
    return torch.load(path, map_location="cpu", weights_only=True)


def test_warmup_cosine_by_hand():
    assert T.warmup_cosine(1.0, 0.0, 0, 4) == pytest.approx(0.25)          # first of 4 warm-up steps
    assert T.warmup_cosine(1.0, 0.5, 10, 4) == pytest.approx(0.5)          # cosine half way
    assert T.warmup_cosine(2.0, 1.0, 10, 0, floor=0.05) == pytest.approx(0.1)   # ends at the floor
    assert T.warmup_cosine(2.0, 1.7, 10, 0) == pytest.approx(0.0)          # progress clipped at 1
    # the densifier's schedule before the shared loop, bit for bit
    for step, p in ((0, 0.0), (7, 0.3), (49, 0.61), (300, 0.9)):
        old = 1e-3 * min(1.0, (step + 1) / 50) * (0.05 + 0.95 * 0.5 * (1.0 + math.cos(math.pi * p)))
        assert T.warmup_cosine(1e-3, p, step, 50, 0.05) == old


def test_phase_stop_rules():
    ph = T.Phase("x", steps=10, stop_at=4)
    assert ph.limit == 4 and not ph.over(3, 0.0) and ph.over(4, 0.0)
    assert ph.progress(5, 0.0) == 0.5                                   # the schedule keeps 10 steps
    timed = T.Phase("t", steps=100, seconds=10.0, by_time=True)
    assert timed.progress(10, 5.0) == 0.5 and timed.over(1, 10.0) and not timed.over(1, 9.9)
    assert T.Phase("s", steps=100, seconds=10.0).progress(10, 5.0) == 0.1   # by steps only
    assert T.Phase("m", seconds=10.0).progress(3, 2.5) == 0.25                # time only


def test_run_writes_checkpoints_and_keeps_the_best(tmp_path):
    task = Toy(_phases())
    st = T.fit(task, T.start(threads=1, precision="fp32"), tmp_path, progress=False)
    assert st.step == 11 and st.stage == 2 and task.begun == [0, 1] and task.count == 11
    last = _load(tmp_path / "last.pt")
    assert last["step"] == 11 and last["stage"] == 2 and last["ended_stage"][1] == 6
    vals = [r["val"] for r in last["log"] if "val" in r]
    # phase a does not validate; b at global steps 6, 8, 10 and its end (11)
    assert [r["step"] for r in last["log"] if "val" in r] == [6, 8, 10, 11]
    assert last["best"] == min(vals)
    best = _load(tmp_path / "best.pt")
    w = torch.nn.Linear(3, 1)
    w.load_state_dict(best["state_dict"])
    assert float(((w(task.x)[:, 0].detach() - task.y) ** 2).mean()) == pytest.approx(min(vals), rel=1e-6)
    assert (tmp_path / "log.jsonl").read_text().count("\n") == len(last["log"])
    torch.manual_seed(0)                   # the loop's seed: the weights it started from
    start = torch.nn.Linear(3, 1)
    with torch.no_grad():
        first = float(((start(task.x)[:, 0] - task.y) ** 2).mean())
    assert vals[-1] < first / 2            # the loop does optimise


def test_higher_is_better_metric_picks_the_other_checkpoint(tmp_path):
    class Worst(Toy):
        higher_is_better = True

    task = Worst(_phases())
    T.fit(task, T.start(threads=1, precision="fp32"), tmp_path, progress=False)
    last = _load(tmp_path / "last.pt")
    assert last["best"] == max(r["val"] for r in last["log"] if "val" in r)


@pytest.mark.parametrize("crash_at", [4, 6, 8])   # inside phase a, at its end, inside phase b
def test_resume_after_a_crash_equals_the_uninterrupted_run(tmp_path, crash_at):
    full, part = tmp_path / "full", tmp_path / "part"
    rt = T.start(threads=1, precision="fp32")
    T.fit(Toy(_phases()), rt, full, progress=False)
    with pytest.raises(KeyboardInterrupt):
        T.fit(Toy(_phases(), crash_at=crash_at), rt, part, progress=False)
    assert _load(part / "last.pt")["step"] == crash_at
    resumed = Toy(_phases())
    st = T.fit(resumed, rt, part, resume=T.read_last(part, "densifier"), progress=False)
    assert st.steps_this_run == 11 - crash_at
    a, b = _load(full / "last.pt"), _load(part / "last.pt")
    assert a["step"] == b["step"] == 11
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    assert a["count"] == b["count"] == 11 and torch.equal(a["avg"], b["avg"])
    assert [r for r in a["log"] if "val" in r] == [r for r in b["log"] if "val" in r]


def test_stop_at_then_a_longer_run_goes_on_with_the_last_phase(tmp_path):
    rt = T.start(threads=1, precision="fp32")
    T.fit(Toy([T.Phase("a", steps=8)]), rt, tmp_path / "full", progress=False)
    T.fit(Toy([T.Phase("a", steps=8, stop_at=5)]), rt, tmp_path / "part", progress=False)
    assert _load(tmp_path / "part" / "last.pt")["step"] == 5
    st = T.fit(Toy([T.Phase("a", steps=8)]), rt, tmp_path / "part",
               resume=T.read_last(tmp_path / "part", "densifier"), progress=False)
    assert st.steps_this_run == 3
    a, b = _load(tmp_path / "full" / "last.pt"), _load(tmp_path / "part" / "last.pt")
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    # resumed again with nothing left: no step
    st = T.fit(Toy([T.Phase("a", steps=8)]), rt, tmp_path / "part",
               resume=T.read_last(tmp_path / "part", "densifier"), progress=False)
    assert st.steps_this_run == 0 and st.step == 8


def test_time_budget_stops_the_phase(tmp_path):
    task = Toy([T.Phase("a", seconds=1e-9)])
    st = T.fit(task, T.start(threads=1, precision="fp32"), tmp_path, progress=False)
    assert st.step == 1                    # the budget is spent after the first step
    assert _load(tmp_path / "last.pt")["ended_stage"][1] == 1


def test_resume_without_a_checkpoint_is_an_input_error(tmp_path):
    from superlidar.errors import InputError

    with pytest.raises(InputError, match="--resume"):
        T.read_last(tmp_path, "densifier")


def _ddp_worker(rank, out, port):
    import os

    os.environ.update(WORLD_SIZE="2", RANK=str(rank), LOCAL_RANK=str(rank), MASTER_ADDR="127.0.0.1",
                      MASTER_PORT=str(port))
    rt = T.start(threads=1, precision="fp32")
    task = Toy(_phases(3, 3), same_batches=True)
    T.fit(task, rt, Path(out) / "run", progress=False)
    torch.save({k: v.clone() for k, v in task.model.state_dict().items()}, Path(out) / f"rank{rank}.pt")
    T.stop(rt)


def test_two_process_ddp_equals_one_process_on_the_same_batches(tmp_path):
    """Two gloo processes that draw the same batches average equal gradients: the weights of
    both ranks, and rank 0's last.pt, equal a one-process run's bit for bit."""
    import torch.multiprocessing as mp

    mp.spawn(_ddp_worker, args=(str(tmp_path), 29561), nprocs=2, join=True)
    T.fit(Toy(_phases(3, 3), same_batches=True), T.start(threads=1, precision="fp32"), tmp_path / "one",
          progress=False)
    one = _load(tmp_path / "one" / "last.pt")["state_dict"]
    ddp = _load(tmp_path / "run" / "last.pt")
    assert ddp["step"] == 6
    for r in (0, 1):
        w = torch.load(tmp_path / f"rank{r}.pt", weights_only=True)
        for k in one:
            assert torch.equal(w[k], one[k]), (r, k)
    for k in one:
        assert torch.equal(ddp["state_dict"][k], one[k]), k


def test_a_densifier_run_saved_before_the_shared_loop_resumes_exactly(tmp_path):
    """A ``last.pt`` in the layout of the densifier's own loop (``history``, ``best_val``, the
    time in ``train.wall_s``, no stage entries) resumes to the uninterrupted run's weights."""
    from densifier.synthetic import write_tiny_dataset
    from superlidar.checkpoint import save_checkpoint
    from superlidar.cli import main

    data = write_tiny_dataset(tmp_path / "tiny")
    argv = ["train", "densifier", "--data", str(data), "--set", "width=4", "--set", "batch=1",
            "--precision", "fp32", "--threads", "1", "--no-progress", "--set", "val_samples=1",
            "--set", "steps=6", "--set", "ckpt_every=2"]
    threads = torch.get_num_threads()
    try:
        assert main([*argv, "--out", str(tmp_path / "full")]) == 0
        assert main([*argv, "--out", str(tmp_path / "part"), "--set", "stop_at=3"]) == 0
        ck = _load(tmp_path / "part" / "last.pt")
        old = {k: v for k, v in ck.items() if k not in ("format", "kind", "log", "best", "stage", "stage_step",
                                                        "stage_elapsed", "ended_stage")}
        old.update(history=ck["log"], best_val=ck["best"])
        save_checkpoint(tmp_path / "part" / "last.pt", "densifier", old)
        assert main([*argv, "--out", str(tmp_path / "part"), "--resume"]) == 0
    finally:
        torch.set_num_threads(threads)
    a, b = _load(tmp_path / "full" / "last.pt"), _load(tmp_path / "part" / "last.pt")
    assert a["step"] == b["step"] == 6
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    assert [r["step"] for r in b["log"] if "val" in r] == [2, 3, 4, 6]
