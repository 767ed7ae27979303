"""The densifier network: shapes, ranges, the panorama wrap, Eq. 9-10 and the PCA normals."""

import numpy as np
import pytest
import torch

from densifier.model import (SuperDensifier, compensate, pca_normals, smallest_eigvec_sym3,
                             unit_bearings)
from densifier.registry import build_model
from superlidar.intensity import IntensityModel, eta
from superlidar.projection import PanoramicProjection, VirtualCameraRig

torch.set_num_threads(1)  # 2 threads stall badly when the shared cores are busy


def _sparse(b, h, w, seed=0):
    g = torch.Generator().manual_seed(seed)
    mask = (torch.rand(b, 1, h, w, generator=g) < 0.4).float()
    return torch.rand(b, 1, h, w, generator=g) * mask, (0.5 + 30 * torch.rand(b, 1, h, w, generator=g)) * mask


@pytest.mark.parametrize("geometry,h,w", [("pano", 32, 64), ("pano", 24, 60), ("view", 32, 48)])
def test_shapes_and_ranges(geometry, h, w):
    torch.manual_seed(0)
    m = build_model("ours", width=4, geometry=geometry, circular=geometry == "pano").eval()
    I, D = _sparse(2, h, w)
    with torch.no_grad():
        out = m(I, D)
    assert set(out) == {"intensity", "depth", "compensated"}
    for k in out:
        assert out[k].shape == (2, 1, h, w) and out[k].dtype == torch.float32
        assert torch.isfinite(out[k]).all()
    assert out["intensity"].min() >= 0 and out["intensity"].max() <= 1
    assert out["depth"].min() > 0
    assert out["compensated"].min() >= 0


def test_bf16_autocast_runs_and_stays_close():
    torch.manual_seed(0)
    m = SuperDensifier(width=4).eval()
    I, D = _sparse(1, 32, 64)
    with torch.no_grad():
        ref = m(I, D)
        with torch.autocast("cpu", dtype=torch.bfloat16):
            low = m(I, D)
    assert low["intensity"].dtype == torch.float32
    assert (low["intensity"] - ref["intensity"]).abs().max() < 0.05


def test_ablation_switches():
    full = SuperDensifier(width=4)
    no_afm = SuperDensifier(width=4, afm=False)
    no_dcm = SuperDensifier(width=4, dcm=False)
    assert sum(p.numel() for p in no_afm.parameters()) < sum(p.numel() for p in full.parameters())
    with torch.no_grad():
        out = no_dcm(*_sparse(1, 16, 32))
    assert "compensated" not in out and set(out) == {"intensity", "depth"}


def test_passthrough_gate_lets_measured_returns_through():
    """Gate logits saturated open: every measured pixel comes out as measured, empty pixels as the
    network predicts; closed: the network alone (the passthrough-free model's output)."""
    torch.manual_seed(0)
    m = SuperDensifier(width=4, passthrough=True, dcm=False).eval()
    I, D = _sparse(1, 32, 64)
    measured = D > 0
    with torch.no_grad():
        m.head.weight[2:].zero_()
        m.head.bias[2:] = 40.0                       # sigmoid -> 1
        opened = m(I, D)
        m.head.bias[2:] = -40.0                      # sigmoid -> 0
        closed = m(I, D)
    assert torch.allclose(opened["intensity"][measured], I[measured], atol=1e-6)
    assert torch.allclose(opened["depth"][measured], D[measured], atol=1e-5)
    assert torch.equal(opened["intensity"][~measured], closed["intensity"][~measured])
    assert not torch.allclose(closed["intensity"][measured], I[measured], atol=1e-3)
    plain = SuperDensifier(width=4, dcm=False).eval()
    state = {k: (v[:2] if k.startswith("head.") else v) for k, v in m.state_dict().items()}
    plain.load_state_dict(state)
    with torch.no_grad():
        assert torch.allclose(plain(I, D)["intensity"], closed["intensity"], atol=1e-6)


