"""Option groups that several commands share: fusion, precision, lane decoding."""

from __future__ import annotations

import argparse

from superlidar.odometry import STEADY_HISTORY, VERTICAL_HISTORY
from superlidar.precision import PRECISIONS, PRECISIONS_INT8


FUSE_HELP = ("auto (the default): imu where the bag has one IMU topic (or --imu-topic names it), "
             "else odometry; odometry: whole sweeps moved by their KISS-ICP poses (Eq. 4); imu: "
             "every point moved by the pose at its own time, the rotation from the IMU's gyro "
             "(its axes the LiDAR's, as on the MID-360) and the translation from KISS-ICP, "
             "refit (--steady) with the height from the accelerometer where the IMU has one")


def add_fuse_arguments(p: argparse.ArgumentParser, static: bool = False) -> None:
    """``--fuse`` (auto | odometry | imu [| static]), ``--imu-topic``, ``--steady`` and
    ``--vertical``."""
    choices = ["auto", "odometry", "imu"] + (["static"] if static else [])
    p.add_argument("--fuse", choices=choices, default="auto",
                   help=FUSE_HELP + ("; static: merge as recorded" if static else ""))
    p.add_argument("--imu-topic", default=None, help="IMU topic for the imu fusion (default: the only one)")
    p.add_argument("--steady", type=int, default=STEADY_HISTORY, metavar="N",
                   help="imu fusion: KISS-ICP's positions over the last N sweeps refit to one "
                        "velocity in the sensor's frame (a vehicle driving on, turning as the gyro "
                        "says), the height from the accelerometer; 0: KISS-ICP's own positions)")
    p.add_argument("--vertical", type=int, default=VERTICAL_HISTORY, metavar="N",
                   help="imu fusion with --steady: the height from the IMU's accelerometer, fit to "
                        "KISS-ICP's over the last N sweeps (0: the steady refit's own height)")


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
def add_decoding_arguments(p: argparse.ArgumentParser) -> None:
    """``--nms`` and ``--far-end``: how the lane model's outputs become lanes."""
    from apps.lanes.replay import PIPELINE_FAR_END, PIPELINE_NMS

    p.add_argument("--nms", type=float, default=PIPELINE_NMS,
                   help="non-maximum suppression threshold: mean lane distance in px at 640 wide")
    p.add_argument("--far-end", type=float, default=PIPELINE_FAR_END, metavar="ROWS",
                   help="pixel rows added to each lane's far end (chosen on val for the shipped "
                        "weights; `python benchmarks/lanes_postprocess.py` scores others)")


