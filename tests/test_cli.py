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
    assert "default" in text or name in ("demo", "info")     # these have no option with a default
    # a default is named once per option: never "(default: None)" nor twice for one option
    assert "(default: None)" not in text and "(default: False)" not in text
    for block in text.split("\n  -")[1:]:
        assert block.count("(default:") <= 1, block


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


def test_prefetched_keeps_order_passes_errors_and_stops_early():
    """The background-thread iterator yields what the iterable yields, in order; an exception in
    the iterable reaches the consumer; breaking off stops the thread."""
    import threading

    from superlidar.fusion import prefetched

    assert list(prefetched(iter(range(50)), depth=3)) == list(range(50))

    def failing():
        yield 1
        raise ValueError("bad sweep")

    got = []
    with pytest.raises(ValueError, match="bad sweep"):
        for x in prefetched(failing()):
            got.append(x)
    assert got == [1]
    produced = []

    def endless():
        k = 0
        while True:
            produced.append(k)
            yield k
            k += 1

    it = prefetched(endless(), depth=2)
    assert [next(it) for _ in range(3)] == [0, 1, 2]
    it.close()
    n = len(produced)
    assert not any(t.name == "prefetch" and t.is_alive() for t in threading.enumerate())
    assert len(produced) == n and n <= 3 + 2 + 1             # at most depth (+1 in hand) ahead
