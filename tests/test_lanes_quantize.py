"""The int8 lane backbone: close to fp32, calibrated once and rebuilt from the saved observers,
tied to the weights it was measured on, and chosen by ``--precision auto`` only where it fits."""

import numpy as np
import pytest
import torch

from apps.lanes.model import build_model, encode_input, load_checkpoint, save_checkpoint
from apps.lanes.quantize import calibrate, calibration_path, load_calibration, quantize_model
from densifier.int8 import sha256
from apps.lanes.synthetic import draw_lane_image
from superlidar.cli import main
from superlidar.errors import InputError
from superlidar.precision import bf16_supported

from test_lanes_pipeline import H, W, make_dataset


def lane_inputs(n, seed, h=240, w=480):
    rng = np.random.default_rng(seed)
    return [encode_input(*draw_lane_image(rng, h, w)[:2]) for _ in range(n)]


@pytest.fixture(scope="module")
def shipped():
    from apps.lanes.replay import WEIGHTS

    model, _ = load_checkpoint(WEIGHTS)
    return WEIGHTS, model.fuse_for_inference()


def test_the_shipped_calibration_belongs_to_the_shipped_weights(shipped):
    weights, _ = shipped
    assert calibration_path(weights).is_file()
    saved = torch.load(calibration_path(weights), weights_only=True)
    assert saved["weights_sha256"] == sha256(weights)    # recalibrate when the weights change
    assert load_calibration(weights) is not None


def test_int8_backbone_agrees_with_fp32_on_the_shipped_model(shipped):
    weights, fp32 = shipped
    int8, _ = load_checkpoint(weights)
    quantize_model(int8.fuse_for_inference(), load_calibration(weights))
    x = torch.from_numpy(np.stack(lane_inputs(2, seed=5)))
    with torch.no_grad():
        a, b = fp32(x), int8(x)
    assert isinstance(int8.conv1, torch.nn.Identity)
    assert any(".quantized." in type(m).__module__ for m in int8.backbone.modules())
    pa, pb = torch.softmax(a["logits"], -1)[..., 1], torch.softmax(b["logits"], -1)[..., 1]
    top = torch.topk(pa, 20, dim=-1).indices           # the anchors that become lanes
    assert torch.allclose(pa.gather(1, top), pb.gather(1, top), atol=0.1)
    dx = (a["xs"] - b["xs"]).gather(1, top[..., None].expand(-1, -1, a["xs"].shape[-1])).abs()
    assert float(dx.median()) < 2.0                    # pixels, at 480 wide


def test_saved_observers_rebuild_the_same_int8_network():
    torch.manual_seed(0)
    model = build_model("resnet18", img_h=H, img_w=W).fuse_for_inference()
    xs = lane_inputs(3, seed=1, h=H, w=W)
    observers = calibrate(model, xs)
    q1 = quantize_model(build_copy(model), observers)
    q2 = quantize_model(build_copy(model), {k: v.clone() for k, v in observers.items()})
    x = torch.from_numpy(xs[0])[None]
    with torch.no_grad():
        assert torch.equal(q1(x)["xs"], q2(x)["xs"])
    with pytest.raises(InputError, match="does not fit"):
        quantize_model(build_copy(model), dict(list(observers.items())[:-4]))


def build_copy(model):
    import copy

    return copy.deepcopy(model)


def test_quantize_command_and_precision_choice(tmp_path, capsys):
    from apps.lanes.replay import LanePipeline

    make_dataset(tmp_path / "ds")
    torch.manual_seed(0)
    weights = tmp_path / "tiny.pt"
    save_checkpoint(weights, build_model("resnet18", img_h=H, img_w=W), sources=["sparse"],
                    projection={"views": {"width": W, "height": H}})
    assert LanePipeline(weights, source="sparse", precision="auto").precision == \
        ("bf16" if bf16_supported("cpu") else "fp32")         # no calibration yet
    with pytest.raises(InputError, match="no int8 calibration"):
        LanePipeline(weights, source="sparse", precision="int8")

    assert main(["quantize", "lanes", "--data", str(tmp_path / "ds"), "--weights", str(weights),
                 "--views", "4", "--threads", "1"]) == 0
    assert calibration_path(weights).is_file() and "4 sparse train views" in capsys.readouterr().out
    pipe = LanePipeline(weights, source="sparse", precision="int8")
    assert pipe.precision == "int8" and not pipe.bf16
    lanes, ms = pipe.detect(*draw_lane_image(np.random.default_rng(2), H, W)[:2])
    assert isinstance(lanes, list) and ms > 0
    if not bf16_supported("cpu"):
        assert LanePipeline(weights, source="sparse").precision == "int8"
    assert LanePipeline(weights, source="sparse", precision="fp32").precision == "fp32"

    # new weights: the old calibration no longer counts
    save_checkpoint(weights, build_model("resnet18", img_h=H, img_w=W, conf_threshold=0.4),
                    sources=["sparse"], projection={"views": {"width": W, "height": H}})
    assert load_calibration(weights) is None
    assert main(["lanes", "x.bag", "--out", str(tmp_path / "o"), "--weights", str(weights),
                 "--precision", "int8"]) == 2
    assert "no int8 calibration" in capsys.readouterr().err
    assert main(["quantize", "lanes", "--data", str(tmp_path / "ds"), "--views", "0"]) == 2
