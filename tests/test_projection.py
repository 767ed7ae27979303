"""Projections against pixels worked out by hand from the paper's formulas (DESIGN.md)."""

import numpy as np
import pytest

from superlidar.projection import PanoramicProjection, VirtualCameraRig


def direction(az_deg, el_deg, r=10.0):
    az, el = np.deg2rad(az_deg), np.deg2rad(el_deg)
    return r * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])


def single_pixel(proj):
    rc = np.argwhere(proj.mask)
    assert len(rc) == 1
    return tuple(int(v) for v in rc[0])


# (azimuth, elevation) -> (row, col) by hand: col = floor((180 - az)/360*1380),
# row = floor((52 - el)/59*240)
PANO_CASES = [
    ((0.0, 0.0), (211, 690)),        # 52/59*240 = 211.53; 180/360*1380 = 690
    ((90.0, 10.0), (170, 345)),      # 42/59*240 = 170.85; 90/360*1380 = 345
    ((-90.0, 30.0), (89, 1035)),     # 22/59*240 = 89.49; 270/360*1380 = 1035
    ((179.9, 0.0), (211, 0)),        # 0.1/360*1380 = 0.38
    ((-179.9, 0.0), (211, 1379)),    # 359.9/360*1380 = 1379.6: the wrap at +/-180 deg
    ((45.0, 51.9), (0, 517)),        # top edge: 0.1/59*240 = 0.41; 135/360*1380 = 517.5
    ((45.0, -6.9), (239, 517)),      # bottom edge: 58.9/59*240 = 239.59
]


@pytest.mark.parametrize("angles,pixel", PANO_CASES)
def test_panorama_pixel_matches_paper_formula(angles, pixel):
    proj = PanoramicProjection().project(direction(*angles)[None], np.array([100.0]))
    assert single_pixel(proj) == pixel
    assert proj.intensity[pixel] == pytest.approx(100.0 / 255.0)
    assert proj.depth[pixel] == pytest.approx(10.0, abs=1e-5)


@pytest.mark.parametrize("el", [52.1, -7.1, 80.0, -30.0])
def test_panorama_drops_points_outside_vertical_fov(el):
    proj = PanoramicProjection().project(direction(10.0, el)[None], np.array([50.0]))
    assert not proj.mask.any()


def test_panorama_azimuth_180_is_column_zero():
    proj = PanoramicProjection().project(np.array([[-5.0, 0.0, 0.0]]), np.array([1.0]))
    assert single_pixel(proj) == (211, 0)


def test_max_range_drops_far_points():
    proj = PanoramicProjection(max_range=20.0).project(
        np.stack([direction(0, 0, 19.0), direction(50, 0, 21.0)]), np.array([1.0, 2.0]))
    assert proj.mask.sum() == 1 and proj.depth[proj.mask][0] == pytest.approx(19.0, abs=1e-4)


@pytest.mark.parametrize("near_first", [True, False])
def test_nearest_point_wins(near_first):
    near, far = direction(20, 5, 4.0), direction(20, 5, 12.0)
    pts = np.stack([near, far] if near_first else [far, near])
    inten = np.array([30.0, 200.0] if near_first else [200.0, 30.0])
    proj = PanoramicProjection().project(pts, inten)
    px = single_pixel(proj)
    assert proj.depth[px] == pytest.approx(4.0, abs=1e-5)
    assert proj.intensity[px] == pytest.approx(30.0 / 255.0)
    assert proj.index[px] == (0 if near_first else 1)


def test_panorama_backprojection_returns_points_within_pixel_quantisation():
    rng = np.random.default_rng(0)
    n = 3000
    az = rng.uniform(-180, 180, n)
    el = rng.uniform(-6.9, 51.9, n)
    r = rng.uniform(1, 40, n)
    pts = np.stack([direction(a, e, d) for a, e, d in zip(az, el, r)])
    pano = PanoramicProjection()
    proj = pano.project(pts, np.full(n, 10.0))
    back = pano.backproject(proj.depth)
    won = proj.index[proj.mask]
    err = np.linalg.norm(back[proj.mask] - pts[won], axis=1)
    # half a pixel diagonal: 0.5 * hypot(360/1380, 59/240) deg
    half_diag = np.deg2rad(0.5 * np.hypot(360 / 1380, 59 / 240))
    assert np.all(err <= r[won] * half_diag + 1e-4)
    again = pano.project(back[proj.mask], np.full(int(proj.mask.sum()), 10.0))
    assert np.array_equal(again.mask, proj.mask)


# Virtual cameras: f_x = 480 / (2 tan 45 deg) = 240, c_x = 240;
# view frame of yaw a: points rotated by -a about z; col = floor(-240 y/x + 240),
# row = floor(239 - (atan2(z, x) + 7)/59*240).
VIEW_CASES = [
    ("front", (10.0, 2.1, 0.0), (210, 189)),     # -240*0.21+240 = 189.6; 239-28.47 = 210.5
    ("front", (10.0, -2.1, 0.0), (210, 290)),    # 290.4
    ("front", (10.0, 0.0, np.tan(np.deg2rad(20)) * 10.0), (129, 240)),  # 239-109.83
    ("left", (-2.1, 10.0, 0.0), (210, 189)),     # view frame (y, -x) = (10, 2.1)
    ("back", (-10.0, 2.1, 0.0), (210, 290)),     # view frame (-x, -y) = (10, -2.1)
    ("right", (2.1, -10.0, 0.0), (210, 189)),    # view frame (-y, x) = (10, 2.1)
    ("front", (10.0, -9.99, 0.0), (210, 479)),   # right edge: 479.76
]


