"""Every command: a few flags that point it at data and outputs, its knobs in a typed config with a
shipped file form (configs/), ``--config FILE`` / ``--set KEY=VALUE``, the defaults in ``--help``."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import pytest

from superlidar.cli import COMMANDS, build_parser, config_class, main, shipped_config, shipped_text
from superlidar.config import load, override, save

REPO = Path(__file__).resolve().parents[1]
MAX_FLAGS = 12
NOT_COUNTED = {"-h", "--help", "--config", "--set"}


def flags(name: str) -> list[str]:
    parser, _ = build_parser(name)
    return [a.option_strings[-1] for a in parser._actions
            if a.option_strings and not set(a.option_strings) & NOT_COUNTED]


@pytest.mark.parametrize("name", list(COMMANDS))
def test_each_command_has_at_most_12_flags(name):
    got = flags(name)
    assert len(got) <= MAX_FLAGS, f"superlidar {name}: {len(got)} flags: {' '.join(got)}"


CONFIGURED = [n for n in COMMANDS if config_class(n) is not None]


def test_the_big_commands_have_configs():
    for name in ("train densifier", "bench lanes", "train lanes", "lanes", "loops"):
        assert name in CONFIGURED


@pytest.mark.parametrize("name", CONFIGURED)
def test_shipped_config_is_the_defaults(name):
    cls = config_class(name)
    path = shipped_config(name)
    assert path.is_file(), f"{path} missing (superlidar.cli.write_shipped_configs() writes it)"
    assert load(path, cls) == cls()
    assert path.read_text() == shipped_text(name), f"{path} differs from {cls.__name__}'s defaults"


@pytest.mark.parametrize("name", CONFIGURED)
def test_help_lists_every_config_key_with_its_default(name, capsys):
    with pytest.raises(SystemExit):
        main(name.split() + ["--help"])
    text = capsys.readouterr().out
    assert "--config FILE" in text and "--set KEY=VALUE" in text
    cfg = config_class(name)()

    def keys(c, prefix=""):
        for f in dataclasses.fields(c):
            v = getattr(c, f.name)
            if dataclasses.is_dataclass(v):
                yield from keys(v, prefix + f.name + ".")
            else:
                yield prefix + f.name
    for key in keys(cfg):
        assert f"  {key} = " in text, f"superlidar {name} --help: no line for {key}"


@pytest.mark.parametrize("name", CONFIGURED)
def test_config_round_trip(name, tmp_path):
    """load, override, save, load gives the same object, for every command's config."""
    cls = config_class(name)
    cfg = load(shipped_config(name), cls)
    first = dataclasses.fields(cfg)[0]
    value = getattr(cfg, first.name)
    if isinstance(value, bool):
        item = f"{first.name}={'false' if value else 'true'}"
    elif isinstance(value, (int, float)) and value is not None:
        item = f"{first.name}={value + 1}"
    else:
        item = None
    if item:
        cfg = override(cfg, [item])
        assert cfg != cls()
    save(cfg, tmp_path / "c.yaml")
    assert load(tmp_path / "c.yaml", cls) == cfg


@pytest.mark.parametrize("name", CONFIGURED)
def test_bad_key_or_value_is_one_line_exit_2(name, capsys):
    assert main(name.split() + ["--set", "no_such_knob=1"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("superlidar: error: ") and "'no_such_knob'" in err
    assert err.count("\n") == 1
