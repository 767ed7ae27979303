"""int8 inference on CPUs without native bfloat16: post-training static quantization, calibrated
once and shipped beside the weights.

PyTorch FX graph mode with the oneDNN engine: per-channel symmetric int8 weights, activation
ranges from histogram observers, each convolution fused with its ReLU. A calibration is the
observers' state after the float network has seen real inputs; it is saved as
``<weights stem>.int8.pt`` next to the weights with their sha256, so it never outlives them, and
the int8 network is rebuilt from the float weights and that state at load time.

Two users: the lane model's ResNet body (``apps/lanes/quantize.py``) and, here, the densifier's
U-Net blocks and the DCM's CNN (:func:`quantize_densifier`; views and panorama, whose blocks
wrap W in fp32 before their int8 convolutions): by default the U-Net blocks below full
resolution, or any of :data:`ALL_BLOCKS`; the transposed convolutions, the AFM, the heads, the
normals and Eq. 9-10 stay fp32.
"""

from __future__ import annotations

import contextlib
import functools
import hashlib
import warnings
from pathlib import Path

import numpy as np

from superlidar.errors import InputError

ENGINE = "onednn"


def calibration_path(weights: str | Path) -> Path:
    """Where the int8 calibration of ``weights`` lives: ``<stem>.int8.pt`` beside it."""
    weights = Path(weights)
    return weights.with_name(weights.stem + ".int8.pt")


def sha256(path: str | Path) -> str:
    return hashlib.sha256(Path(path).read_bytes()).hexdigest()


@contextlib.contextmanager
def quiet():
    """torch.ao's FX quantization warns of its move to torchao on every call."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        yield


def prepare(module, example, float_modules=()):
    """``module`` (eval, traceable) with observers, on the oneDNN engine; ``float_modules``
    (qualified names) stay fp32."""
    import torch
    from torch.ao.quantization import get_default_qconfig_mapping
    from torch.ao.quantization.quantize_fx import prepare_fx

    torch.backends.quantized.engine = ENGINE
    with quiet():   # it also warns that int8 without VNNI may saturate: measured, see the users
        mapping = get_default_qconfig_mapping(ENGINE)
        for name in float_modules:
            mapping.set_module_name(name, None)
        return prepare_fx(module, mapping, (example,))


def observer_state(prepared) -> dict:
    """The observers' part of a prepared module's state (what a calibration saves)."""
    return {k: v.clone() for k, v in prepared.state_dict().items() if ".activation_post_process" in "." + k}


def convert(prepared, observers: dict):
    """The int8 module of ``prepared`` with the observers' state ``observers``."""
    from torch.ao.quantization.quantize_fx import convert_fx

    own = set(observer_state(prepared))
    if own != set(observers):
        raise InputError("the int8 calibration does not fit this network or this PyTorch "
                         f"({len(own)} observer entries here, {len(observers)} in the file); make "
                         "it again with `superlidar quantize`")
    prepared.load_state_dict(observers, strict=False)
    with quiet():
        return convert_fx(prepared)


def save_calibration(weights: str | Path, observers: dict, out: str | Path | None = None,
                     kind: str = "densifier-int8", **meta) -> Path:
    """Write ``observers`` for ``weights`` (atomically) to ``out`` (default
    :func:`calibration_path`) as a ``kind`` checkpoint (densifier-int8 | lanes-int8); ``meta``
    (JSON-like) is stored beside them."""
    import torch

    from superlidar.checkpoint import save_checkpoint

    out = Path(out) if out else calibration_path(weights)
    save_checkpoint(out, kind, {"weights_sha256": sha256(weights), "engine": ENGINE,
                                "torch": str(torch.__version__), **meta, "observers": observers})
    return out