def test_normalized_fill_is_the_mean_of_the_returns_in_each_box():
    """One return of value 0.6 at (5, 0) and one of 0.2 at (5, 3): a 5 x 5 box centred on (5, 1)
    holds both (mean 0.4); centred on (5, 38) it wraps to hold only the first (0.6); centred on
    (5, 20) it holds none (0). A constant field stays constant wherever a return is in reach."""
    from densifier.model import normalized_fill

    x = torch.zeros(1, 1, 12, 40)
    x[0, 0, 5, 0], x[0, 0, 5, 3] = 0.6, 0.2
    f = normalized_fill(x, x > 0, (5,), circular=True)
    assert f.shape == (1, 2, 12, 40)
    assert torch.equal(f[0, 0], (x[0, 0] > 0).float())                  # the mask first
    assert f[0, 1, 5, 1].item() == pytest.approx(0.4)
    assert f[0, 1, 5, 38].item() == pytest.approx(0.6)
    assert f[0, 1, 5, 20].item() == 0.0
    assert normalized_fill(x, x > 0, (5,), circular=False)[0, 1, 5, 38].item() == 0.0
    c = torch.full((1, 2, 16, 40), 0.3)
    v = torch.rand(1, 1, 16, 40, generator=torch.Generator().manual_seed(1)) > 0.8
    g = normalized_fill(c, v, (3, 7), circular=True)[:, 1:]
    assert torch.allclose(g[g > 0], torch.tensor(0.3))
    m = SuperDensifier(width=4, prefill=(5, 11), dcm=False).eval()
    with torch.no_grad():
        assert m(*_sparse(1, 32, 64))["intensity"].shape == (1, 1, 32, 64)


def test_panorama_wraps_in_azimuth():
    """With circular padding, turning the sensor by 16 columns turns every output by 16 columns
    (exactly, up to float rounding): the seam at +-180 deg is invisible to the network."""
    torch.manual_seed(1)
    m = SuperDensifier(width=4).eval()
    I, D = _sparse(1, 32, 64, seed=3)
    with torch.no_grad():
        a = m(I, D)
        b = m(torch.roll(I, 16, -1), torch.roll(D, 16, -1))
    for k in a:
        assert torch.allclose(torch.roll(a[k], 16, -1), b[k], atol=1e-4), k
    zero = SuperDensifier(width=4, circular=False).eval()
    zero.load_state_dict(m.state_dict())
    with torch.no_grad():
        c = zero(I, D)
        d = zero(torch.roll(I, 16, -1), torch.roll(D, 16, -1))
    assert not torch.allclose(torch.roll(c["intensity"], 16, -1), d["intensity"], atol=1e-4)


def test_compensation_is_eq10_computed_in_numpy():
    """L3 from the DCM equals Eq. 9-10 evaluated independently in numpy with the sim's eta(R)
    (superlidar.intensity), for the parameters the DCM predicted."""
    torch.manual_seed(2)
    m = SuperDensifier(width=4).eval()
    I, D = _sparse(1, 32, 64)
    with torch.no_grad():
        out = m(I, D, return_aux=True)
    aux = {k: v.numpy()[0, 0].astype(np.float64) for k, v in out["aux"].items() if k != "normals"}
    L2 = out["intensity"].numpy()[0, 0].astype(np.float64)
    R = np.maximum(out["depth"].numpy()[0, 0].astype(np.float64), 0.1)
    g = (aux["xi"] * R ** 2 + aux["beta"] * R + aux["gamma"]) * np.exp(-aux["lambda"] * R) / eta(R, IntensityModel())
    L3 = L2 * g / (aux["cos_alpha"] * aux["kappa"])
    L3 = np.where(L3 <= 2.0, L3, 2.0 + 2.0 * np.tanh((L3 - 2.0) / 2.0))  # the documented soft bound
    assert np.allclose(out["compensated"].numpy()[0, 0], L3, rtol=1e-4, atol=1e-6)
    assert (aux["xi"] > 0).all() and (aux["kappa"] > 0).all() and (aux["lambda"] >= 0).all()
    assert (aux["cos_alpha"] >= 0.1).all() and (aux["cos_alpha"] <= 1).all()


def test_compensate_hand_values():
    """Eq. 10 at one pixel by hand: L2 = 0.2, R = 10, cos = 0.5, xi = 0.01, beta = 0.1,
    gamma = 1, lambda = 0.02, kappa = 2, eta = 0.8 -> g = (1 + 1 + 1) e^-0.2 / 0.8."""
    t = lambda v: torch.tensor([[[[v]]]], dtype=torch.float64)  # noqa: E731
    L3 = compensate(t(0.2), t(10.0), t(0.5), t(0.01), t(0.1), t(1.0), t(0.02), t(2.0), t(0.8))
    assert float(L3) == pytest.approx(0.2 * 3.0 * np.exp(-0.2) / 0.8 / (0.5 * 2.0), rel=1e-12)


def test_model_starts_at_the_physical_inverse():
    """At initialisation the DCM undoes Eq. 6: L3 ~ L2 * 255 R^2 / (C eta(R) cos alpha)."""
    m = SuperDensifier(width=4)
    R = torch.full((1, 1, 8, 8), 12.0)
    with torch.no_grad():
        xi, beta, gamma, lam, kappa = m.dcm.parameters_from(torch.full_like(R, 0.3), R, torch.ones_like(R))
    C = IntensityModel().C
    assert float(xi.mean()) == pytest.approx(255.0 / C, rel=0.05)
    assert float(kappa.mean()) == pytest.approx(1.0, rel=0.05)
    assert float((beta * 12 + gamma).mean()) < 0.01 * float((xi * 144).mean())