@pytest.mark.parametrize("name,point,pixel", VIEW_CASES)
def test_virtual_camera_pixel_matches_paper_formula(name, point, pixel):
    views = VirtualCameraRig().project(np.array([point]), np.array([77.0]))
    assert single_pixel(views[name]) == pixel
    assert views[name].intensity[pixel] == pytest.approx(77.0 / 255.0)
    assert views[name].depth[pixel] == pytest.approx(np.linalg.norm(point), abs=1e-4)
    assert sum(v.mask.sum() for v in views.values()) == 1


@pytest.mark.parametrize("point", [(-10.0, 0.1, 0.0), (10.0, 10.5, 0.0), (10.0, 0.0, 13.0), (10.0, 0.0, -1.3)])
def test_front_view_drops_points_behind_or_outside(point):
    # behind (x < 0); col < 0 (y/x > 1); elevation 52.4 deg > 52; elevation -7.4 deg < -7
    assert not VirtualCameraRig().project_view(np.array([point]), np.array([1.0]), "front").mask.any()


def test_mount_pitch_tilts_views_down():
    # a direction (10, 2.1, 0) in a view pitched 10 deg down is, in the sensor frame,
    # (10 cos 10, 2.1, -10 sin 10)
    a = np.deg2rad(10.0)
    point = np.array([[10 * np.cos(a), 2.1, -10 * np.sin(a)]])
    front = VirtualCameraRig(pitch_deg=10.0).project_view(point, np.array([5.0]), "front")
    assert single_pixel(front) == (210, 189)


def test_view_backprojection_round_trip():
    rng = np.random.default_rng(1)
    pts = np.c_[rng.uniform(2, 30, 4000), rng.uniform(-25, 25, 4000), rng.uniform(-3, 20, 4000)]
    rig = VirtualCameraRig(pitch_deg=5.0)
    for name in rig.names:
        p = pts @ rig.sensor_R_view(name).T     # the same cloud in front of every view
        proj = rig.project_view(p, np.ones(len(p)), name)
        assert proj.mask.sum() > 500
        back = rig.backproject(proj.depth, name)
        again = rig.project_view(back[proj.mask], np.ones(int(proj.mask.sum())), name)
        assert np.array_equal(again.mask, proj.mask)
        err = np.linalg.norm(back[proj.mask] - p[proj.index[proj.mask]], axis=1)
        assert np.all(err <= np.linalg.norm(p[proj.index[proj.mask]], axis=1) * 0.006)


def test_kitti_reference_images_reproduced_to_the_pixel(real_data):
    """OverlapNet's 64x900 range/intensity images of two KITTI scans (see their PROVENANCE.md).

    OverlapNet clamps points above/below the field of view into the edge rows (12 pixels of row 0
    in scan 000000 come from such points), hence ``clamp_rows=True`` here.
    """
    folder = real_data / "overlapnet_kitti"
    pano = PanoramicProjection(width=900, height=64, fov_up_deg=3.0, fov_down_deg=-25.0,
                               max_range=50.0, clamp_rows=True)
    for name in ("000000", "000001"):
        pts = np.fromfile(folder / "scans" / f"{name}.bin", dtype=np.float32).reshape(-1, 4)
        ref_depth = np.load(folder / "preprocess_data_demo" / "depth" / f"{name}.npy")
        ref_inten = np.load(folder / "preprocess_data_demo" / "intensity" / f"{name}.npy")
        proj = pano.project(pts[:, :3], pts[:, 3] * 255.0)
        ref_mask = ref_depth > 0
        assert np.array_equal(proj.mask, ref_mask)
        np.testing.assert_allclose(proj.intensity[ref_mask] > 0, ref_inten[ref_mask] > 0)
        differs = ref_mask & (np.abs(proj.depth - ref_depth) > 1e-4)
        # OverlapNet computes in float32 with arcsin(z / r); we use float64 atan2. The only pixels
        # allowed to differ are those where our winning point sits on a pixel border (< 1e-4 px),
        # so float32 rounding puts it in the neighbouring pixel: 3 of 44,907 pixels in 000001.
        assert differs.sum() <= 3
        row, col = pano.pixel_coords(pts[:, :3])
        for r, c in np.argwhere(differs):
            ours = proj.index[r, c]
            border = min(abs(row[ours] - round(row[ours])), abs(col[ours] - round(col[ours])))
            assert border < 1e-4
        same = ref_mask & ~differs
        np.testing.assert_allclose(proj.depth[same], ref_depth[same], rtol=0, atol=1e-4)
        np.testing.assert_allclose(proj.intensity[same], ref_inten[same], rtol=0, atol=1e-6)
