"""Option groups that several commands share: precision, the world seed (knobs are configs)."""

from __future__ import annotations

import argparse

from superlidar.precision import PRECISIONS, PRECISIONS_INT8


def add_world_seed(p: argparse.ArgumentParser, what: str) -> None:
    """``--seed S``: fresh scene layouts of world S (:func:`superlidar.sim.scenes.make_world`) and
    ``what`` drawn from S; without it the fixed scenes, as before worlds existed."""
    p.add_argument("--seed", type=int, default=None, metavar="S",
                   help=f"fresh worlds: new layouts of the scenes (world S) and {what} drawn "
                        f"from S (default: the fixed scenes and seed 0)")


def seed_and_world(seed: int | None) -> tuple[int, int | None]:
    """``(seed, world)`` of a ``--seed`` option: ``(0, None)`` when not given, else ``(S, S)``."""
    return (0, None) if seed is None else (int(seed), int(seed))


def add_precision_argument(parser, int8_help: str | None = None) -> None:
    """The ``--precision`` option of a command that runs a network; ``int8_help``: the command
    also offers int8 (:data:`PRECISIONS_INT8`), described by this help."""
    if int8_help:
        parser.add_argument("--precision", choices=PRECISIONS_INT8, default="auto", help=int8_help)
        return
    parser.add_argument("--precision", choices=PRECISIONS, default="auto",
                        help="auto: bf16 autocast where the device multiplies bf16 natively (AMX, "
                             "AVX512-BF16, a recent GPU), else fp32 (emulated bf16 is several times "
                             "slower)")


LANE_PRECISION_HELP = ("auto: bf16 autocast where the CPU multiplies bf16 natively (AMX, AVX512-BF16), "
                       "else int8 where the lane weights have a calibration beside them (<weights "
                       "stem>.int8.pt; the views densifier's inner blocks too, where calibrated), "
                       "else fp32")