def test_smallest_eigenvector_matches_lapack():
    rng = np.random.default_rng(0)
    A = rng.normal(size=(500, 3, 3))
    A = A @ A.transpose(0, 2, 1)
    c = torch.from_numpy(np.stack([A[:, 0, 0], A[:, 1, 1], A[:, 2, 2], A[:, 0, 1], A[:, 0, 2], A[:, 1, 2]], -1))
    v = smallest_eigvec_sym3(c).numpy()
    w, V = np.linalg.eigh(A)
    assert np.abs(np.abs((v * V[:, :, 0]).sum(-1)) - 1).max() < 1e-6


def _plane_depth(bearings_hw3, n, d):
    t = d / (bearings_hw3 @ n)
    return np.where((t > 0) & (t < 60), t, 0.0)


@pytest.mark.parametrize("geometry", ["pano", "view"])
def test_normals_of_a_backprojected_plane(geometry):
    """Back-project the depth image of the plane n.x = d (analytic ranges) and the PCA normals
    are n; cos(alpha) is |bearing . n|."""
    from scipy.ndimage import binary_erosion

    if geometry == "pano":
        proj = PanoramicProjection(width=256, height=64)
        b = proj.pixel_bearings()
    else:
        b = VirtualCameraRig(width=96, height=64, yaws_deg=(0,)).pixel_bearings("front")
    n = np.array([0.3, -0.5, 0.8]) if geometry == "pano" else np.array([-0.9, 0.2, 0.3])
    n /= np.linalg.norm(n)
    depth = _plane_depth(b, n, -3.0 if geometry == "pano" else -4.0)
    inner = binary_erosion(depth > 0, iterations=3)
    assert inner.sum() > 500
    pts = torch.from_numpy((b * depth[..., None]).transpose(2, 0, 1)[None].astype(np.float32))
    circ = geometry == "pano"
    exact = pca_normals(pts, circ, 3, 1)[0].numpy().transpose(1, 2, 0)
    assert np.abs(np.abs(exact @ n) - 1)[inner].max() < 1e-4
    for stride in (2, 4):
        blocks = pca_normals(pts, circ, 3, stride)[0].numpy().transpose(1, 2, 0)
        assert np.median(np.abs(np.abs(blocks @ n) - 1)[binary_erosion(inner, iterations=stride)]) < 1e-5
    # cos(alpha) through the DCM, with the model's own bearings buffer
    m = SuperDensifier(width=4, geometry=geometry, circular=circ)
    m.dcm.normal_stride = 1
    bb = torch.from_numpy(unit_bearings(geometry, *depth.shape, hfov_deg=90.0))[None]
    assert np.allclose(bb[0].numpy().transpose(1, 2, 0), b, atol=1e-6)
    with torch.no_grad():
        _, aux = m.dcm(torch.full((1, 1) + depth.shape, 0.5), torch.from_numpy(depth[None, None]).float(), bb)
    cos = aux["cos_alpha"][0, 0].numpy()
    want = np.clip(np.abs(b @ n), 0.1, 1.0)
    assert np.abs(cos - want)[inner].max() < 1e-3  # fp32 depth and bearings, ranges to 60 m


def test_cat_wrap_w_is_the_concatenation_then_the_wrap():
    from densifier.model import cat_wrap_w, wrap_w

    a, b = torch.rand(2, 3, 4, 10), torch.rand(2, 2, 4, 10).contiguous(memory_format=torch.channels_last)
    for p in (0, 1, 3):
        out = cat_wrap_w([a, b], p)
        assert torch.equal(out, wrap_w(torch.cat([a, b], 1), p))
        assert out.is_contiguous(memory_format=torch.channels_last)


def test_the_panorama_at_inference_is_the_panorama_in_training():
    """Without autograd the decoder concatenates and wraps its input in one copy; the outputs
    are those of the path training takes."""
    from densifier.model import SuperDensifier

    torch.manual_seed(0)
    m = SuperDensifier(width=4, circular=True, geometry="pano").eval()
    inten = torch.rand(1, 1, 32, 72) * (torch.rand(1, 1, 32, 72) < 0.3)
    depth = (1 + 20 * torch.rand(1, 1, 32, 72)) * (inten > 0)
    with torch.inference_mode():
        fast = m(inten, depth)
    slow = m(inten, depth)                              # grad enabled: torch.cat, then the wrap
    for k in ("intensity", "depth", "compensated"):
        assert torch.allclose(fast[k], slow[k].detach(), atol=1e-6), k
