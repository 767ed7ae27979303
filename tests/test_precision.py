"""--precision auto|bf16|fp32: bf16 autocast only where the CPU multiplies bf16 natively."""

import pytest
import torch

from superlidar.errors import InputError
from superlidar.precision import bf16_or_auto, bf16_supported, use_bf16


def test_explicit_precisions_are_obeyed():
    assert use_bf16("fp32") is False
    assert use_bf16("bf16") is True


def test_auto_follows_the_hardware():
    native = bool(torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported())
    assert bf16_supported("cpu") == native
    assert use_bf16("auto", "cpu") == native
    assert bf16_or_auto(None) == native
    assert bf16_or_auto(True) is True and bf16_or_auto(False) is False


def test_unknown_precision_is_an_input_error():
    with pytest.raises(InputError, match="fp16"):
        use_bf16("fp16")


def test_lane_pipeline_and_densifier_default_to_auto():
    from apps.lanes.replay import LanePipeline
    from densifier.infer import Densifier

    assert LanePipeline().bf16 == bf16_supported("cpu")
    assert Densifier.load(None).bf16 == bf16_supported("cpu")
