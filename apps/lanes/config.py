"""The lane app's typed configs: the lane model's training recipe (``train lanes``), how its
outputs become lanes (shared by ``lanes`` and ``bench lanes``) and the replay of a bag (``lanes``);
``bench lanes`` runs :class:`evaluation.config.BenchLanesConfig`. ``configs/*.yaml`` hold the
defaults."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from apps.lanes.replay import PIPELINE_FAR_END, PIPELINE_NMS
from superlidar.config import knob
from superlidar.fusion import FusionConfig

Source = Literal["dense", "reflectance", "sparse", "densified", "densified-l2"]
ReplaySource = Literal["densified", "densified-l2", "sparse"]


@dataclass
class LaneTrainConfig:
    """The lane model's training recipe: pretrain on raw views, fine-tune on densified views."""

    backbone: Literal["resnet34", "resnet18"] = knob("resnet34", "the ResNet of the lane model")
    topk_anchors: int = knob(1000, "anchors kept (most matched on the training labels)")
    minutes: float = knob(20.0, "wall-clock budget of both stages")
    steps: int | None = knob(None, "stop after this many steps in all")
    pretrain_share: float = knob(0.35, "share of steps (or minutes) spent pretraining (0 skips it)")
    pretrain_source: Source = knob("dense", "what the pretraining stage sees")
    finetune_source: Source = knob("densified", "what the fine-tuning stage sees")
    batch: int = knob(8, "views per step and process")
    lr: float = knob(3e-4, "Adam learning rate (LaneATT's)")
    warmup: int = knob(0, "raise the learning rate linearly over the first STEPS steps of each "
                          "stage (a fresh Adam's first updates are about lr for every weight)")
    ema: float = knob(0.0, "validate and keep an exponential moving average of the weights and "
                           "batch-norm statistics (0 = off): best.pt holds the average; the shipped "
                           "weights' last fine-tune used 0.998 with warmup 100")
    val_every: int = knob(150, "steps between val scores")
    val_limit: int = knob(150, "val images scored (0 = all)")
    train_limit: int | None = knob(None, "use only the first N train images")
    augment: bool = knob(True, "affine/flip augmentation")


@dataclass
class LaneDetectConfig:
    """How a view becomes lanes: the model's input, its threshold, the decoding and the steps
    after it (:class:`apps.lanes.replay.LanePipeline`)."""

    source: ReplaySource | None = knob(None, "what the lane model sees: the densified view (L3 or "
                                             "L2) or the sparse fused view (null: what the model "
                                             "was fine-tuned on)")
    conf: float | None = knob(None, "confidence threshold (null: the one stored with the weights)")
    nms: float = knob(PIPELINE_NMS, "non-maximum suppression threshold: mean lane distance in px "
                                    "at 640 wide")
    far_end: float = knob(PIPELINE_FAR_END, "pixel rows added to each lane's far end (chosen on "
                                            "val for the shipped weights; `python -m "
                                            "evaluation.lanes_postprocess` scores others)")
    refine: bool = knob(True, "move the lanes onto the paint ridge of the view "
                              "(apps/lanes/refine.py)")
    visibility: bool = knob(True, "leave out the points where the view's depth shows something "
                                  "nearer than the road (apps/lanes/visible.py)")

    def pipeline_kwargs(self) -> dict:
        """The keyword arguments of :class:`~apps.lanes.replay.LanePipeline` this sets."""
        return {"source": self.source, "conf": self.conf, "refine": self.refine,
                "visibility": self.visibility, "nms": self.nms, "far_end": self.far_end}


@dataclass
class LanesConfig:
    """``superlidar lanes``: a bag's sweeps fused into front views, then lanes detected."""

    frames: int = knob(5, "sweeps fused into one view")
    fusion: FusionConfig = knob(factory=FusionConfig)
    stride: int = knob(1, "detect lanes on every k-th frame")
    max_frames: int | None = knob(None, "stop after this many frames")
    prefetch: bool = knob(True, "read, register and fuse the next sweeps on a second thread while "
                                "the networks run (false: in the main thread, one frame at a time)")
    detect: LaneDetectConfig = knob(factory=LaneDetectConfig)
