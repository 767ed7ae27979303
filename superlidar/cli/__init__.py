"""`superlidar <command>`: one entry point for every job; the command layer.

This package is the top layer: every argparse parser and every command's ``run`` live here, one
module per command family (``superlidar/cli/bench.py`` holds ``bench densify`` ... ``bench
lanes``), and nothing below imports it. A command ``"family word"`` (or ``"word"``) is the pair
``add_<word>_arguments(parser)`` and ``run_<word>(args) -> int | None`` in its family's module;
the first paragraph of ``run_<word>``'s docstring is the command's ``--help`` description. Only
the chosen command's module is imported, so ``superlidar --help`` and light commands start fast
and never load torch.

Bad input anywhere (an option argparse refuses too) ends as one line on stderr and exit status 2
(:class:`InputError`); every command's outputs are checked against the one output policy
(:mod:`superlidar.cli.checks`) after parsing, before its ``run`` does any work.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys
from pathlib import Path

from superlidar.cli.checks import check_args
from superlidar.errors import InputError

# command words -> (module, one-line help). Two-word commands ("train densifier") are groups.
COMMANDS: dict[str, tuple[str, str]] = {
    "demo": ("superlidar.cli.demo", "run the whole chain on a built-in simulated drive"),
    "info": ("superlidar.cli.info", "topics, message types, counts and points per sweep of a bag"),
    "project": ("superlidar.cli.project", "fuse sweeps of a bag and project them to images"),
    "simulate": ("superlidar.cli.simulate", "simulate a MID-360 drive into a real ROS bag"),
    "dataset build": ("superlidar.cli.dataset", "build the Super LiDAR Intensity dataset"),
    "dataset lanes": ("superlidar.cli.dataset", "build the lane dataset (1,300/300/200 front views)"),
    "calibrate": ("superlidar.cli.calibrate", "fit the intensity model (Eq. 6-8) from a bag"),
    "train densifier": ("superlidar.cli.train", "train the U-Net + AFM + DCM densifier"),
    "train lanes": ("superlidar.cli.train", "train the LaneATT-style lane detector"),
    "train vocabulary": ("superlidar.cli.train", "train the ORB vocabulary of the loop closure"),
    "quantize lanes": ("superlidar.cli.quantize", "int8 calibration of the lane model's backbone"),
    "quantize densifier": ("superlidar.cli.quantize", "int8 calibration of the densifier (views or panorama)"),
    "densify": ("superlidar.cli.densify", "stream a bag through odometry fusion and the densifier"),
    "export-onnx": ("superlidar.cli.export", "export the densifier to ONNX"),
    "loops": ("superlidar.cli.loops", "loop closure on a bag (or a day and a night bag)"),
    "lanes": ("superlidar.cli.lanes", "lane detection on a drive bag"),
    "bench densify": ("superlidar.cli.bench", "Table I: densification methods compared"),
    "bench frames": ("superlidar.cli.bench", "1/5/10-sweep inputs compared"),
    "bench motion": ("superlidar.cli.bench", "odometry-fused input in motion vs exact ground truth"),
    "bench real": ("superlidar.cli.bench", "leave-points-out test on real Livox frames"),
    "bench loops": ("superlidar.cli.bench", "the paper's loop-closure experiment on the simulator"),
    "bench lanes": ("superlidar.cli.bench", "the paper's lane table per scenario"),
    "bench all": ("superlidar.cli.bench", "every table on fresh seeds, each target judged: one page"),
}


def _top_help() -> str:
    lines = ["usage: superlidar <command> [options]   (superlidar <command> --help for its options)",
             "", "Dense, calibrated intensity images from a Livox MID-360, and what they enable.",
             "", "commands:"]
    width = max(len(k) for k in COMMANDS)
    lines += [f"  {name:<{width}}  {help_}" for name, (_, help_) in COMMANDS.items()]
    return "\n".join(lines)


def _find_command(argv: list[str]) -> tuple[str, list[str]]:
    if len(argv) >= 2 and f"{argv[0]} {argv[1]}" in COMMANDS:
        return f"{argv[0]} {argv[1]}", argv[2:]
    if argv and argv[0] in COMMANDS:
        return argv[0], argv[1:]
    if argv and any(k.startswith(argv[0] + " ") for k in COMMANDS):
        subs = sorted(k.split(" ", 1)[1] for k in COMMANDS if k.startswith(argv[0] + " "))
        what = f"unknown '{argv[0]} {argv[1]}'" if len(argv) > 1 and not argv[1].startswith("-") \
            else f"'{argv[0]}' needs one of"
        raise InputError(f"{what}: {', '.join(subs)}" if "needs" in what
                         else f"{what}; choose one of: {', '.join(subs)}")
    raise InputError(f"unknown command '{argv[0]}'; run 'superlidar --help' for the list")


class HelpFormatter(argparse.ArgumentDefaultsHelpFormatter):
    """``--help`` with each option's default appended once: not where the help text already
    names it, and not for flags (False) or options without one (None)."""

    def _get_help_string(self, action):
        text = action.help or ""
        if "default" in text.lower() or action.default in (None, False, argparse.SUPPRESS):
            return text
        return super()._get_help_string(action)

    def _fill_text(self, text, width, indent):
        if isinstance(text, _Verbatim):
            return "".join(indent + line for line in text.splitlines(keepends=True))
        return super()._fill_text(text, width, indent)


# -- configs: a command's knobs ------------------------------------------------------------------
# A command whose module maps its word to a typed config (``CONFIGS = {"lanes": LanesConfig}``)
# takes ``--config FILE`` and ``--set KEY=VALUE``; its ``run`` finds the resolved config in
# ``args.config``, and ``--help`` lists every key with its default.

CONFIG_DIR = Path(__file__).resolve().parents[2] / "configs"


class _Verbatim(str):
    """Help text printed as written (the config listing in the epilog)."""


def _word(name: str) -> str:
    return name.split()[-1].replace("-", "_")


def config_class(name: str):
    """The typed config class of command ``name``, or None where it has no knobs."""
    module = importlib.import_module(COMMANDS[name][0])
    return getattr(module, "CONFIGS", {}).get(_word(name))


def shipped_config(name: str) -> Path:
    """``configs/<command>.yaml``: the file form of a command's config with its defaults."""
    return CONFIG_DIR / (name.replace(" ", "_").replace("-", "_") + ".yaml")


