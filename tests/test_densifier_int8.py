"""The densifier's U-Net blocks in int8: close to fp32, rebuilt from a saved calibration by
`Densifier.load(precision="int8")`, and for the panorama still wrapping in azimuth."""

import numpy as np
import pytest
import torch

from densifier.infer import SHIPPED, Densifier
from densifier.int8 import INT8_BLOCKS, calibration_path, load_calibration, sha256
from superlidar.cli import main
from superlidar.errors import InputError

from test_densifier_infer import _ckpt, _sparse
from test_lanes_pipeline import H, W, make_dataset


def test_the_shipped_views_calibration_belongs_to_the_shipped_weights():
    saved = torch.load(calibration_path(SHIPPED["views"]), weights_only=True)
    assert saved["weights_sha256"] == sha256(SHIPPED["views"])   # recalibrate when they change
    assert load_calibration(SHIPPED["views"]) is not None


def test_int8_views_densifier_agrees_with_fp32_on_shipped_weights():
    fp = Densifier.load(None, mode="views", precision="fp32")
    q = Densifier.load(None, mode="views", precision="int8")
    assert q.precision == "int8" and fp.precision == "fp32"
    for name in INT8_BLOCKS:                                   # the inner blocks are int8 ...
        kind, i = name.split(".")
        assert any(".quantized." in type(m).__module__ for m in getattr(q.model, kind)[int(i)].modules())
    assert type(q.model.enc[0]) is type(fp.model.enc[0])        # ... the full-resolution ones not
    I, D = _sparse((96, 192), seed=3)
    a, b = fp.densify(I, D), q.densify(I, D)
    assert np.abs(a.raw_intensity - b.raw_intensity).mean() < 0.01
    assert np.abs(a.depth - b.depth).mean() < 0.05 * a.depth.mean()


def test_quantize_densifier_command_and_load(tmp_path, capsys):
    make_dataset(tmp_path / "ds")
    weights = tmp_path / "views.pt"
    _ckpt(weights, width=4, mode="views")
    with pytest.raises(InputError, match="no int8 calibration"):
        Densifier.load(weights, precision="int8")
    assert main(["quantize", "densifier", "--data", str(tmp_path / "ds"), "--weights", str(weights),
                 "--views", "3", "--threads", "1"]) == 0
    assert "3 train views" in capsys.readouterr().out
    q = Densifier.load(weights, precision="int8")
    fp = Densifier.load(weights, precision="fp32")
    I, D = _sparse((H, W), seed=4)
    a, b = fp.densify(I, D), q.densify(I, D)
    assert a.intensity.shape == b.intensity.shape == (H, W) and np.isfinite(b.depth).all()
    assert np.abs(a.raw_intensity - b.raw_intensity).mean() < 0.02
    # other weights in the same place: the calibration no longer counts
    _ckpt(weights, width=4, mode="views", afm=False)
    assert load_calibration(weights) is None
    assert main(["quantize", "densifier", "--data", str(tmp_path / "ds"), "--views", "0"]) == 2


