"""The loop-closure app's typed configs, composed of the library's own (keyframes, detection with
its geometric check, PnP verification): ``superlidar loops`` runs :class:`LoopsConfig`,
``superlidar train vocabulary`` :class:`VocabularyConfig`; ``bench loops`` runs
:class:`evaluation.config.BenchLoopsConfig`, made of the same parts. ``configs/*.yaml`` hold the
defaults."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from superlidar.config import knob

from .detect import DetectConfig
from .keyframes import KeyframeConfig
from .sessions import SessionsConfig
from .train_vocab import EXTRA_SEED0
from .verify import VerifyConfig


@dataclass
class LoopsConfig:
    """Keyframes, detection and verification of ``superlidar loops``. A revisit is a loop within
    ``detect.check.max_translation`` metres, the radius that also scores a detection true."""

    keyframes: KeyframeConfig = knob(factory=KeyframeConfig)
    detect: DetectConfig = knob(factory=DetectConfig)
    verify: VerifyConfig = knob(factory=VerifyConfig)
    sessions: SessionsConfig = knob(factory=SessionsConfig)   # several bags: one map


@dataclass
class VocabularyConfig:
    """The ORB vocabulary's recipe: the tree and the simulated training images it clusters."""

    k: int = knob(10, "branching of the vocabulary tree")
    depth: int = knob(3, "levels (words <= k^depth)")
    per_scene: int = knob(12, "images per training scene")
    scene_seeds: int = knob(0, f"more scenes of each training kind (seeds {EXTRA_SEED0}, "
                               f"{EXTRA_SEED0 + 1}, ...)")
    conditions: list[Literal["night", "day"]] = knob(factory=lambda: ["night"],
                                                     help="simulated conditions, taken in turn")
    densifier: str = knob("auto", "panorama densification of the training images (as keyframes)")
    max_descriptors: int = knob(200_000, "clustered at most (a random subset)")
