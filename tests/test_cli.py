"""Every command answers --help with its defaults, and the dispatcher's errors are one line, exit 2."""

import subprocess
import sys

import pytest

from superlidar.cli import COMMANDS, main


@pytest.mark.parametrize("name", sorted(COMMANDS))
def test_every_command_has_help(name, capsys):
    with pytest.raises(SystemExit) as exc:
        main(name.split() + ["--help"])
    assert exc.value.code == 0
    text = capsys.readouterr().out
    assert text.startswith(f"usage: superlidar {name}")
    assert "default" in text or name == "demo"


def test_top_level_help_lists_every_command(capsys):
    assert main(["--help"]) == 0
    text = capsys.readouterr().out
    assert all(name in text for name in COMMANDS)


@pytest.mark.parametrize("argv,needle", [(["bench"], "needs one of"), (["bench", "nope"], "unknown"),
                                         (["train", "x"], "unknown"), (["nope"], "unknown command")])
def test_dispatcher_errors(argv, needle):
    r = subprocess.run([sys.executable, "-m", "superlidar.cli", *argv], capture_output=True, text=True)
    assert r.returncode == 2
    assert r.stderr.count("\n") == 1 and needle in r.stderr
