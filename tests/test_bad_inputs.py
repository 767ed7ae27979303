"""Bad inputs a new user tries (issue 41), by class: each ends with one `superlidar: error:` line
and exit status 2 (or works), keeps what was there and leaves no temporary behind.

The same cases make the table in docs/bad-inputs.md: `SUPERLIDAR_WRITE_DOCS=1 pytest
tests/test_bad_inputs.py` rewrites it; the normal run checks that it is up to date.
"""

import hashlib
import os
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from superlidar.cli import main
from superlidar.io import write_scans
from superlidar.scan import Scan

ROOT = Path(__file__).resolve().parents[1]
DOC = ROOT / "docs" / "bad-inputs.md"
WEIGHTS = ROOT / "weights"
ODD = os.fsdecode(b"caf\xe9")            # a name that is not UTF-8


def _sweeps(n, points):
    rng = np.random.default_rng(0)
    out = []
    for i in range(n):
        pts = np.c_[np.full(points, 8.0), rng.uniform(-6, 6, points), rng.uniform(-0.9, 8, points)]
        t0 = 100.0 + 0.1 * i
        out.append(Scan(pts, np.full(points, 51.0), t0 + np.linspace(0, 0.099, points), t0))
    return out


def tree(root: Path) -> dict:
    if root.is_file():
        return {"": hashlib.sha256(root.read_bytes()).hexdigest()}
    return {p.relative_to(root).as_posix(): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def ctx(tmp_path_factory):
    """Inputs shared by the cases: bags, a folder of the user's, a file, odd weights."""
    d = tmp_path_factory.mktemp("inputs")
    c = {"bag": write_scans(d / "wall", _sweeps(8, 500)),
         "empty": write_scans(d / "empty", _sweeps(8, 0)),
         "weights_random": d / "random.pt", "gt_binary": d / "gt.tum"}
    c["weights_random"].write_bytes(np.random.default_rng(1).bytes(4000))
    c["gt_binary"].write_bytes(np.random.default_rng(2).bytes(400))
    return c


@pytest.fixture
def work(tmp_path):
    """A fresh place per case: ``mine/`` a folder of the user's with a file in it, ``note.txt``."""
    (tmp_path / "mine").mkdir()
    (tmp_path / "mine" / "keep.npz").write_bytes(b"the user's data")
    (tmp_path / "note.txt").write_text("the user's note")
    return tmp_path


# (class, what is tried, argv, exit status, message pattern, what must be kept)
#   argv placeholders: {bag} {empty} {w} (the case's folder) {weights_random} {gt_binary} {W}
#   (shipped weights); "kept": "mine" (the user's folder), "note" (the user's file), "bag",
#   "nothing" (no output appears), "out" (the output was written), ...
CASES = [
    ("existing output", "project into a folder of the user's",
     ["project", "{bag}", "--out", "{w}/mine"], 2, r"--out .*mine exists; pass --overwrite", "mine"),
    ("existing output", "simulate into a folder of the user's",
     ["simulate", "--scene", "atrium_a", "--set", "duration=1", "--out", "{w}/mine"], 2,
     r"--out .*mine exists; pass --overwrite", "mine"),
    ("existing output", "calibrate --out naming a folder",
     ["calibrate", "{bag}", "--out", "{w}/mine"], 2, r"--out .*mine is a folder; name a file",
     "mine"),
    ("existing output", "densify --out D --rrd D",
     ["densify", "{bag}", "--out", "{w}/D", "--rrd", "{w}/D"], 2,
     r"--rrd .*D and --out .* same path", "nothing"),
    ("existing output", "project BAGDIR --out BAGDIR",
     ["project", "{bag}", "--out", "{bag}"], 2, r"--out .*wall is the input", "bag"),
    ("existing output", "project --out inside the input bag folder",
     ["project", "{bag}", "--out", "{bag}/frames"], 2, r"inside the input", "bag"),
    ("existing output", "project into the user's folder with --overwrite",
     ["project", "{bag}", "--set", "fusion.fuse=static", "--out", "{w}/mine", "--overwrite"], 0, None,
     "replaced"),
    ("paths", "project --out a non-UTF-8 name (was SIGSEGV in cv2.imwrite)",
     ["project", "{bag}", "--set", "fusion.fuse=static", "--out", "{w}/" + ODD], 0, None, "odd"),
    ("paths", "project --out a name with spaces",
     ["project", "{bag}", "--set", "fusion.fuse=static", "--out", "{w}/my frames"], 0, None, "spaces"),
    ("paths", "densify --rrd a non-UTF-8 name (Rerun takes UTF-8 only)",
     ["densify", "{bag}", "--out", "{w}/d", "--rrd", "{w}/" + ODD + ".rrd"], 2,
     r"--rrd .*UTF-8 paths only", "nothing"),
    ("paths", "project --out under /proc",
     ["project", "{bag}", "--out", "/proc/frames"], 2, r"cannot write in /proc", "nothing"),
    ("paths", "project --out naming an existing file",
     ["project", "{bag}", "--out", "{w}/note.txt"], 2, r"note.txt is a file; name a folder",
     "note"),
    ("paths", "project --out below a file",
     ["project", "{bag}", "--out", "{w}/note.txt/frames"], 2, r"note.txt is not a folder", "note"),
    ("paths", "info --json under /proc",
     ["info", "{bag}", "--json", "/proc/info.json"], 2, r"--json .*cannot write in /proc",
     "nothing"),
    ("paths", "loops --rrd under /proc (--out was written before the failure)",
     ["loops", "{bag}", "--out", "{w}/loops", "--rrd", "/proc/loops.rrd"], 2,
     r"--rrd .*cannot write in /proc", "nothing"),
    ("paths", "simulate --rrd under /proc (--out was written before the failure)",
     ["simulate", "--scene", "atrium_a", "--set", "duration=1", "--out", "{w}/sim",
      "--rrd", "/proc/sim.rrd"], 2, r"--rrd .*cannot write in /proc", "nothing"),
    ("litter", "dataset build --from-bags of a bag without a stationary span",
     ["dataset", "build", "--from-bags", "{bag}", "--out", "{w}/ds", "--no-progress"], 2,
     r"only 8 non-empty sweeps|no stationary span", "nothing"),
    ("options", "loops with 0 sweeps a keyframe (was --sweeps 0: IndexError after 13 s)",
     ["loops", "{bag}", "--out", "{w}/loops", "--set", "keyframes.sweeps=0"], 2,
     r"'keyframes.sweeps': 0 is out of range \(must be >= 1\)", "nothing"),
    ("options", "loops --gt a binary file (UnicodeDecodeError)",
     ["loops", "{bag}", "--out", "{w}/loops", "--gt", "{gt_binary}"], 2,
     r"binary data, not a TUM trajectory", "nothing"),
    ("options", "project --max-frames 0 (wrote one frame)",
     ["project", "{bag}", "--out", "{w}/p", "--max-frames", "0"], 2,
     r"--max-frames: 0 is below 1", "nothing"),
    ("options", "project --max-frames -1",
     ["project", "{bag}", "--out", "{w}/p", "--max-frames", "-1"], 2,
     r"--max-frames: -1 is below 1", "nothing"),
    ("options", "dataset build with still -1 -1 -1 (was --still -1 -1 -1)",
     ["dataset", "build", "--from-bags", "{bag}", "--out", "{w}/ds", "--set", "still=[-1,-1,-1]"],
     2, r"'still': -1 is out of range \(must be > 0\)", "nothing"),
    ("options", "project with pitch nan (was --pitch nan: all-zero views)",
     ["project", "{bag}", "--mode", "views", "--out", "{w}/p", "--set", "pitch=nan"], 2,
     r"'pitch': nan is not a finite number", "nothing"),
    ("options", "project with pitch 120",
     ["project", "{bag}", "--mode", "views", "--out", "{w}/p", "--set", "pitch=120"], 2,
     r"'pitch': 120 is out of range \(must be >= -89 and <= 89\)", "nothing"),
    ("options", "project --stride 0",
     ["project", "{bag}", "--out", "{w}/p", "--stride", "0"], 2,
     r"--stride: 0 is below 1", "nothing"),
    ("options", "project --fuse static on empty sweeps (16 all-zero frames, exit 0)",
     ["project", "{empty}", "--set", "fusion.fuse=static", "--out", "{w}/p"], 2,
     r"no points", "nothing"),
    ("weights", "loops --weights the lane model (fell back to IP-basic, exit 0)",
     ["loops", "{bag}", "--out", "{w}/loops", "--weights", "{W}/lanes_laneatt.pt"], 2,
     r"lanes_laneatt.pt.*not a densifier", "nothing"),
    ("weights", "loops --weights random bytes (fell back to IP-basic, exit 0)",
     ["loops", "{bag}", "--out", "{w}/loops", "--weights", "{weights_random}"], 2,
     r"random.pt.*not a", "nothing"),
    ("weights", "lanes --densifier panorama weights (taken as views weights)",
     ["lanes", "{bag}", "--out", "{w}/lanes", "--densifier", "{W}/densifier_pano.pt"], 2,
     r"densifier_pano.pt.*'pano'.*views", "nothing"),
]


SHOWN = {"bag": "BAG", "empty": "EMPTY", "w": "DIR", "W": "weights",
         "weights_random": "random.pt", "gt_binary": "gt.tum"}


def _argv(argv, subs):
    return [re.sub(r"\{(\w+)\}", lambda m: subs[m.group(1)], a) for a in argv]


def _real(ctx, work):
    return {**{k: str(v) for k, v in ctx.items()}, "w": str(work), "W": str(WEIGHTS)}


def _shown(text: str, ctx, work) -> str:
    """A message with the case's paths as placeholders (the table names no machine path)."""
    for k, v in sorted(_real(ctx, work).items(), key=lambda kv: -len(kv[1])):
        text = text.replace(v, SHOWN[k])
    return text.replace(ODD, "caf\\xe9")


KEPT = {"mine": "the user's folder and its file, unchanged", "note": "the user's file, unchanged",
        "bag": "the input bag, unchanged", "nothing": "nothing written, no temporary",
        "replaced": "the new frames, replacing the folder once complete",
        "odd": "the frames, under the non-UTF-8 name", "spaces": "the frames, under that name"}


def _run(argv, ctx, work, capfd, own_process=False):
    """(exit status, stderr) of one command: through ``main`` here, or in a process of its own
    (a case that once crashed the interpreter)."""
    args = _argv(argv, _real(ctx, work))
    if own_process:
        env = {**os.environ, "PYTHONPATH": str(ROOT), "TQDM_DISABLE": "1"}
        r = subprocess.run([sys.executable, "-m", "superlidar.cli", *args], cwd=ROOT, env=env,
                           capture_output=True, timeout=300)
        return r.returncode, r.stderr.decode("utf-8", "backslashreplace")
    capfd.readouterr()
    try:
        code = main(args)
    except SystemExit as exc:    # argparse's own exit
        code = exc.code
    return code, capfd.readouterr().err


def _check_kept(kept, ctx, work, before):
    assert tree(ctx["bag"]) == before["bag"]
    if kept in ("mine", "note", "nothing", "bag"):
        assert tree(work / "mine") == before["mine"] and tree(work / "note.txt") == before["note"]
        assert sorted(p.name for p in work.iterdir()) == ["mine", "note.txt"]
    elif kept == "replaced":
        assert sorted(p.name for p in (work / "mine").glob("*.npz"))[0] == "frame_000004.npz"
    elif kept == "odd":
        assert any((work / ODD).glob("*.png")) and any((work / ODD).glob("*.npz"))
    elif kept == "spaces":
        assert any((work / "my frames").glob("*.npz"))
    leftovers = [p for p in work.rglob("*") if ".sl" in p.name and p.name.startswith(".")]
    assert leftovers == []


ROWS: dict = {}


@pytest.mark.parametrize("case", CASES, ids=[c[1] for c in CASES])
def test_bad_input(case, ctx, work, capfd):
    cls, what, argv, code, words, kept = case
    before = {"bag": tree(ctx["bag"]), "mine": tree(work / "mine"), "note": tree(work / "note.txt")}
    got, err = _run(argv, ctx, work, capfd, own_process="SIGSEGV" in what)
    # progress bars of a tqdm imported before main() could switch them off are not messages
    lines = [ln for ln in err.strip().splitlines() if not re.search(r"\[\d\d:\d\d", ln)]
    assert got == code, err[-2000:]
    if code == 2:
        assert len(lines) == 1 and lines[0].startswith("superlidar: error: "), err[-2000:]
        assert re.search(words, lines[0]), lines[0]
    _check_kept(kept, ctx, work, before)
    cmd = " ".join(_argv(argv, SHOWN)).replace(ODD, "caf\\xe9")
    ROWS[what] = (cls, what, cmd, got, _shown(lines[0], ctx, work) if code == 2 else "", KEPT[kept])


def table(rows) -> str:
    out = ["# Bad inputs and what they get", "",
           "Each row is a case of `tests/test_bad_inputs.py` (issue 41), run through the entry "
           "point of `superlidar`; `SUPERLIDAR_WRITE_DOCS=1 python -m pytest tests/test_bad_inputs.py` "
           "rewrites this table and the normal run checks it is current. `BAG` is a small ROS2 bag, "
           "`EMPTY` one whose sweeps hold no point, `DIR` the folder the command runs in, holding "
           "`mine/` (a folder of the user's) and `note.txt`. Every refusal comes before any work "
           "and leaves no temporary. The point-file, projection and JSON cases are library calls: "
           "`tests/test_outputs.py` and `tests/test_properties.py`; killed runs: "
           "`tests/test_faults.py`."]
    cls = None
    for c, what, cmd, code, msg, kept in rows:
        if c != cls:
            out += ["", f"## {c}", "", "| tried | command | exit | message | kept |",
                    "|---|---|---|---|---|"]
            cls = c
        msg = msg.replace("|", "\\|")
        out.append(f"| {what} | `superlidar {cmd}` | {code} | {f'`` {msg} ``' if msg else '(works)'} "
                   f"| {kept} |")
    return "\n".join(out) + "\n"


def test_docs_table_is_current():
    if len(ROWS) < len(CASES):
        pytest.skip("needs every case of this file in the same run")
    text = table([ROWS[c[1]] for c in CASES])
    if os.environ.get("SUPERLIDAR_WRITE_DOCS"):
        DOC.write_text(text)
    assert DOC.is_file() and DOC.read_text() == text, \
        "docs/bad-inputs.md is stale: rerun with SUPERLIDAR_WRITE_DOCS=1"
