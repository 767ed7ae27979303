"""The densifier's training recipe, one typed config: ``superlidar train densifier`` runs it
(``configs/train_densifier.yaml`` holds the defaults; ``--set KEY=VALUE`` changes one)."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from superlidar.config import knob

AUGMENT_PARTS = ("sample", "motion", "nonlinear", "noise", "flip_roll")
"""The parts of the motion augmentation (:class:`densifier.augment.AugmentConfig`) that
``augment_off`` may switch off."""


@dataclass
class SelfSupConfig:
    """The self-supervised fine-tune on a user's own bags (``train densifier --from-bags``): no
    dense ground truth, no reflectance (:mod:`densifier.selfsup`)."""

    hide: float = knob(0.2, "share of each fused frame's returns hidden from the network and "
                            "predicted (the loss sees only these)", above=0.0, high=0.9)
    keyframe_stride: int = knob(10, "sweeps between the fused frames taken from a bag", low=1)
    pair_gap: list[float] = knob(factory=lambda: [1.0, 8.0],
                                 help="metres between two frames paired for the L3 consistency "
                                      "(min, max; odometry poses)")
    w_consist: float = knob(1.0, "weight of the L3 consistency of one surface seen from two frames",
                            low=0.0)
    w_anchor: float = knob(1.0, "weight of the pull of the DCM's weights to the --init ones "
                                "(sum of squares)", low=0.0)
    crop_width: int = knob(384, "train on panorama crops this wide (a multiple of 16; 0: whole)",
                           low=0)
    val_every: int = knob(10, "every N-th frame is held out to pick best.pt", low=2)


@dataclass
class TrainConfig:
    """What a densifier training run learns and how (the network, its input, the augmentation,
    the losses and the schedule)."""

    data: list[str] = knob(factory=list, help="training dataset folders (--data overrides); with "
                                              "val_data every sample of them trains, else each "
                                              "manifest's train split")
    val_data: list[str] = knob(factory=list, help="validation dataset folders (--val-data "
                                                  "overrides): every sample validates (whole "
                                                  "worlds held out); empty: the data's val split")
    arch: str = knob("ours", "ours | s2d | pncnn | lidarnet | released")
    mode: Literal["pano", "views"] = knob("pano", "panoramas or the four virtual views")
    width: int | None = knob(None, "channels of the first block (null: the arch's; ours: 16)")
    afm: bool = knob(True, "the Adaptive Fusion Module (false: the ablation without it)")
    dcm: bool = knob(True, "the Dynamic Compensation Module (false: the ablation without it)")
    passthrough: bool = knob(False, "ours: gate the measured returns through to L2/D2 (keeps thin "
                                    "lane paint)")
    prefill: list[int] = knob(factory=list, help="ours: also feed a fixed normalized convolution of "
                                                 "the input at these box sizes (e.g. [5, 11, 23])")
    augment: bool = knob(True, "motion augmentation (false: train on the stored sparse_N images)")
    augment_off: list[str] = knob(factory=list, help="augmentation parts switched off: "
                                                     + ", ".join(AUGMENT_PARTS))
    augment_scale: float = knob(1.0, "multiply the augmentation's pose errors (odometry velocity "
                                     "and yaw-rate errors, bumps, jitter, jumps, sharp turns) by "
                                     "this; 1 = the shipped weights")
    sweeps: int = knob(5, "N sweeps fused into one input")
    steps: int | None = knob(None, "optimizer steps (null: 3000, or unlimited with minutes)")
    minutes: float | None = knob(None, "wall-clock budget; stops cleanly")
    stop_at: int | None = knob(None, "stop after this step (with a checkpoint), keeping the steps' "
                                     "learning-rate schedule: equal-training comparisons, or a run "
                                     "split over sessions (--resume)")
    batch: int = knob(2, "samples per step and process")
    crop: list[int] = knob(factory=list, help="[H, W]: train on random crops of the panorama, H its "
                                              "full height, W a multiple of 16 (taken across the "
                                              "azimuth seam like any other columns; the network "
                                              "zero-pads the crop's side edges); empty: whole images")
    workers: int = knob(0, "processes that load and augment the next batches while the model "
                           "trains (0: in the training process)", low=0)
    lr: float = knob(1e-3, "Adam learning rate")
    w_depth: float = knob(1.0, "weight of the D2 loss")
    w_comp: float = knob(1.0, "weight of the L3 loss")
    intensity_loss: Literal["l1", "rmse"] = knob("l1", "loss of L2 against the dense ground truth: "
                                                       "l1 (masked L1, the shipped weights) or rmse "
                                                       "(masked root mean square, what PSNR scores)")
    w_empty: float = knob(0.0, "weight of an L2 -> 0 loss where the ground truth has no return "
                               "(sky, beyond range); 0 (the shipped weights) leaves those pixels "
                               "free, as masked losses do")
    w_conf: float = knob(1.0, "weight of pNCNN's own probabilistic loss on its output confidence "
                              "(arch=pncnn; the other networks have none)")
    ckpt_every: int = knob(100, "steps between checkpoints")
    keep_every: int = knob(0, "also keep RUN/steps/step_N.pt every this many steps (a multiple "
                              "of ckpt_every; its CPU-seconds are in the log): the learning "
                              "curve's points; 0: none", low=0)
    val_samples: int = knob(12, "validation samples per check")
    selfsup: SelfSupConfig = knob(factory=SelfSupConfig)
