"""`bench lanes`' image-source column: the lane model fed our densified view, IP-basic's fill or
the sparse fused view, every source scored on the same drive and the same labels."""

import json

import numpy as np
import pytest

from superlidar.cli import main


@pytest.fixture(scope="module")
def tiny_lanes(tmp_path_factory):
    """A small random lane model (ResNet-18, 200 anchors) at the shipped view size."""
    import torch

    from apps.lanes.model import LaneATT, LaneATTConfig, save_checkpoint

    torch.manual_seed(0)
    path = tmp_path_factory.mktemp("lanes") / "lanes.pt"
    save_checkpoint(path, LaneATT(LaneATTConfig(backbone="resnet18", topk_anchors=200)))
    return path


def test_each_source_feeds_its_own_view(tiny_lanes):
    from apps.lanes.sources import source_pipeline
    from densifier.baselines import ip_basic
    from superlidar.projection import VirtualCameraRig
    from types import SimpleNamespace

    rng = np.random.default_rng(3)
    n = 4000      # points ahead of the sensor, a sparse front view
    xyz = np.stack([rng.uniform(2, 30, n), rng.uniform(-10, 10, n), rng.uniform(-1.7, 3, n)], 1)
    fused = SimpleNamespace(xyz=xyz.astype(np.float32), intensity=rng.uniform(0, 150, n).astype(np.float32))
    proj = VirtualCameraRig().project_view(fused.xyz, fused.intensity, "front")
    assert 0 < (proj.depth > 0).mean() < 0.2
    fr = source_pipeline("sparse", tiny_lanes).process(fused)
    np.testing.assert_array_equal(fr.intensity, proj.intensity)
    np.testing.assert_array_equal(fr.depth, proj.depth)
    fr = source_pipeline("ip_basic", tiny_lanes).process(fused)
    want_i, want_d = ip_basic(proj.intensity, proj.depth)
    np.testing.assert_array_equal(fr.intensity, want_i)
    np.testing.assert_array_equal(fr.depth, want_d)
    assert (fr.depth > 0).mean() > 2 * (proj.depth > 0).mean()     # filled
    fr = source_pipeline("ours", tiny_lanes).process(fused)
    assert (fr.depth > 0).mean() > 0.5 and not np.array_equal(fr.intensity, want_i)


def test_bench_lanes_has_a_source_column(tiny_lanes, tmp_path, capsys):
    js = tmp_path / "lanes.json"
    code = main(["bench", "lanes", "--weights", str(tiny_lanes), "--threads", "1",
                 "--set", "scenarios=[night]", "--set", "duration=0.7", "--json", str(js)])
    assert code == 0
    out = capsys.readouterr().out
    runs = json.loads(js.read_text())["runs"]
    assert [r["source"] for r in runs] == ["ours", "ip_basic", "sparse"]
    # 7 sweeps, 5 fused a frame: 3 frames, the same drive for each source
    assert [r["frames"] for r in runs] == [3, 3, 3] and {r["scenario"] for r in runs} == {"night"}
    assert len({r["street_seed"] for r in runs}) == 1
    assert all(0 <= r["accuracy"] <= 1 for r in runs)
    head = next(l for l in out.splitlines() if l.startswith("scenario"))
    assert head.split()[:3] == ["scenario", "source", "accuracy"]
    rows = [l.split() for l in out.splitlines() if l.startswith("night ")]
    assert [r[1] for r in rows] == ["ours", "ip_basic", "sparse"]


@pytest.mark.parametrize("extra, words", [
    (["--set", "sources=[]"], "sources must name each"),
    (["--set", "sources=[ours,ours]"], "sources must name each"),
    (["--set", "sources=[magic]"], "magic"),
    (["--data", "nothing", "--set", "sources=[sparse]"], "sources apply to the fresh drives"),
])
def test_bad_sources_are_one_line_exit_2(extra, words, tmp_path, capsys):
    code = main(["bench", "lanes", "--json", str(tmp_path / "j.json"), *extra])
    err = capsys.readouterr().err
    assert code == 2 and err.strip().count("\n") == 0 and words in err
    assert not (tmp_path / "j.json").exists()
