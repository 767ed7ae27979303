"""densifier.baselines: each baseline densifies a tiny synthetic panorama better than the sparse
input; IP-basic's selection rules (nearest surface wins, intensity travels with its depth, azimuth
wrap) on hand-built images."""

import numpy as np
import pytest
import torch

from densifier.baselines import ip_basic


def _panorama(h=32, w=96, keep=0.3, seed=0):
    """Planes with texture: a wall (top half, 8-10 m, 8-px checker 0.2/0.7) over a ground plane
    (bottom half, 3-8 m, stripes 0.3/0.6); ``keep`` of the pixels kept as the sparse input."""
    r, c = np.mgrid[:h, :w]
    wall = r < h // 2
    depth = np.where(wall, 9.0 + np.cos(2 * np.pi * c / w), 8.0 - 5.0 * (r - h // 2) / (h // 2))
    inten = np.where(wall, np.where(((r // 8) + (c // 8)) % 2 == 0, 0.2, 0.7),
                     np.where((c // 6) % 2 == 0, 0.3, 0.6))
    keep_mask = np.random.default_rng(seed).random((h, w)) < keep
    return (np.where(keep_mask, inten, 0).astype(np.float32), np.where(keep_mask, depth, 0).astype(np.float32),
            inten.astype(np.float32), depth.astype(np.float32))


def _rmse(a, b):
    return float(np.sqrt(np.mean((a - b) ** 2)))   # the GT is dense: masked = all pixels


@pytest.mark.parametrize("mode", ["fast", "multiscale"])
@pytest.mark.parametrize("wrap", [False, True])
def test_ip_basic_improves_on_sparse(mode, wrap):
    si, sd, gi, gd = _panorama()
    oi, od = ip_basic(si, sd, wrap=wrap, mode=mode)
    assert oi.shape == gi.shape and oi.dtype == np.float32
    assert _rmse(oi, gi) < 0.75 * _rmse(si, gi)   # nearest-surface selection shifts texture edges
    assert _rmse(od, gd) < 0.2 * _rmse(sd, gd)
    # every output intensity is one of the input returns' values (carried, never blended)
    assert np.isin(oi[oi > 0], np.float32([0.2, 0.3, 0.6, 0.7])).all()


def test_ip_basic_single_return_spreads_its_values():
    inten, depth = np.zeros((15, 15), np.float32), np.zeros((15, 15), np.float32)
    inten[7, 7], depth[7, 7] = 0.42, 12.5
    oi, od = ip_basic(inten, depth)
    filled = od > 0
    assert filled[7, 7] and filled.sum() >= 9
    np.testing.assert_allclose(oi[filled], 0.42)
    np.testing.assert_allclose(od[filled], 12.5, atol=1e-3)


def test_ip_basic_nearest_surface_wins():
    # even columns observed: left half a near wall (5 m, I = 0.2), right half a far one (20 m, 0.9)
    h, w = 12, 64
    inten, depth = np.zeros((h, w), np.float32), np.zeros((h, w), np.float32)
    cols = np.arange(0, w, 2)
    near, far = cols[cols < 32], cols[cols >= 32]
    inten[:, near], depth[:, near] = 0.2, 5.0
    inten[:, far], depth[:, far] = 0.9, 20.0
    oi, od = ip_basic(inten, depth)
    # column 31 lies between a near (30) and a far (32) return: the near surface takes it
    assert np.all(oi[2:-2, 31] == np.float32(0.2))
    assert np.allclose(od[2:-2, 31], 5.0, atol=1e-3)
    assert np.all(oi[2:-2, 40] == np.float32(0.9))


def test_ip_basic_wraps_in_azimuth_only_when_asked():
    h, w = 16, 64
    inten, depth = np.zeros((h, w), np.float32), np.zeros((h, w), np.float32)
    inten[:, :2], depth[:, :2] = 0.7, 10.0
    oi_wrap, _ = ip_basic(inten, depth, wrap=True)
    oi_flat, _ = ip_basic(inten, depth, wrap=False)
    assert np.all(oi_wrap[:, -1] == np.float32(0.7))   # the seam: column 63 touches column 0
    assert np.all(oi_flat[:, -1] == 0.0)               # 62 columns away without the wrap
    assert np.all(oi_flat[:, 2] == np.float32(0.7))


def _train(model, si, sd, gi, gd, steps, lr=3e-3):
    torch.manual_seed(0)
    ti = torch.from_numpy(si)[None, None]
    td = torch.from_numpy(sd)[None, None]
    yi = torch.from_numpy(gi)[None, None]
    yd = torch.from_numpy(gd)[None, None]
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    model.train()
    for _ in range(steps):
        out = model(ti, td)
        loss = ((out["intensity"] - yi) ** 2).mean() + ((out["depth"] - yd) / 50.0).pow(2).mean()
        if "compensated" in out:
            loss = loss + ((out["compensated"] - yi) ** 2).mean()
        opt.zero_grad()
        loss.backward()
        opt.step()
    model.eval()
    with torch.no_grad():
        out = model(ti, td)
    return {k: v[0, 0].numpy() for k, v in out.items()}


@pytest.mark.parametrize("name", ["s2d", "pncnn", "lidarnet", "released"])
def test_learned_baseline_improves_on_sparse_after_a_few_steps(name):
    from densifier.baselines.lidarnet import LidarNet
    from densifier.baselines.pncnn import PNCNN
    from densifier.baselines.released import ReleasedNet
    from densifier.baselines.s2d import SparseToDense

    torch.set_num_threads(1)   # one thread: robust on a shared, loaded CPU
    torch.manual_seed(0)
    make = {"s2d": lambda: SparseToDense(width=8, resnet=18, circular=True),
            "pncnn": lambda: PNCNN(width=8, circular=True),
            "lidarnet": lambda: LidarNet(width=8, resnet=18, circular=True),
            "released": lambda: ReleasedNet(width=8, resnet=18, circular=True)}[name]
    model = make()
    si, sd, gi, gd = _panorama()
    out = _train(model, si, sd, gi, gd, steps=40)
    assert out["intensity"].shape == gi.shape
    assert _rmse(out["intensity"], gi) < 0.6 * _rmse(si, gi)
    assert _rmse(out["depth"], gd) < 0.8 * _rmse(sd, gd)
    if name == "released":
        assert set(out) == {"intensity", "depth", "compensated"}


def test_s2d_at_width_64_is_torchvision_resnet34_sized():
    import torchvision

    from densifier.baselines._common import resnet_layers

    ref = torchvision.models.resnet34(weights=None)
    n_ref = sum(p.numel() for lay in (ref.layer1, ref.layer2, ref.layer3, ref.layer4) for p in lay.parameters())
    assert sum(p.numel() for p in resnet_layers(64, 34).parameters()) == n_ref


@pytest.mark.parametrize("hw", [(30, 100), (33, 65)])
def test_learned_baselines_take_any_size(hw):
    from densifier.baselines.pncnn import PNCNN
    from densifier.baselines.s2d import SparseToDense

    x = torch.rand(1, 1, *hw)
    for m in (SparseToDense(width=4, resnet=18), PNCNN(width=4, circular=True)):
        with torch.no_grad():
            out = m.eval()(x, x * 10)
        assert out["intensity"].shape == x.shape and out["depth"].shape == x.shape


def test_pncnn_normalized_conv_by_hand():
    # one 3 x 3 nconv with all-equal weights = confidence-weighted mean of the 3 x 3 window
    from densifier.baselines.pncnn import NConv2d

    nc = NConv2d(1, 1, 3)
    with torch.no_grad():
        nc.raw.fill_(1.0)
        nc.bias.zero_()
    x = torch.zeros(1, 1, 3, 3)
    c = torch.zeros(1, 1, 3, 3)
    x[0, 0, 0, 0], c[0, 0, 0, 0] = 2.0, 1.0
    x[0, 0, 2, 2], c[0, 0, 2, 2] = 5.0, 3.0
    xo, co = nc(x, c)
    assert xo[0, 0, 1, 1].item() == pytest.approx((2 * 1 + 5 * 3) / 4)
    assert co[0, 0, 1, 1].item() == pytest.approx(4 / 9)


def test_pncnn_intensity_is_not_averaged_with_depth():
    """With the biases zeroed, a constant intensity comes out as that constant (a normalized
    convolution of a constant is the constant) whatever the depths: they are never mixed."""
    from densifier.baselines.pncnn import NConv2d, PNCNN

    torch.manual_seed(0)
    m = PNCNN(width=4).eval()
    with torch.no_grad():
        for mod in m.modules():
            if isinstance(mod, NConv2d):
                mod.bias.zero_()
    g = torch.Generator().manual_seed(1)
    mask = (torch.rand(1, 1, 32, 48, generator=g) < 0.3).float()
    inten = 0.3 * mask
    outs = []
    for scale in (5.0, 40.0):
        depth = mask * (1.0 + scale * torch.rand(1, 1, 32, 48, generator=g))
        with torch.no_grad():
            outs.append(m(inten, depth)["intensity"])
    for o in outs:
        assert torch.allclose(o, torch.full_like(o, 0.3), atol=1e-5)
    assert torch.allclose(outs[0], outs[1], atol=1e-6)
