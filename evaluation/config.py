"""The benchmarks' typed configs: the densifier's (``superlidar bench densify|frames|motion|real``:
which methods, on which samples, fed what), the loop table's (``bench loops``) and the lane
table's (``bench lanes``). ``configs/bench_*.yaml`` hold the defaults."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from apps.lanes.config import LaneDetectConfig
from apps.loop_closure.detect import DetectConfig
from apps.loop_closure.experiment import METHODS as LOOP_METHODS
from apps.loop_closure.keyframes import KeyframeConfig
from superlidar.config import knob
from superlidar.fusion import FusionConfig

from .bench_real import REAL_FILES
from .loops import DEFAULT_ENVS
from .runner import METHODS, TABLE1

_METHODS_HELP = "of: " + ", ".join(METHODS)


@dataclass
class ScoreConfig:
    """What every densifier benchmark on a dataset shares: the methods and the samples scored."""

    methods: list[str] = knob(factory=lambda: list(TABLE1), help=_METHODS_HELP)
    mode: Literal["pano", "views"] = knob("pano", "panoramas or virtual views")
    split: str = knob("test", "which split to score ('any': all; fresh --seed data: all of it)")
    limit: int | None = knob(None, "score at most N samples")
    seed_scenes: list[str] | None = knob(None, "--seed: scenes to build (null: the builder's "
                                               "test-split scenes)")
    seed_sweeps_gt: int = knob(500, "--seed: sweeps accumulated for the dense ground truth")


@dataclass
class BenchDensifyConfig(ScoreConfig):
    """Table I: the densification methods on the static test samples."""

    frames: Literal[1, 5, 10] = knob(5, "sweeps in the sparse input")


@dataclass
class BenchFramesConfig(ScoreConfig):
    """The same methods fed 1, 5 and 10 accumulated sweeps."""

    methods: list[str] = knob(factory=lambda: ["sparse", "ip_fast", "ours"], help=_METHODS_HELP)
    frames: list[Literal[1, 5, 10]] = knob(factory=lambda: [1, 5, 10], help="sweep counts compared")


@dataclass
class BenchMotionConfig(ScoreConfig):
    """Odometry-fused input of a moving sensor against the exact ground truth at its pose."""

    methods: list[str] = knob(factory=lambda: ["sparse", "ip_fast", "ours_noaug", "ours"],
                              help=_METHODS_HELP)
    speeds: list[float] = knob(factory=lambda: [0.7, 1.5], help="speeds (m/s) to report")
    fusion: Literal["stored", "imu"] = knob(
        "stored", "the moving input: the dataset's (whole sweeps moved by KISS-ICP's poses), or each "
                  "sequence recorded again from its bag and fused as superlidar densify fuses a bag "
                  "with an IMU (point by point with the gyro, KISS-ICP's positions refit, the height "
                  "from the accelerometer; panoramas, about 6 s a sequence)")


@dataclass
class BenchRealConfig:
    """Leave-points-out on real Livox frames: which frames, how many pixels hidden."""

    methods: list[str] = knob(factory=lambda: ["ip_fast", "ip_multi", "ours"], help=_METHODS_HELP)
    mode: Literal["pano", "views"] = knob("pano", "panoramas or virtual views")
    limit: int | None = knob(None, "score at most N files")
    files: list[str] = knob(factory=lambda: list(REAL_FILES), help="point files under --real")
    hide: float = knob(0.2, "share of the returned pixels hidden")
    max_range: float = knob(100.0, "drop returns farther than this (m)")


@dataclass
class BenchLoopsConfig:
    """The paper's loop-closure experiment: environments x speeds x day / night / day-night, the
    methods compared, and the keyframe and detection settings of every run (``verify`` keeps the
    library's)."""

    envs: list[str] = knob(factory=lambda: DEFAULT_ENVS.split(","), help="scene kinds")
    speeds: list[float] = knob(factory=lambda: [0.73, 1.52], help="robot speeds in m/s")
    conditions: list[Literal["day", "night", "day-night"]] = knob(
        factory=lambda: ["day", "night", "day-night"], help="day, night and/or day-night")
    methods: list[str] = knob(factory=lambda: list(LOOP_METHODS),
                              help=", ".join(LOOP_METHODS) + " or all")
    duration: float = knob(90.0, "out-and-back drives last at most this long (s); closed paths "
                                 "are driven one whole lap")
    keyframes: KeyframeConfig = knob(factory=KeyframeConfig)
    sources: list[str] | None = knob(None, "image sources ours runs on, each a keyframes.densifier "
                                           "choice (model, ip_basic, pncnn, none; null: "
                                           "keyframes.densifier alone): the table's source column")
    detect: DetectConfig = knob(factory=DetectConfig)


SCENARIO_NAMES = ("day", "night", "curved", "multi-lane")   # evaluation.lanes.SCENARIOS' keys


def _imu_fusion() -> FusionConfig:
    return FusionConfig(fuse="imu")


@dataclass
class BenchLanesConfig:
    """``superlidar bench lanes``: the fresh street drives of the paper's lane table and the
    detection run on them."""

    scenarios: list[Literal["day", "night", "curved", "multi-lane"]] = knob(
        factory=lambda: list(SCENARIO_NAMES), help="which scenarios")
    duration: float = knob(6.0, "seconds of driving per scenario")
    speed: float = knob(1.5, "m/s")
    mount_height: float = knob(1.7, "sensor height (m)")
    mount_pitch: float = knob(15.0, "sensor pitch (deg, forward-down)")
    fusion: FusionConfig = knob(factory=_imu_fusion)
    detect: LaneDetectConfig = knob(factory=LaneDetectConfig)