def shipped_text(name: str) -> str:
    """What ``configs/<command>.yaml`` holds: a header and every key at its default."""
    from superlidar.config import dump

    extra = ("\ndetect.thresholds: from configs/loop_thresholds.yaml, chosen on val drives by\n"
             "python -m evaluation.loop_thresholds (the command in its header)"
             if name in ("loops", "bench loops") else "")
    return dump(config_class(name)(),
                f"superlidar {name}: the defaults of its config. --config FILE reads a file like\n"
                "this one (which may set only some keys); --set KEY=VALUE changes one key.\n"
                "Written from the code: python -c 'import superlidar.cli as c; c.write_shipped_configs()'"
                + extra)


def write_shipped_configs() -> list[Path]:
    """(Re)write ``configs/`` from the config classes' defaults; returns the files."""
    from superlidar.io.atomic import write_text

    names = [n for n in COMMANDS if config_class(n) is not None]
    for name in names:
        write_text(shipped_config(name), shipped_text(name))
    return [shipped_config(n) for n in names]


def add_config_arguments(parser: argparse.ArgumentParser, name: str, cls) -> None:
    """``--config FILE`` and ``--set KEY=VALUE``; the epilog lists the keys and defaults."""
    from superlidar.config import describe

    parser.add_argument("--config", dest="config_file", metavar="FILE", default=None,
                        help=f"YAML config: keys it leaves out keep the defaults below "
                             f"(configs/{shipped_config(name).name} holds them all)")
    key, value = _example(cls())
    parser.add_argument("--set", dest="overrides", action="append", default=None,
                        metavar="KEY=VALUE",
                        help=f"set one config key, after --config (repeatable; nested keys dotted, "
                             f"values in YAML: --set {key}={value})")
    parser.epilog = _Verbatim(f"config keys and their defaults (--config FILE, --set KEY=VALUE):\n"
                              f"{describe(cls())}")


