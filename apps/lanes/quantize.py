"""An int8 backbone for the lane model on CPUs without native bfloat16 (``--precision int8``;
the lane commands' ``auto`` there).

The ResNet backbone is about 90 % of the lane model's time (ResNet-34, 240 x 480, 2 threads of
an AVX2 AMD EPYC: 99 of 110 ms in fp32). Post-training static quantization (PyTorch FX graph
mode, the oneDNN engine: per-channel symmetric int8 weights, activations from histogram
observers, each convolution fused with its ReLU) of the ResNet body but its stem makes the lane
model about 1.7 times as fast there, with the same TuSimple scores within noise (EVALUATION.md,
Lanes); the stem, the 1x1 reduction, the anchor pooling, the attention and the heads stay fp32.

The activation ranges come from real front views: ``superlidar quantize lanes --data DIR`` runs
the fp32 backbone on views of the lane dataset's train split and saves the observers' state
(a few hundred kB) beside the weights, keyed by the weights' sha256, so a calibration never
outlives the weights it was measured on. :func:`quantize_model` rebuilds the int8 network
from the fp32 weights and that state at load time (weights are quantized from themselves).
"""

from __future__ import annotations


import numpy as np

from densifier.int8 import calibration_path, convert, load_calibration, observer_state, prepare

__all__ = ["calibrate", "quantize_model", "calibration_path", "load_calibration"]

FLOAT_MODULES = ("body.0", "reduce")
"""Kept in fp32: the stem (the 7x7 convolution on the image: painted lines at night are a few
hundredths of intensity above the asphalt, a handful of 8-bit steps of the input's range) and the
1x1 reduction whose features the anchors pool. With both in int8 the night replay missed 4 more
of its 78 lanes than fp32, with both in fp32 none (`superlidar bench lanes --duration 3
--scenarios night multi-lane`, EVALUATION.md Lanes)."""


def _float_backbone(model):
    """The fp32 backbone and 1x1 reduction as one traced graph, without the Identity modules
    that :meth:`LaneATT.fuse_for_inference` leaves where the BatchNorms were: each convolution
    then meets its ReLU and is quantized fused with it (ConvReLU2d: 51 against 58 ms, the
    ResNet-34 backbone on 2 threads of the EPYC above, median of 10)."""
    import torch
    import torch.fx

    class Backbone(torch.nn.Module):
        def __init__(self, body, reduce):
            super().__init__()
            self.body, self.reduce = body, reduce

        def forward(self, x):
            return self.reduce(self.body(x))

    graph = torch.fx.symbolic_trace(Backbone(model.backbone, model.conv1).eval())
    for node in list(graph.graph.nodes):
        if node.op == "call_module" and isinstance(graph.get_submodule(node.target), torch.nn.Identity):
            node.replace_all_uses_with(node.args[0])
            graph.graph.erase_node(node)
    graph.graph.lint()
    graph.recompile()
    return graph.eval()


def _prepared(model):
    """The fp32 backbone with observers but on :data:`FLOAT_MODULES` (BatchNorm already folded)."""
    import torch

    example = torch.zeros(1, model.cfg.in_channels, model.cfg.img_h, model.cfg.img_w)
    return prepare(_float_backbone(model), example, FLOAT_MODULES)


def calibrate(model, inputs) -> dict:
    """Observer state of ``model``'s backbone run on ``inputs`` (each (C, H, W) encoded view)."""
    import torch

    prepared = _prepared(model)
    with torch.no_grad():
        for x in inputs:
            prepared(torch.from_numpy(np.asarray(x, np.float32))[None])
    return observer_state(prepared)


def quantize_model(model, observers: dict):
    """``model`` (BatchNorm folded, eval) with its ResNet body in int8 (but for the stem, see
    :data:`FLOAT_MODULES`), with the activation ranges in ``observers`` (:func:`calibrate`); the
    1x1 reduction, anchor pooling, attention and heads stay in fp32. Returns ``model``.

    The attention's linear layer quantized dynamically as well was 1-3 ms faster a frame but
    missed one more lane of the 78 on the night replay (`superlidar bench lanes --duration 3
    --scenarios night`, EVALUATION.md Lanes): not kept."""
    import torch

    model.backbone = convert(_prepared(model), observers)
    model.conv1 = torch.nn.Identity()
    return model
