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

import argparse
import contextlib
import hashlib
import warnings
from pathlib import Path

import numpy as np

from superlidar.errors import InputError

ENGINE = "onednn"
FLOAT_MODULES = ("body.0", "reduce")
"""Kept in fp32: the stem (the 7x7 convolution on the image: painted lines at night are a few
hundredths of intensity above the asphalt, a handful of 8-bit steps of the input's range) and the
1x1 reduction whose features the anchors pool. With both in int8 the night replay missed 4 more
of its 78 lanes than fp32, with both in fp32 none (`superlidar bench lanes --duration 3
--scenarios night multi-lane`, EVALUATION.md Lanes); their time is about 3 % of the backbone's."""


def calibration_path(weights: str | Path) -> Path:
    """Where the int8 calibration of ``weights`` lives: ``<stem>.int8.pt`` beside it."""
    weights = Path(weights)
    return weights.with_name(weights.stem + ".int8.pt")


def sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@contextlib.contextmanager
def _quiet():
    """torch.ao's FX quantization warns of its move to torchao on every call."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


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
    from torch.ao.quantization import get_default_qconfig_mapping
    from torch.ao.quantization.quantize_fx import prepare_fx

    torch.backends.quantized.engine = ENGINE
    example = torch.zeros(1, model.cfg.in_channels, model.cfg.img_h, model.cfg.img_w)
    with _quiet():
        mapping = get_default_qconfig_mapping(ENGINE)
        for name in FLOAT_MODULES:
            mapping.set_module_name(name, None)
        return prepare_fx(_float_backbone(model), mapping, (example,))


def _is_observer_key(key: str) -> bool:
    return key.startswith("activation_post_process")


def calibrate(model, inputs) -> dict:
    """Observer state of ``model``'s backbone run on ``inputs`` (each (C, H, W) encoded view)."""
    import torch

    prepared = _prepared(model)
    with torch.no_grad():
        for x in inputs:
            prepared(torch.from_numpy(np.asarray(x, np.float32))[None])
    state = {k: v.clone() for k, v in prepared.state_dict().items() if _is_observer_key(k)}
    if not state:
        raise RuntimeError("the prepared backbone has no activation observers")
    return state


def quantize_model(model, observers: dict):
    """``model`` (BatchNorm folded, eval) with its ResNet body in int8 (but for the stem, see
    :data:`FLOAT_MODULES`), with the activation ranges in ``observers`` (:func:`calibrate`); the
    1x1 reduction, anchor pooling, attention and heads stay in fp32. Returns ``model``.

    The attention's linear layer quantized dynamically as well was 1-3 ms faster a frame but
    missed one more lane of the 78 on the night replay (`superlidar bench lanes --duration 3
    --scenarios night`, EVALUATION.md Lanes): not kept."""
    import torch
    from torch.ao.quantization.quantize_fx import convert_fx

    prepared = _prepared(model)
    own = {k for k in prepared.state_dict() if _is_observer_key(k)}
    if own != set(observers):
        raise InputError("the int8 calibration does not fit this lane model or this PyTorch "
                         f"({len(own)} observers here, {len(observers)} in the file); make it again "
                         "with `superlidar quantize lanes`")
    prepared.load_state_dict(observers, strict=False)
    with _quiet():
        model.backbone = convert_fx(prepared)
        model.conv1 = torch.nn.Identity()
    return model


def load_calibration(weights: str | Path) -> dict | None:
    """The observer state saved for ``weights`` (None when there is none, or it was measured on
    other weights)."""
    import torch

    path = calibration_path(weights)
    if not path.is_file():
        return None
    data = torch.load(path, map_location="cpu", weights_only=True)
    if data.get("weights_sha256") != sha256(weights):
        return None
    return data["observers"]


# ------------------------------------------------------------------------------------------ #
# `superlidar quantize lanes`


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="lane dataset (superlidar dataset lanes)")
    p.add_argument("--weights", default=None, help="lane weights (default: the shipped ones)")
    p.add_argument("--out", default=None,
                   help="calibration file (default: <weights stem>.int8.pt beside the weights, "
                        "where the lane commands look for it)")
    p.add_argument("--views", type=int, default=128, help="train views the observers see")
    p.add_argument("--seed", type=int, default=0, help="which train views (a seeded sample)")
    p.add_argument("--threads", type=int, default=2)


def run(args) -> int:
    import torch

    from apps.lanes import data as D
    from apps.lanes.model import load_checkpoint
    from apps.lanes.replay import WEIGHTS
    from superlidar.io.atomic import atomic_path

    if args.views < 1:
        raise InputError(f"--views must be at least 1, got {args.views}")
    weights = Path(args.weights) if args.weights else WEIGHTS
    if not weights.is_file():
        raise InputError(f"no lane weights at {weights}")
    torch.set_num_threads(max(1, args.threads))
    model, ck = load_checkpoint(weights)
    model.fuse_for_inference()
    source = (ck.get("sources") or ["densified-l2"])[-1]
    inputs, _, recs = D.load_split(args.data, "train", source, D.load_densifier()
                                   if source.startswith("densified") else None)
    pick = np.sort(np.random.default_rng(args.seed).choice(len(inputs), min(args.views, len(inputs)),
                                                           replace=False))
    observers = calibrate(model, [inputs[i] for i in pick])
    out = Path(args.out) if args.out else calibration_path(weights)
    payload = {"weights_sha256": sha256(weights), "engine": ENGINE, "torch": str(torch.__version__),
               "source": source, "views": [recs[i]["raw_file"] for i in pick], "seed": args.seed,
               "observers": observers}
    with atomic_path(out, suffix=".pt") as tmp:
        torch.save(payload, tmp)
    print(f"int8 calibration of {weights.name} on {len(pick)} {source} train views -> {out}")
    return 0
