"""Fault injection: SIGKILL during `project`, `densify`, `dataset build`, `dataset lanes` and
`train densifier` at seeded random times, then rerun.

Each killed run is a separate process, killed a seeded random time after it has begun writing;
the reference and the rerun go through ``superlidar.cli.main`` in this process (no second start
of torch). After the kill only our own temporaries (pid-named) may be left; after the rerun
nothing: no litter, the user's earlier output intact, and the resumable builds byte-identical to
an uninterrupted run (training: identical weights).
"""

import hashlib
import os
import random
import re
import shutil
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from superlidar.cli import main
from superlidar.io import write_scans
from superlidar.scan import Scan

ROOT = Path(__file__).resolve().parents[1]
RNG = random.Random(41)                  # the kill times
OURS = re.compile(r"^\..*\.sl\d+-[0-9a-f]{8}\.(tmp|old)")


def _env():
    return {**os.environ, "PYTHONPATH": str(ROOT), "OMP_NUM_THREADS": "1", "TQDM_DISABLE": "1"}


def kill_during(argv, started, window_s, timeout=240) -> bool:
    """Run ``superlidar argv`` in a process; once ``started()`` holds, SIGKILL it after a seeded
    random delay in ``window_s``. True if it was killed, False if it finished first."""
    proc = subprocess.Popen([sys.executable, "-m", "superlidar.cli", *map(str, argv)], cwd=ROOT,
                            env=_env(), stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    delay = RNG.uniform(*window_s)
    deadline = time.time() + timeout
    try:
        while proc.poll() is None and not started():
            assert time.time() < deadline, "the run never started writing"
            time.sleep(0.02)
        t_kill = time.time() + delay
        while proc.poll() is None and time.time() < t_kill:
            time.sleep(0.01)
        if proc.poll() is not None:
            assert proc.returncode == 0, proc.stderr.read().decode()[-2000:]
            return False
        proc.send_signal(signal.SIGKILL)
        proc.wait()
        return True
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        proc.stderr.close()


def tree(root: Path) -> dict:
    """``{relative path: sha256}`` of every file under ``root``."""
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


def litter(root: Path) -> list[str]:
    """Everything of ours that is a temporary, anywhere under ``root``."""
    return sorted(p.relative_to(root).as_posix() for p in root.rglob("*")
                  if OURS.match(p.name) or p.name.endswith(".tmp") or p.name == ".work")


def only_ours(root: Path) -> bool:
    """After a kill: what is left half-written carries our pid-named temporary names (or is
    inside one, or is a build's work folder, which the next run removes)."""
    return all(OURS.match(Path(p).name) or Path(p).name == ".work" or "/" in p
               for p in litter(root))


def frames(folder: Path) -> dict:
    """Arrays of every npz (zip members carry write times) and the bytes of every other file."""
    out = {}
    for p in sorted(folder.iterdir()):
        if p.suffix == ".npz":
            with np.load(p) as z:
                out[p.name] = {k: z[k].tobytes() for k in z.files}
        else:
            out[p.name] = p.read_bytes()
    return out


def arrays(folder: Path) -> dict:
    return {p.name: dict(np.load(p)) for p in sorted(folder.glob("*.npz"))}


def has_npz_in_temporary(parent: Path, name: str):
    return lambda: any(any(t.glob("*.npz")) for t in parent.glob(f".{name}.sl*.tmp") if t.is_dir())


@pytest.fixture(scope="module")
def bag(tmp_path_factory):
    """A wall 8 m ahead of a static sensor, 24 sweeps of 3,000 points."""
    rng = np.random.default_rng(0)
    sweeps = []
    for i in range(24):
        pts = np.c_[np.full(3000, 8.0), rng.uniform(-6, 6, 3000), rng.uniform(-0.9, 8, 3000)]
        t0 = 100.0 + 0.1 * i
        sweeps.append(Scan(pts, rng.integers(1, 200, 3000), t0 + np.linspace(0, 0.099, 3000), t0))
    return write_scans(tmp_path_factory.mktemp("bag") / "wall", sweeps)


def test_project_killed_then_rerun(bag, tmp_path):
    argv = ["project", bag, "--set", "fusion.fuse=static"]
    assert main([*map(str, argv), "--out", str(tmp_path / "ref")]) == 0
    ref = frames(tmp_path / "ref")
    out = tmp_path / "out"
    kill_during([*argv, "--out", out], has_npz_in_temporary(tmp_path, "out"), (0.0, 1.0))
    assert only_ours(tmp_path)
    if out.exists():            # finished (the kill came after the rename, or never)
        assert frames(out) == ref
        shutil.rmtree(out)
    assert main([*map(str, argv), "--out", str(out)]) == 0
    assert frames(out) == ref and litter(tmp_path) == []
    # a kill while --overwrite replaces a finished output: the old one is kept whole, or the
    # new one is there whole
    before = tree(out)
    kill_during([*argv, "--set", "frames=3", "--out", out, "--overwrite"],
                has_npz_in_temporary(tmp_path, "out"), (0.0, 1.0))
    assert only_ours(tmp_path)
    assert tree(out) == before or sorted(frames(out))[0] == "config.yaml" and \
        [k for k in sorted(frames(out)) if k.endswith(".npz")][0] == "frame_000002.npz"
    assert main([*map(str, argv), "--out", str(out), "--overwrite"]) == 0
    assert frames(out) == ref and litter(tmp_path) == []


def test_densify_killed_then_rerun(bag, tmp_path):
    argv = ["densify", bag, "--set", "fusion.fuse=odometry", "--mode", "pano", "--max-frames", "3",
            "--precision", "fp32", "--no-previews"]
    assert main([*map(str, argv), "--out", str(tmp_path / "ref")]) == 0
    out = tmp_path / "out"
    kill_during([*argv, "--out", out], has_npz_in_temporary(tmp_path, "out"), (0.0, 1.5))
    assert only_ours(tmp_path)
    if out.exists():            # finished (the kill came after the rename, or never)
        assert len(arrays(out)) == 3
        shutil.rmtree(out)
    assert main([*map(str, argv), "--out", str(out)]) == 0
    got, want = arrays(out), arrays(tmp_path / "ref")
    assert sorted(got) == sorted(want) and len(got) == 3
    for name in want:           # KISS-ICP's threads reorder sums: poses agree to 1e-12, not bits
        for k in want[name]:
            np.testing.assert_allclose(got[name][k], want[name][k], rtol=1e-4, atol=1e-5)
    assert litter(tmp_path) == []


DATASET = ["--set", "scenes=atrium_a", "--set", "stops_per_scene=2", "--set", "sweeps_gt=20",
           "--set", "sweeps_raw=20", "--set", "motion_seqs=0", "--seed", "3",
           "--set", "compress=false", "--no-progress"]


def test_dataset_build_killed_then_rerun_is_byte_identical(tmp_path):
    assert main(["dataset", "build", "--out", str(tmp_path / "ref"), *DATASET]) == 0
    out = tmp_path / "out"
    started = lambda: (out / "samples").is_dir() and any((out / "samples").rglob("*.npz"))  # noqa: E731
    if kill_during(["dataset", "build", "--out", out, *DATASET], started, (0.0, 1.0)):
        assert only_ours(out)          # (a kill may land after the manifest, before the exit)
    assert main(["dataset", "build", "--out", str(out), *DATASET]) == 0
    assert tree(out) == tree(tmp_path / "ref") and litter(tmp_path) == []


LANES = ["--set", "train=2", "--set", "val=0", "--set", "test=0", "--set", "frames_per_street=2",
         "--set", "stride=2", "--set", "compress=false"]


def test_dataset_lanes_killed_then_rerun_is_byte_identical(tmp_path):
    assert main(["dataset", "lanes", "--out", str(tmp_path / "ref"), *LANES]) == 0
    out = tmp_path / "out"
    if kill_during(["dataset", "lanes", "--out", out, *LANES], lambda: out.is_dir(), (0.0, 6.0)):
        assert only_ours(out)          # (a kill may land after the manifest, before the exit)
    assert main(["dataset", "lanes", "--out", str(out), *LANES]) == 0
    # every file of the dataset; the build's own progress records hold its timings
    data = lambda root: {k: v for k, v in tree(root).items() if not k.startswith(".progress/")}  # noqa: E731
    assert data(out) == data(tmp_path / "ref") and litter(tmp_path) == []


def test_train_killed_then_resumed_gives_the_same_weights(tmp_path):
    import torch

    from densifier.synthetic import write_tiny_dataset

    data = write_tiny_dataset(tmp_path / "tiny")
    argv = ["train", "densifier", "--data", data, "--set", "width=4", "--set", "batch=1",
            "--precision", "fp32", "--threads", "1", "--no-progress", "--set", "val_samples=1",
            "--set", "steps=24", "--set", "ckpt_every=3"]
    threads = torch.get_num_threads()
    try:
        assert main([*map(str, argv), "--out", str(tmp_path / "ref")]) == 0
        out = tmp_path / "run"
        if kill_during([*argv, "--out", out], lambda: (out / "last.pt").exists(), (0.0, 2.0)):
            assert only_ours(out)
        assert main([*map(str, argv), "--out", str(out), "--resume"]) == 0
    finally:
        torch.set_num_threads(threads)
    a = torch.load(tmp_path / "ref" / "last.pt", map_location="cpu", weights_only=True)
    b = torch.load(out / "last.pt", map_location="cpu", weights_only=True)
    assert a["step"] == b["step"] == 24
    for k in a["state_dict"]:
        assert torch.equal(a["state_dict"][k], b["state_dict"][k]), k
    assert litter(tmp_path) == []