def load_calibration(weights: str | Path, say_stale: bool = False) -> dict | None:
    """The observer state saved for ``weights`` (None when there is none, or it was measured on
    other weights; ``say_stale``: then say so on stderr, with the command that makes a new one)."""
    import sys

    from superlidar.checkpoint import load_checkpoint

    path = calibration_path(weights)
    if not path.is_file():
        return None
    data = load_checkpoint(path, ("densifier-int8", "lanes-int8"))
    if data.get("weights_sha256") != sha256(weights):
        if say_stale:
            print(f"superlidar: note: {path.name} was made for other weights than {Path(weights).name}; "
                  f"running without int8 (remake it: superlidar quantize --help)", file=sys.stderr)
        return None
    return data["observers"]


# ------------------------------------------------------------------------------------------ #
# the densifier (views and panorama)


def _chain_graph(convs, final_relu: bool):
    """:class:`densifier.model.Conv` s in a row with a ReLU between each two (and after the last
    with ``final_relu``), as a plain traceable ``nn.Sequential`` with the same weights: zero
    padding inside the convolutions, or, for wrapping (panorama) ones, the rows' padding only (W
    is wrapped before the graph: :func:`wrap_then`)."""
    import torch.nn as nn

    def plain(c):
        conv = nn.Conv2d(c.conv.in_channels, c.conv.out_channels, c.conv.kernel_size,
                         padding=(c.p, 0 if c.circular else c.p), dilation=c.conv.dilation)
        conv.weight.data.copy_(c.conv.weight.data)
        conv.bias.data.copy_(c.conv.bias.data)
        return conv

    layers = []
    for i, c in enumerate(convs):
        layers.append(plain(c))
        if i < len(convs) - 1 or final_relu:
            layers.append(nn.ReLU())
    return nn.Sequential(*layers).eval()


@functools.cache
def _wrap_then_class():
    import torch.nn as nn

    from densifier.model import wrap_w

    class WrapThen(nn.Module):
        """W wrapped by ``wrap`` columns in fp32 (unless ``wrapped``: it comes so), then ``body``."""

        def __init__(self, p: int, body):
            super().__init__()
            self.wrap, self.body = p, body

        def forward(self, x, wrapped: bool = False):
            return self.body(x if wrapped else wrap_w(x, self.wrap))

    return WrapThen


def wrap_then(p: int, body):
    """A module that wraps W by ``p`` columns in fp32 (the panorama's azimuth, as
    :func:`densifier.model.conv_chain` does) and then runs ``body``, a block's int8 graph."""
    return _wrap_then_class()(p, body)


INT8_BLOCKS = ("enc.1", "enc.2", "enc.3", "dec.0", "dec.1", "dec.2")
"""The blocks :func:`calibrate_densifier` runs in int8 by default: the U-Net's encoder and
decoder levels 1-3 (the decoder list runs from the deepest level up), not the full-resolution
pair at the input and output (with them in int8 too, the views' L2 29.41 against 29.43 dB and
three times the L3 difference: ``weights/densifier.md``). A calibration names its blocks: its
observers' keys start with them."""

ALL_BLOCKS = ("enc.0",) + INT8_BLOCKS + ("dec.3", "dcm")
"""Every block that can run in int8: the eight U-Net blocks and ``dcm``, the DCM's 3-layer CNN."""


def _convs(model, name: str):
    """The :class:`densifier.model.Conv` s of block ``name`` and whether a ReLU ends it."""
    if name == "dcm":
        return (model.dcm.c1, model.dcm.c2, model.dcm.c3), False
    kind, i = name.split(".")
    block = getattr(model, kind)[int(i)]
    return (block.c1, block.c2), True


def _swap(model, name: str, module):
    """Put ``module`` in block ``name``'s place (for ``dcm``: its CNN; None: the float one
    again); returns what was there."""
    if name == "dcm":
        old, model.dcm.int8_cnn = model.dcm.int8_cnn, module
        return old
    kind, i = name.split(".")
    old, getattr(model, kind)[int(i)] = getattr(model, kind)[int(i)], module
    return old


def _installed(model, name: str, graph):
    """``graph`` (a block's prepared or int8 graph) as the module that replaces block ``name``."""
    convs, _ = _convs(model, name)
    return wrap_then(sum(c.p for c in convs), graph) if convs[0].circular else graph