def _example(cfg, prefix: str = "") -> tuple[str, str]:
    """The first key of ``cfg`` that holds a nested config's value (else its first), dotted."""
    import dataclasses

    from superlidar.config import describe

    nested = [f for f in dataclasses.fields(cfg) if dataclasses.is_dataclass(getattr(cfg, f.name))]
    first = describe(getattr(cfg, nested[0].name) if nested else cfg).splitlines()[0]
    key, value = first.strip().split(" = ", 1)
    return (f"{nested[0].name}.{key}" if nested else key), value.split("  ")[0]


def _config_of(cls, rest: list[str]):
    """The config ``rest`` asks for (defaults, ``--config``, ``--set``), resolved before the
    other options are checked, so that a bad key fails first and alone."""
    from superlidar.config import resolve

    pre = argparse.ArgumentParser(add_help=False, allow_abbrev=False)
    pre.add_argument("--config", dest="config_file", default=None)
    pre.add_argument("--set", dest="overrides", action="append", default=None)
    known, _ = pre.parse_known_args(rest)
    return resolve(cls, known.config_file, known.overrides)


class Parser(argparse.ArgumentParser):
    """argparse with its errors as :class:`InputError`: one line, exit status 2, like every
    other bad input."""

    def error(self, message: str):
        raise InputError(f"{message} (see {self.prog} --help)")


def build_parser(name: str):
    """``(parser, run)`` of command ``name``."""
    module_name, help_ = COMMANDS[name]
    module = importlib.import_module(module_name)
    word = _word(name)
    run = getattr(module, f"run_{word}")
    parser = Parser(
        prog=f"superlidar {name}", description=(run.__doc__ or help_).strip().split("\n\n")[0],
        formatter_class=HelpFormatter)
    getattr(module, f"add_{word}_arguments")(parser)
    cls = getattr(module, "CONFIGS", {}).get(word)
    if cls is not None:
        add_config_arguments(parser, name, cls)
    return parser, run


def parse_args(name: str, argv: list[str]):
    """``(args, run)`` of command ``name`` given ``argv``; ``args.config`` holds its resolved
    config (checked before the other options, so that a bad key fails first and alone)."""
    parser, run = build_parser(name)
    cls = config_class(name)
    config = None
    if cls is not None and not {"-h", "--help"} & set(argv):
        config = _config_of(cls, argv)
    args = parser.parse_args(argv)
    if cls is not None:
        args.config = config
    return args, run


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if hasattr(sys.stdout, "reconfigure"):   # a non-UTF-8 path prints as the bytes it is
        sys.stdout.reconfigure(errors="surrogateescape")
    if not sys.stderr.isatty():
        # progress bars are for people at a terminal; logs and pipes get only the results
        os.environ.setdefault("TQDM_DISABLE", "1")
    if not argv or argv[0] in ("-h", "--help"):
        print(_top_help())
        return 0
    try:
        name, rest = _find_command(argv)
        args, run = parse_args(name, rest)
        check_args(args)          # every output refused or cleared before any work
        code = run(args)
        return int(code or 0)
    except InputError as exc:
        print(f"superlidar: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print("superlidar: interrupted", file=sys.stderr)
        return 130
    except BrokenPipeError:
        os.dup2(os.open(os.devnull, os.O_WRONLY), sys.stdout.fileno())
        return 1

