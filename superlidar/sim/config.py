"""The simulator's typed configs: a drive (``superlidar simulate``) and the dataset build
(``superlidar dataset build``). ``configs/*.yaml`` hold the defaults."""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass

from superlidar.config import knob
from superlidar.sim.dataset import (SMALL, STILL_ROTATION_DEG, STILL_SECONDS, STILL_TRANSLATION,
                                    BuildConfig)


@dataclass
class SimulateConfig:
    """One simulated drive; ``null`` takes the ``--kind``'s value (robot or car)."""

    duration: float = knob(20.0, "seconds of driving to simulate")
    speed: float | None = knob(None, "cruise speed m/s (null: 0.7 robot, 6 car)")
    stops: int | None = knob(None, "stops along the path (null: robot 2, car 1)")
    stop_seconds: float | None = knob(None, "seconds per stop (null: 60)")
    mount_height: float | None = knob(None, "sensor height above ground m (null: robot 0.45, car 1.7)")
    mount_pitch: float | None = knob(None, "sensor pitch deg, forward-down positive (null: robot 0, "
                                           "car 15)")


@dataclass
class DatasetConfig(BuildConfig):
    """The dataset build (:class:`~superlidar.sim.dataset.BuildConfig`, all of which goes into
    the manifest) and how ``--from-bags`` finds the still spans of a recorded drive."""

    scenes: list[str] = knob(factory=list, help="default scene names ([]: all 20 DEFAULT_SCENES; "
                                                "--small: two)")
    seed: int = knob(0, "dataset seed (every stop seeded from (seed, scene, stop)); --seed sets it")
    stops_per_scene: int = knob(BuildConfig.stops_per_scene, "static stops")
    sweeps_gt: int = knob(BuildConfig.sweeps_gt, "sweeps of the dense ground truth")
    sweeps_raw: int = knob(BuildConfig.sweeps_raw, "consecutive raw sweeps kept per stop (>= 20)")
    motion_seqs: int = knob(BuildConfig.motion_seqs, "moving sequences per scene (alternating the "
                                                     "motion_speeds)")
    motion_speeds: tuple[float, ...] = knob(BuildConfig.motion_speeds, "m/s of the moving sequences")
    motion_sweeps: int = knob(BuildConfig.motion_sweeps, "sweeps simulated per motion sequence "
                                                         "(odometry warm-up + the fused_sweeps)")
    compress: bool = knob(True, "compressed npz files (false: faster, about 3x larger)")
    still: tuple[float, float, float] = knob(
        (STILL_TRANSLATION, STILL_ROTATION_DEG, STILL_SECONDS),
        "--from-bags: a span is still when the (1 s median-filtered) odometry stays within "
        "[metres, degrees] of its median for [seconds]")

    @classmethod
    def small(cls) -> "DatasetConfig":
        """The ``--small`` preset: a tiny dataset in seconds (2 scenes, 1 stop, 50-sweep ground
        truth, 1 motion sequence each)."""
        return cls(**SMALL)

    def build_config(self) -> BuildConfig:
        """The library's :class:`BuildConfig` of these settings (what the manifest records)."""
        return BuildConfig(**{f.name: getattr(self, f.name) for f in dataclasses.fields(BuildConfig)})
