"""Option groups that several commands share: precision (the knobs are configs: superlidar.config)."""

from __future__ import annotations

import argparse

from superlidar.precision import PRECISIONS, PRECISIONS_INT8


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
