"""What every command checks before it works: option values at parse time, outputs right after.

* ``type=`` helpers (:func:`positive_int`, :func:`finite_float`, :func:`float_in`, ...): a bad
  value (``--max-frames 0``, ``--pitch nan``) is refused by argparse itself, one line, exit 2.
* :func:`add_output` declares an output option (``--out``, ``--rrd``, ``--json``, ...) with its
  kind, :func:`add_inputs` the options that name what the command reads, and
  :func:`add_overwrite` the ``--overwrite`` flag; :func:`check_args` (called by
  :func:`superlidar.cli.main` after parsing, before ``run``) hands them all to the one output
  policy, :func:`superlidar.io.atomic.check_outputs`.
"""

from __future__ import annotations

import argparse
import math
from collections.abc import Callable

from superlidar.io.atomic import KINDS, check_outputs

# --------------------------------------------------------------------------- option values


def _number(text: str, kind, what: str):
    try:
        v = kind(text)
    except (TypeError, ValueError):
        raise argparse.ArgumentTypeError(f"{text!r} is not {what}") from None
    if isinstance(v, float) and not math.isfinite(v):
        raise argparse.ArgumentTypeError(f"{text!r} is not a finite number")
    return v


def int_at_least(low: int) -> Callable[[str], int]:
    """``type=`` for a whole number >= ``low``."""
    def check(text: str) -> int:
        v = _number(text, int, "a whole number")
        if v < low:
            raise argparse.ArgumentTypeError(f"{v} is below {low}")
        return v
    check.__name__ = "whole number"
    return check


positive_int = int_at_least(1)
nonneg_int = int_at_least(0)


def finite_float(text: str) -> float:
    """``type=`` for a finite number (no nan, no inf)."""
    return _number(text, float, "a number")


def float_in(low: float | None = None, high: float | None = None, *, low_open: bool = False,
             high_open: bool = False) -> Callable[[str], float]:
    """``type=`` for a finite number within ``[low, high]`` (``*_open``: that bound excluded)."""
    def check(text: str) -> float:
        v = finite_float(text)
        if low is not None and (v < low or (low_open and v == low)):
            raise argparse.ArgumentTypeError(f"{v:g} is {'at or ' if low_open else ''}below {low:g}")
        if high is not None and (v > high or (high_open and v == high)):
            raise argparse.ArgumentTypeError(f"{v:g} is {'at or ' if high_open else ''}above {high:g}")
        return v
    check.__name__ = "number"
    return check


PITCH = float_in(-89.0, 89.0)
"""A sensor mount's pitch in degrees (the virtual cameras tilt by it)."""

positive_float = float_in(0.0, low_open=True)
nonneg_float = float_in(0.0)
fraction = float_in(0.0, 1.0)


# --------------------------------------------------------------------------- outputs

def _append(p: argparse.ArgumentParser, key: str, item) -> None:
    p.set_defaults(**{key: [*(p.get_default(key) or []), item]})


def add_output(p: argparse.ArgumentParser, *flags: str, kind: str | Callable = "file",
               **kwargs) -> argparse.Action:
    """``p.add_argument(*flags, **kwargs)`` for an output; ``kind`` (one of
    :data:`~superlidar.io.atomic.KINDS`, or a function of the parsed args giving one) says what
    is written there. Adds ``--overwrite`` to ``p`` once (not for a folder a rerun resumes)."""
    if isinstance(kind, str) and kind not in KINDS:
        raise ValueError(f"kind must be one of {KINDS}")
    action = p.add_argument(*flags, **kwargs)
    _append(p, "_outputs", (action.dest, action.option_strings[0] if action.option_strings
                            else action.dest, kind))
    if kind != "resume":
        add_overwrite(p)
    return action


def add_derived_outputs(p: argparse.ArgumentParser, fn: Callable) -> None:
    """Outputs a command writes beside the named ones: ``fn(args) -> {label: (path, kind)}``."""
    _append(p, "_derived_outputs", fn)


def add_inputs(p: argparse.ArgumentParser, *dests: str) -> None:
    """Name the options (dests) that hold paths the command reads (or a function of the parsed
    args giving those paths)."""
    for d in dests:
        _append(p, "_inputs", d)


def add_overwrite(p: argparse.ArgumentParser) -> None:
    if p.get_default("_has_overwrite"):
        return
    p.add_argument("--overwrite", action="store_true",
                   help="replace outputs that exist (each is kept until its replacement is "
                        "complete)")
    p.set_defaults(_has_overwrite=True)


def _paths(value) -> list:
    if value is None:
        return []
    return list(value) if isinstance(value, (list, tuple)) else [value]


def command_outputs(args) -> dict:
    """``{option: (path, kind)}`` of every output of the parsed ``args``."""
    out = {}
    for dest, flag, kind in getattr(args, "_outputs", None) or []:
        out[flag] = (getattr(args, dest), kind(args) if callable(kind) else kind)
    for fn in getattr(args, "_derived_outputs", None) or []:
        out.update(fn(args))
    return out


def check_args(args) -> None:
    """Refuse bad outputs of the parsed ``args`` before any work (InputError, one line)."""
    inputs = [p for d in getattr(args, "_inputs", None) or []
              for p in _paths(d(args) if callable(d) else getattr(args, d))]
    check_outputs(command_outputs(args), inputs, overwrite=bool(getattr(args, "overwrite", False)))
