"""The benchmarks' typed configs: the densifier's (``superlidar bench densify|frames|motion|real``:
which methods, on which samples, fed what), the loop table's (``bench loops``) and the lane
table's (``bench lanes``). ``configs/bench_*.yaml`` hold the defaults."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from apps.lanes.config import LaneDetectConfig
from apps.lanes.sources import SOURCES as LANE_SOURCES
from apps.loop_closure.detect import DetectConfig
from apps.loop_closure.experiment import METHODS as LOOP_METHODS
from apps.loop_closure.keyframes import KeyframeConfig
from superlidar.config import knob
from superlidar.fusion import FusionConfig
from superlidar.sim.loop_drive import LongRouteConfig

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
    route: Literal["back", "long"] = knob(
        "back", "back: each env's out-and-back drive (or one lap); long: laps both ways round the "
                "long world (corridor, ramp, open field, fast turns, vibration) for duration s, "
                "in place of the envs")
    duration: float = knob(90.0, "out-and-back drives last at most this long (s); closed paths "
                                 "are driven one whole lap; a long route lasts this long (the "
                                 "target: 600 or more)")
    long: LongRouteConfig = knob(factory=LongRouteConfig)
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
    sources: list[Literal["ours", "ip_basic", "sparse"]] = knob(
        factory=lambda: list(LANE_SOURCES),
        help="image sources the lane model is fed, one row each (apps/lanes/sources.py): ours "
             "(the views densifier), ip_basic (IP-basic's fill), sparse (the fused view as "
             "projected); the fresh drives only")
    fusion: FusionConfig = knob(factory=_imu_fusion)
    detect: LaneDetectConfig = knob(factory=LaneDetectConfig)


@dataclass
class SpeedConfig:
    """The panorama densifier's time (``evaluation.speed.densifier.pano_rows``)."""

    reps: int = knob(15, "timed runs (the median is reported)", low=1)
    warmup: int = knob(3, "runs before timing", low=0)


TABLE_NAMES = ("densify", "frames", "motion", "real", "lanes", "loops", "speed")  # scoreboard.TABLES


@dataclass
class BenchAllConfig:
    """``superlidar bench all``: which tables, and each table's config (its own defaults unless
    set here: ``--set loops.envs=[garden]``)."""

    tables: list[Literal["densify", "frames", "motion", "real", "lanes", "loops", "speed"]] = knob(
        factory=lambda: list(TABLE_NAMES), help="which tables to run")
    densify: BenchDensifyConfig = knob(factory=BenchDensifyConfig)
    frames: BenchFramesConfig = knob(factory=BenchFramesConfig)
    motion: BenchMotionConfig = knob(factory=BenchMotionConfig)
    real: BenchRealConfig = knob(factory=BenchRealConfig)
    lanes: BenchLanesConfig = knob(factory=BenchLanesConfig)
    loops: BenchLoopsConfig = knob(factory=BenchLoopsConfig)
    speed: SpeedConfig = knob(factory=SpeedConfig)


QUICK = ("motion.seed_scenes=[library_a]", "lanes.duration=3.0", "lanes.sources=[ours, ip_basic]",
         "loops.envs=[garden]", "loops.speeds=[0.73]", "loops.duration=45.0", "speed.reps=9")
"""What ``bench all --quick`` sets before any ``--config`` / ``--set``: the motion table on one
scene, 3 s lane drives on ours and IP-basic's images (not the sparse view), the loop table in one
environment at one speed with 45 s drives, 9 timed runs."""
