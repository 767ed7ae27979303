"""Inference: Densifier.load/densify, bad weights -> InputError, ONNX export matches torch."""

import numpy as np
import pytest
import torch

from densifier.infer import Densifier
from densifier.registry import build_model
from superlidar.errors import InputError

torch.set_num_threads(1)


def _ckpt(path, width=4, mode="pano", **kw):
    torch.manual_seed(0)
    kwargs = {"width": width, "geometry": "pano" if mode == "pano" else "view",
              "circular": mode == "pano", **kw}
    m = build_model("ours", **kwargs)
    torch.save({"format": "superlidar-densifier/1", "arch": "ours", "kwargs": kwargs, "mode": mode,
                "state_dict": m.state_dict(), "step": 0}, path)
    return m


def _sparse(shape, seed=0):
    rng = np.random.default_rng(seed)
    mask = rng.random(shape) < 0.3
    return (rng.random(shape) * mask).astype(np.float32), ((1 + 20 * rng.random(shape)) * mask).astype(np.float32)


def test_load_and_densify_shapes_dtypes_ranges(tmp_path):
    m = _ckpt(tmp_path / "w.pt")
    d = Densifier.load(tmp_path / "w.pt", precision="fp32")
    I, D = _sparse((32, 64))
    r = d.densify(I, D)
    for a in (r.intensity, r.raw_intensity, r.depth):
        assert a.shape == (32, 64) and a.dtype == np.float32 and np.isfinite(a).all()
    assert 0 <= r.raw_intensity.min() and r.raw_intensity.max() <= 1
    assert 0 <= r.intensity.min() and r.intensity.max() <= 1 and r.depth.min() > 0
    with torch.no_grad():
        ref = m.eval()(torch.from_numpy(I)[None, None], torch.from_numpy(D)[None, None])
    assert np.allclose(r.raw_intensity, ref["intensity"][0, 0].numpy(), atol=1e-5)
    batch = d.densify(np.stack([I, I]), np.stack([D, D]))
    assert batch.intensity.shape == (2, 32, 64)
    assert np.allclose(batch.depth[1], r.depth, atol=1e-4)


def test_bad_weights_and_inputs_are_input_errors(tmp_path):
    _ckpt(tmp_path / "w4.pt", width=4)
    ck = torch.load(tmp_path / "w4.pt", weights_only=True)
    ck["kwargs"]["width"] = 8  # claims another shape than its tensors
    torch.save(ck, tmp_path / "wrong.pt")
    with pytest.raises(InputError, match="do not fit"):
        Densifier.load(tmp_path / "wrong.pt")
    (tmp_path / "corrupt.pt").write_bytes(b"\x00garbage" * 100)
    with pytest.raises(InputError, match="not a readable"):
        Densifier.load(tmp_path / "corrupt.pt")
    torch.save({"hello": 1}, tmp_path / "other.pt")
    with pytest.raises(InputError, match="not a densifier checkpoint"):
        Densifier.load(tmp_path / "other.pt")
    with pytest.raises(InputError, match="no such"):
        Densifier.load(tmp_path / "missing.pt")
    d = Densifier.load(tmp_path / "w4.pt")
    I, D = _sparse((16, 32))
    with pytest.raises(InputError):
        d.densify(I, D[:, :16])
    D[0, 0] = np.nan
    with pytest.raises(InputError):
        d.densify(I, D)


def test_onnx_export_matches_torch(tmp_path):
    pytest.importorskip("onnxscript")
    from densifier.export import export_onnx

    m = _ckpt(tmp_path / "w.pt", width=4)
    res = export_onnx(m, tmp_path / "m.onnx", 32, 64, batch=1, check=True)
    assert (tmp_path / "m.onnx").stat().st_size > 10_000
    import onnx

    ops = {n.op_type for n in onnx.load(str(tmp_path / "m.onnx")).graph.node}
    assert "DeformConv" in ops
    assert max(res["max_abs_diff"].values()) < 1e-4, res


def test_version1_checkpoints_keep_their_dcm(tmp_path):
    """Checkpoints without ``model_version`` (the first shipped weights) rebuild with the DCM
    variant they were trained with; version-2 ones with the current default."""
    _ckpt(tmp_path / "v1.pt")
    assert Densifier.load(tmp_path / "v1.pt").model.dcm.param == "softplus"
    ck = torch.load(tmp_path / "v1.pt", weights_only=True)
    ck["model_version"] = 2
    torch.save(ck, tmp_path / "v2.pt")
    d = Densifier.load(tmp_path / "v2.pt")
    assert d.model.dcm.param == "exp" and d.model.dcm.normal_stride == 4