def _prepared_blocks(model, blocks) -> dict:
    import torch

    unknown = sorted(set(blocks) - set(ALL_BLOCKS))
    if unknown:
        raise InputError(f"no block {', '.join(unknown)}: choose from {' '.join(ALL_BLOCKS)}")
    if "dcm" in blocks and model.dcm is None:
        raise InputError("no DCM in this network to run in int8")
    out = {}
    for name in blocks:
        convs, final_relu = _convs(model, name)
        example = torch.zeros(1, convs[0].conv.in_channels, 32, 32)
        out[name] = prepare(_chain_graph(convs, final_relu), example)
    return out


def calibration_blocks(observers: dict) -> list[str]:
    """The blocks a calibration quantizes (its keys start with their names)."""
    return [b for b in ALL_BLOCKS if any(k.startswith(b + ".") for k in observers)]


def calibrate_densifier(model, views, blocks=INT8_BLOCKS) -> dict:
    """Observer state of the int8 ``blocks`` of ``model`` (a fp32 :class:`densifier.model.SuperDensifier`,
    views or panorama) run on ``views``, each a sparse (intensity [0, 1], depth m) pair of (H, W)
    arrays."""
    import torch

    prepared = _prepared_blocks(model, blocks)
    float_blocks = {}
    try:
        for name, observed in prepared.items():
            float_blocks[name] = _swap(model, name, _installed(model, name, observed))
        with torch.inference_mode():
            for inten, depth in views:
                model(torch.from_numpy(np.asarray(inten, np.float32))[None, None],
                      torch.from_numpy(np.asarray(depth, np.float32))[None, None])
    finally:
        for name, block in float_blocks.items():
            _swap(model, name, block)
    return {f"{name}.{k}": v for name, p in prepared.items() for k, v in observer_state(p).items()}


def quantize_densifier(model, observers: dict):
    """``model`` (a :class:`densifier.model.SuperDensifier`) with the blocks the observers' state
    ``observers`` covers (:func:`calibration_blocks`) in int8. Returns ``model``."""
    blocks = calibration_blocks(observers)
    for name, observed in _prepared_blocks(model, blocks).items():
        own = {k[len(name) + 1:]: v for k, v in observers.items() if k.startswith(name + ".")}
        _swap(model, name, _installed(model, name, convert(observed, own)))
    return model


def apply_calibration(model, weights: str | Path, say_stale: bool = False) -> list[str] | None:
    """Run ``model``'s blocks in int8 from the calibration beside ``weights`` (in place); the
    blocks it names, or None (``model`` untouched) where there is none for these weights."""
    observers = load_calibration(weights, say_stale)
    if observers is None:
        return None
    quantize_densifier(model, observers)
    return calibration_blocks(observers)


def train_views(root: str | Path, n: int, seed: int, mode: str = "views") -> tuple[list, list]:
    """``n`` sparse 5-sweep (intensity, depth) images of a dataset's train split (seeded): for
    ``mode`` "views" the lane dataset's front views or the densifier dataset's views, for "pano"
    the densifier dataset's panoramas; and their ids."""
    from densifier.data import read_manifest

    root = Path(root)
    train = [s for s in read_manifest(root)["samples"]
             if s.get("split") == "train" and (s.get("view", "front") == "pano") == (mode == "pano")]
    if not train:
        raise InputError(f"{root}: no train {'panoramas' if mode == 'pano' else 'views'} in the manifest")
    pick = np.sort(np.random.default_rng(seed).choice(len(train), min(n, len(train)), replace=False))
    views = []
    for i in pick:
        try:
            z = np.load(root / train[i]["path"])
            key = "fused_5" if "fused_5_intensity" in z else "sparse_5"
            views.append((z[f"{key}_intensity"], z[f"{key}_depth"]))
        except (OSError, KeyError, ValueError) as exc:
            raise InputError(f"{train[i]['path']}: {exc}") from None
    return views, [train[i]["id"] for i in pick]
