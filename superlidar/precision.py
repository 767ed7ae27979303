"""Which floating-point precision the networks run in: bfloat16 autocast only where the hardware
multiplies bfloat16 natively.

On a CPU with AMX or AVX512-BF16 (recent Xeons) bf16 autocast makes the U-Net and the lane
ResNet several times faster than float32; on one without (e.g. an AVX2-only AMD EPYC) PyTorch
emulates it and it is several times *slower*: the ResNet-34 lane model, 2 threads of an AVX2-only
AMD EPYC, 2,683 ms per frame in bf16 against 286 ms in fp32 (``python -m evaluation.speed.lanes
--threads 2 --iters 10``).
``superlidar densify``, ``lanes``, ``bench lanes`` and ``train densifier|lanes`` take
``--precision auto|bf16|fp32`` (``superlidar.cli.options.add_precision_argument``); everything
else runs ``auto``.
The lane commands also take ``int8``: the lane model's backbone quantized with a calibration
shipped beside its weights (``apps/lanes/quantize.py``), and the views densifier's inner blocks
where they have one (``densifier/int8.py``), which their ``auto`` picks on a CPU without native
bf16.
"""

from __future__ import annotations

from superlidar.errors import InputError

PRECISIONS = ("auto", "bf16", "fp32")
PRECISIONS_INT8 = PRECISIONS + ("int8",)


def bf16_supported(device: str = "cpu") -> bool:
    """Whether ``device`` ("cpu" or "cuda") multiplies bfloat16 natively."""
    import torch

    if device == "cuda":
        return torch.cuda.is_available() and torch.cuda.is_bf16_supported()
    try:
        return bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    except AttributeError:
        return False


def use_bf16(precision: str = "auto", device: str = "cpu") -> bool:
    """``precision`` (auto, bf16 or fp32) resolved to whether to run in bf16 autocast."""
    if precision not in PRECISIONS:
        raise InputError(f"precision {precision!r}: choose {', '.join(PRECISIONS)}")
    return precision == "bf16" or (precision == "auto" and bf16_supported(device))


def bf16_or_auto(bf16: bool | None, device: str = "cpu") -> bool:
    """An explicit ``bf16`` flag as given; None: :func:`use_bf16` ``("auto")``."""
    return use_bf16("auto", device) if bf16 is None else bool(bf16)
