"""The loop-closure app's typed configs, composed of the library's own (keyframes, detection with
its geometric check, PnP verification): ``superlidar loops`` runs :class:`LoopsConfig`,
``superlidar bench loops`` :class:`BenchLoopsConfig`. ``configs/*.yaml`` hold the defaults."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from superlidar.config import knob

from .bench import DEFAULT_ENVS, METHODS
from .detect import DetectConfig
from .keyframes import KeyframeConfig
from .verify import VerifyConfig


@dataclass
class LoopsConfig:
    """Keyframes, detection and verification of ``superlidar loops``. A revisit is a loop within
    ``detect.check.max_translation`` metres, the radius that also scores a detection true."""

    keyframes: KeyframeConfig = knob(factory=KeyframeConfig)
    detect: DetectConfig = knob(factory=DetectConfig)
    verify: VerifyConfig = knob(factory=VerifyConfig)


@dataclass
class BenchLoopsConfig:
    """The paper's loop-closure experiment: environments x speeds x day / night / day-night, the
    methods compared, and the keyframe and detection settings of every run (``verify`` keeps the
    library's)."""

    envs: list[str] = knob(factory=lambda: DEFAULT_ENVS.split(","), help="scene kinds")
    speeds: list[float] = knob(factory=lambda: [0.73, 1.52], help="robot speeds in m/s")
    conditions: list[Literal["day", "night", "day-night"]] = knob(
        factory=lambda: ["day", "night", "day-night"], help="day, night and/or day-night")
    methods: list[str] = knob(factory=lambda: list(METHODS), help=", ".join(METHODS) + " or all")
    duration: float = knob(90.0, "out-and-back drives last at most this long (s); closed paths "
                                 "are driven one whole lap")
    keyframes: KeyframeConfig = knob(factory=KeyframeConfig)
    detect: DetectConfig = knob(factory=DetectConfig)
