"""Fresh worlds: ``make_world`` draws new scene geometry of every kind from a world seed; the
fixed scenes (world None) are what they were before worlds existed."""

import hashlib

import numpy as np
import pytest

from superlidar.errors import InputError
from superlidar.sim.scenes import (DEFAULT_SCENES, SCENE_KINDS, make_world,
                                   scene_from_spec, scene_from_truth, scene_truth)

ONE_PER_KIND = {kind: next(n for n, (k, _) in DEFAULT_SCENES.items() if k == kind) for kind in SCENE_KINDS}


def _geometry_sha(sc) -> str:
    """Everything a renderer would see of a scene: static mesh, materials, agents, lanes, plan."""
    h = hashlib.sha256()
    h.update(np.ascontiguousarray(np.asarray(sc.mesh.vertices, np.float64)).tobytes())
    h.update(np.ascontiguousarray(np.asarray(sc.mesh.faces, np.int64)).tobytes())
    h.update(np.ascontiguousarray(sc.face_material).tobytes())
    for a in sc.agents:
        h.update(np.asarray(a.mesh.vertices, np.float64).tobytes())
        h.update(np.asarray(a.path).tobytes())
    for lane in sc.lanes:
        h.update(np.asarray(lane).tobytes())
    h.update(np.asarray(sc.drive_path).tobytes())
    h.update(np.asarray(sc.ground_label).tobytes())
    return h.hexdigest()[:16]


# sha256 prefixes of _geometry_sha, faces and agents of one scene of each kind, taken from the code
# before make_world existed (commit ef8a363): the fixed scenes must stay byte for byte
BEFORE = {
    "street_1lane_straight": ("814c52e5e783ea34", 5270, 3),
    "campus_road_a": ("fc0a0f22f152a930", 19850, 4),
    "parking_lot_a": ("078798a552890686", 13894, 3),
    "plaza_a": ("9dd4108a87db8893", 776, 6),
    "garden_a": ("0305ffab86d07b21", 12154, 2),
    "library_a": ("d069f89f8677a008", 10176, 6),
    "courtyard_a": ("7770021126ff9824", 2238, 2),
    "alley_a": ("87e0b1cfedb08952", 408, 1),
    "atrium_a": ("bb95fa5c34a15ba1", 142, 1),
}


@pytest.mark.parametrize("name", list(BEFORE))
def test_the_fixed_scenes_are_unchanged(name):
    sc = make_world(name, None)
    assert _geometry_sha(sc) == BEFORE[name][0]
    assert (len(sc.mesh.faces), len(sc.agents)) == BEFORE[name][1:]
    assert sc.world is None and sc.name == name