def test_the_panorama_quantizes_and_still_wraps(tmp_path):
    """All eight U-Net blocks and the DCM's CNN of a panorama model in int8: close to fp32, and,
    on a width the network's four halvings divide, rolling the input in azimuth by 16 columns
    rolls the output (L2, D2 and the compensated L3) by 16."""
    from densifier.int8 import ALL_BLOCKS, calibrate_densifier, calibration_blocks, save_calibration

    weights = tmp_path / "pano.pt"
    _ckpt(weights, width=4, mode="pano")
    fp = Densifier.load(weights, precision="fp32")
    I, D = _sparse((32, 64), seed=5)
    observers = calibrate_densifier(fp.model, [(I, D), _sparse((32, 64), seed=6)], ALL_BLOCKS)
    assert calibration_blocks(observers) == list(ALL_BLOCKS)
    save_calibration(weights, observers, blocks=list(ALL_BLOCKS))
    q = Densifier.load(weights, precision="int8")
    assert q.precision == "int8"
    for name in ALL_BLOCKS:
        part = q.model.dcm.int8_cnn if name == "dcm" else getattr(q.model, name.split(".")[0])[int(name[-1])]
        assert any(".quantized." in type(m).__module__ for m in part.modules())
    a, b = fp.densify(I, D), q.densify(I, D)
    assert np.abs(a.raw_intensity - b.raw_intensity).mean() < 0.02
    rolled = q.densify(np.roll(I, 16, -1), np.roll(D, 16, -1))
    np.testing.assert_allclose(rolled.raw_intensity, np.roll(b.raw_intensity, 16, -1), atol=1e-4)
    np.testing.assert_allclose(rolled.depth, np.roll(b.depth, 16, -1), rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(rolled.intensity, np.roll(b.intensity, 16, -1), atol=1e-4)
    assert np.abs(a.intensity - b.intensity).mean() < 0.05
    # a zero-padding int8 graph would not wrap: the seam columns would differ
    assert np.abs(b.raw_intensity[:, :2] - a.raw_intensity[:, :2]).mean() < 0.05


def test_quantize_densifier_refuses_unknown_blocks(tmp_path):
    make_dataset(tmp_path / "ds")
    weights = tmp_path / "views.pt"
    _ckpt(weights, width=4, mode="views")
    assert main(["quantize", "densifier", "--data", str(tmp_path / "ds"), "--weights", str(weights),
                 "--blocks", "enc.7"]) == 2
    assert not calibration_path(weights).exists()
    # the lane dataset has no panoramas
    _ckpt(tmp_path / "pano.pt", width=4, mode="pano")
    assert main(["quantize", "densifier", "--data", str(tmp_path / "ds"), "--weights",
                 str(tmp_path / "pano.pt")]) == 2


def test_a_stale_lane_calibration_is_named_once_and_auto_runs_fp32(tmp_path, capsys):
    import shutil

    from apps.lanes.model import build_model, save_checkpoint
    from apps.lanes.replay import LanePipeline
    from superlidar.precision import bf16_supported

    if bf16_supported("cpu"):
        pytest.skip("auto is bf16 on this CPU")
    weights = tmp_path / "tiny.pt"
    save_checkpoint(weights, build_model("resnet18", img_h=H, img_w=W), sources=["sparse"],
                    projection={"views": {"width": W, "height": H}})
    shutil.copy(calibration_path(SHIPPED["views"]), calibration_path(weights))  # someone else's
    assert LanePipeline(weights, source="sparse").precision == "fp32"
    err = capsys.readouterr().err
    assert err.count("was made for other weights") == 1 and "tiny.pt" in err


def test_auto_is_int8_where_bf16_is_emulated_and_a_calibration_lies_beside(tmp_path):
    """`auto` picks int8 on a CPU without native bf16 where the weights have a calibration (as
    the shipped panorama and views weights do), fp32 where not; the lane datasets and training
    keep float views whatever lies beside the weights."""
    from apps.lanes.data import load_densifier
    from densifier.int8 import calibrate_densifier, save_calibration
    from superlidar.precision import bf16_supported

    if bf16_supported("cpu"):
        pytest.skip("auto is bf16 on this CPU")
    weights = tmp_path / "pano.pt"
    _ckpt(weights, width=4, mode="pano")
    assert Densifier.load(weights).precision == "fp32"
    save_calibration(weights, calibrate_densifier(Densifier.load(weights).model, [_sparse((32, 64))]))
    assert Densifier.load(weights).precision == "int8"
    assert Densifier.load(weights, precision="fp32").precision == "fp32"
    assert Densifier.load(None, mode="pano").precision == "int8"        # the shipped calibration
    assert load_densifier(None).precision == "fp32" and load_densifier(None, int8=True).precision == "int8"
