"""The loop-closure app's typed configs, composed of the library's own (keyframes, detection with
its geometric check, PnP verification) that ``superlidar loops`` runs; ``bench loops`` runs
:class:`evaluation.config.BenchLoopsConfig`, made of the same parts. ``configs/*.yaml`` hold the
defaults."""

from __future__ import annotations

from dataclasses import dataclass

from superlidar.config import knob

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