def test_fixed_scenes_hold_their_hand_placed_objects():
    """Values read off the scene code: the parking lot's drive along its three aisles and its
    poles at (x in -20, 0, 20; y = +-20); the hall of the atrium, 30 x 20 m, its six 0.6 m
    columns at x in -7.5, 0, 7.5, y = +-5; the 2-lane street's edge lines 2 x (3.3 - 0.25) m apart."""
    lot = make_world("parking_lot_a")
    assert lot.drive_path == [(-27, -10), (27, -10), (27, 0), (-27, 0), (-27, 10), (27, 10)]
    V = np.asarray(lot.mesh.vertices)
    for x in (-20, 0, 20):
        for y in (-20, 20):
            near = np.hypot(V[:, 0] - x, V[:, 1] - y) < 0.08          # the pole's radius 0.07
            assert near.any() and V[near, 2].max() == pytest.approx(8.0)
    hall = make_world("atrium_a")
    V = np.asarray(hall.mesh.vertices)
    assert np.abs(V[:, 0]).max() == pytest.approx(16.0) and np.abs(V[:, 1]).max() == pytest.approx(11.0)
    walls = V[(np.abs(V[:, 2]) < 1e-9) & (np.abs(np.abs(V[:, 0]) - 15.0) < 1e-9)]
    assert set(np.round(np.abs(walls[:, 1]), 6)) >= {10.0}
    for x in (-7.5, 0.0, 7.5):
        for y in (-5, 5):
            corner = (np.abs(np.abs(V[:, 0] - x) - 0.3) < 1e-9) & (np.abs(np.abs(V[:, 1] - y) - 0.3) < 1e-9)
            assert corner.sum() >= 8                                   # a box: 4 corners x 2
    street = make_world("street_2lane_straight")
    assert len(street.lanes) == 4                                      # 2 edges + a double centre line
    mid = [lane[len(lane) // 2] for lane in (street.lanes[0], street.lanes[-1])]
    assert np.linalg.norm(mid[0][:2] - mid[1][:2]) == pytest.approx(2 * (3.3 - 0.25), abs=1e-6)


def _plan(sc) -> dict:
    """The plan a fresh layout must change (independent of any renderer)."""
    V = np.asarray(sc.mesh.vertices)
    return {"faces": len(sc.mesh.faces), "extent": np.round(np.ptp(V, axis=0), 3).tolist(),
            "path": np.round(np.asarray(sc.drive_path), 3).tolist(),
            "agents": [np.round(a.path[0], 3).tolist() for a in sc.agents]}


@pytest.mark.parametrize("kind", list(SCENE_KINDS))
def test_a_world_seed_draws_new_geometry_of_every_kind(kind):
    name = ONE_PER_KIND[kind]
    assert name in BEFORE
    a, b, again = make_world(name, 1), make_world(name, 2), make_world(name, 1)
    assert _geometry_sha(a) == _geometry_sha(again)                   # the same seed: the same world
    assert a.name == f"{name}-w1" and a.world == 1 and a.kind == kind
    shas = {_geometry_sha(a), _geometry_sha(b), BEFORE[name][0]}
    assert len(shas) == 3                                             # two seeds, two new worlds
    # the plan itself moves, not only the noise of the objects: the drive, the placed objects
    # (vertex positions), or the mesh's size
    pa, pb = _plan(a), _plan(b)
    assert pa["path"] != pb["path"] or pa["extent"] != pb["extent"] or pa["faces"] != pb["faces"]
    Va, Vb = np.asarray(a.mesh.vertices), np.asarray(b.mesh.vertices)
    if Va.shape == Vb.shape:
        assert np.abs(Va - Vb).max() > 0.5                            # objects moved, not jittered
    # and it is a scene one can drive: the drive path is clear of the static mesh at 0.5 m
    from superlidar.sim.scenes import resample

    P = resample(np.asarray(a.drive_path), 1.0)
    ang = np.linspace(0, 2 * np.pi, 8, endpoint=False)
    O = np.repeat(np.c_[P, np.full(len(P), 0.5)], len(ang), 0)
    D = np.tile(np.stack([np.cos(ang), np.sin(ang), 0 * ang], 1), (len(P), 1))
    loc, ri, _ = a.mesh.ray.intersects_location(O, D, multiple_hits=False)
    assert len(ri) == 0 or np.linalg.norm(loc - O[ri], axis=1).min() > 0.3


def test_a_fresh_street_keeps_its_lane_count_and_shape_and_changes_its_width():
    fixed, fresh = make_world("street_2lane_curved"), make_world("street_2lane_curved", 7)
    assert len(fresh.lanes) == len(fixed.lanes) == 4 and fresh.seed % 8 == fixed.seed % 8
    width = lambda sc: np.linalg.norm(sc.lanes[0][len(sc.lanes[0]) // 2][:2]  # noqa: E731
                                      - sc.lanes[-1][len(sc.lanes[-1]) // 2][:2])
    assert width(fixed) == pytest.approx(6.1, abs=1e-6) and abs(width(fresh) - 6.1) > 0.05
    straight = make_world("street", 3, seed=1001)                      # 2 lanes, straight
    L = np.asarray(straight.lanes[0])
    d = np.diff(L[:, :2], axis=0)
    heading = np.unwrap(np.arctan2(d[:, 1], d[:, 0]))
    assert np.ptp(heading) < 1e-6                                     # still straight


def test_specs_and_truth_rebuild_the_scene_exactly():
    from superlidar.sim.simulate import clear_agents

    fresh = make_world("plaza_b", 5)
    assert _geometry_sha(scene_from_spec(fresh.spec)) == _geometry_sha(fresh)
    seen = clear_agents(fresh, np.array([0.0, 12.0]), -30.0, 60.0)    # some pedestrians go
    assert 0 < len(seen.agents) < len(fresh.agents)
    back = scene_from_truth(scene_truth(seen))
    assert _geometry_sha(back) == _geometry_sha(seen)
    truth = scene_truth(seen)
    with pytest.raises(InputError, match="another static mesh"):
        scene_from_truth({**truth, "mesh_sha256": "0" * 64})
    with pytest.raises(InputError, match="not in the rebuilt scene"):
        scene_from_truth({**truth, "agents": truth["agents"] + [["car", 1.0, 0.0, False, 2, [0.0, 0.0]]]})
    with pytest.raises(InputError, match="unknown scene kind"):
        scene_from_spec({"kind": "moon", "seed": 0, "world": 1})


def test_a_dataset_built_from_a_world_uses_the_fresh_layouts():
    from superlidar.sim import dataset as ds

    assert ds._scene("atrium_a", None).name == "atrium_a"
    assert _geometry_sha(ds._scene("atrium_a", 4)) == _geometry_sha(make_world("atrium_a", 4))
    cfg = ds.BuildConfig(scenes=["atrium_a"])
    assert "world" not in cfg.record()                                # fixed builds: as before
    assert ds.BuildConfig(scenes=["atrium_a"], world=4).record()["world"] == 4


def test_the_commands_seed_draws_a_world_and_no_seed_keeps_the_fixed_scenes(tmp_path, capsys):
    """``dataset build``/``dataset lanes``/``bench lanes``/``bench loops`` --seed S: world S and
    seed S; without it: the fixed scenes and seed 0 (as before worlds existed)."""
    from superlidar.cli import dataset as cd
    from superlidar.cli import main, parse_args
    from superlidar.cli.options import seed_and_world

    assert seed_and_world(None) == (0, None) and seed_and_world(7) == (7, 7)
    fixed = cd.config_from_args(parse_args("dataset build", ["--out", "x"])[0])
    fresh = cd.config_from_args(parse_args("dataset build", ["--out", "x", "--seed", "4"])[0])
    bags = cd.config_from_args(parse_args("dataset build", ["--out", "x", "--seed", "4",
                                                            "--from-bags", "b"])[0])
    assert (fixed.seed, fixed.world) == (0, None) and (fresh.seed, fresh.world) == (4, 4)
    assert (bags.seed, bags.world) == (4, None)                     # no scene to draw from a bag
    assert main(["bench", "lanes", "--data", str(tmp_path), "--seed", "3"]) == 2
    assert "--seed" in capsys.readouterr().err
