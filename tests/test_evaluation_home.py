"""Evaluation in one home: the speed benchmarks (``evaluation/speed/``) and the scripts behind the
tables (``evaluation/``) each run as ``python -m`` with ``--help``, and every such command a
document or docstring names is one of them."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
SCRIPTS = sorted([f"evaluation.speed.{p.stem}" for p in (ROOT / "evaluation" / "speed").glob("*.py")
                  if p.stem != "__init__"]
                 + [f"evaluation.{n}" for n in ("gt_repeatability", "lanes_postprocess", "motion_cost",
                                                 "window_error", "loops_real", "tilt")])


def documents() -> list[Path]:
    out = [ROOT / n for n in ("README.md", "EVALUATION.md", "BENCHMARKS.md", "CHANGELOG.md")]
    out += sorted((ROOT / "docs").glob("*.md")) + sorted((ROOT / "weights").glob("*.md"))
    for pkg in ("superlidar", "densifier", "apps", "evaluation"):
        out += sorted((ROOT / pkg).rglob("*.py"))
    return out


def test_the_speed_benchmarks_are_found():
    assert {"evaluation.speed.core", "evaluation.speed.densifier", "evaluation.speed.lanes",
            "evaluation.speed.loops", "evaluation.speed.raycast", "evaluation.speed.dataset"} <= set(SCRIPTS)


@pytest.mark.parametrize("module", SCRIPTS)
def test_each_script_runs_with_help(module):
    r = subprocess.run([sys.executable, "-m", module, "--help"], cwd=ROOT, capture_output=True,
                       text=True, timeout=300)
    assert r.returncode == 0, r.stderr
    assert r.stdout.startswith(f"usage: python -m {module} ") and "--help" in r.stdout


def test_every_named_evaluation_command_exists():
    named, stale = set(), []
    for path in documents():
        text = path.read_text()
        named |= set(re.findall(r"python -m (evaluation(?:\.\w+)+)(?![.\w])", text))
        if re.search(r"python benchmarks/", text):
            stale.append(path.relative_to(ROOT).as_posix())
    assert not stale, f"`python benchmarks/...` named in {stale}"
    missing = [m for m in sorted(named) if not (ROOT / (m.replace(".", "/") + ".py")).is_file()]
    assert not missing, f"no such module: {missing}"
    assert {"evaluation.speed.densifier", "evaluation.motion_cost"} <= named   # the README's rows
