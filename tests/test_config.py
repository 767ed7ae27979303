"""superlidar.config: typed dataclass configs, their YAML form and KEY=VALUE overrides."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import pytest

from superlidar.config import describe, dump, knob, load, override, resolve, save, to_dict
from superlidar.errors import InputError


@dataclass
class Inner:
    radius: float = 3.0
    top_k: int = 10
    thresholds: dict = field(default_factory=lambda: {"isc": 0.91, "sc": 0.87})


@dataclass
class Outer:
    mode: Literal["pano", "views"] = knob("pano", "panoramas or virtual views")
    steps: int | None = None
    lr: float = 3e-4
    augment: bool = True
    prefill: tuple[int, ...] = ()
    speed: tuple[float, float] = (1.0, 3.5)
    scenes: list[str] = field(default_factory=lambda: ["street_00", "atrium_01"])
    topic: str | None = None
    inner: Inner = field(default_factory=Inner)


def test_round_trip_load_override_save_load(tmp_path):
    path = tmp_path / "a.yaml"
    path.write_text("lr: 0.001\ninner:\n  top_k: 6\n")          # a file may set only some keys
    cfg = override(load(path, Outer), ["mode=views", "steps=200", "augment=false", "prefill=5,11,23",
                                       "speed=[0.5, 2]", "scenes=a,b", "topic=/livox/lidar",
                                       "inner.radius=2.5", "inner.thresholds.isc=0.8"])
    want = Outer(mode="views", steps=200, lr=0.001, augment=False, prefill=(5, 11, 23), speed=(0.5, 2.0),
                 scenes=["a", "b"], topic="/livox/lidar",
                 inner=Inner(radius=2.5, top_k=6, thresholds={"isc": 0.8, "sc": 0.87}))
    assert cfg == want
    save(cfg, tmp_path / "b.yaml")
    again = load(tmp_path / "b.yaml", Outer)
    assert again == want
    assert isinstance(again.prefill, tuple) and isinstance(again.speed[1], float)
    # the defaults round-trip too, None included (YAML null)
    save(Outer(), tmp_path / "c.yaml")
    assert "steps: null" in (tmp_path / "c.yaml").read_text()
    assert load(tmp_path / "c.yaml", Outer) == Outer()


def test_overrides_back_to_null_and_empty():
    cfg = override(Outer(steps=5, topic="x"), ["steps=null", "topic=null", "prefill=[]"])
    assert (cfg.steps, cfg.topic, cfg.prefill) == (None, None, ())
    # a string field keeps the text as written (no YAML reading of 'off', '1e3', '007')
    assert override(Outer(), ["topic=off"]).topic == "off"
    assert override(Outer(), ["topic=007"]).topic == "007"
    assert override(Outer(), ["scenes=007,on"]).scenes == ["007", "on"]
    # ints are accepted for floats, and what YAML 1.1 leaves as text (1e-3, nan); later ones win
    assert override(Outer(), ["lr=1", "lr=2"]).lr == 2.0
    assert override(Outer(), ["lr=1e-3"]).lr == 0.001
    assert override(Outer(), ["speed=[1e1, inf]"]).speed == (10.0, float("inf"))


@pytest.mark.parametrize("item, words", [
    ("nope=1", "unknown config key 'nope'"),
    ("inner.nope=1", "unknown config key 'inner.nope'"),
    ("lr.x=1", "'lr' has no keys"),
    ("steps=many", "config key 'steps': expected int | None, got 'many'"),
    ("steps=2.5", "config key 'steps'"),
    ("augment=1", "config key 'augment': expected bool, got 1"),
    ("lr=fast", "config key 'lr': expected float, got 'fast'"),
    ("mode=cube", "config key 'mode': 'cube' is not one of pano, views"),
    ("prefill=5,x", "config key 'prefill[1]': expected int, got 'x'"),
    ("speed=[1, 2, 3]", "config key 'speed': expected 2 values"),
    ("inner=3", "config key 'inner'"),
    ("lr", "expected KEY=VALUE"),
])
def test_bad_override_names_the_key(item, words):
    with pytest.raises(InputError) as exc:
        override(Outer(), [item])
    assert words in str(exc.value)
    assert "\n" not in str(exc.value)


def test_bad_file_names_the_file_and_key(tmp_path):
    p = tmp_path / "bad.yaml"
    p.write_text("inner:\n  top_k: ten\n")
    with pytest.raises(InputError, match=r"bad.yaml: config key 'inner.top_k': expected int, got 'ten'"):
        load(p, Outer)
    p.write_text("lrr: 1\n")
    with pytest.raises(InputError, match="unknown config key 'lrr'; the keys are: mode, steps, lr"):
        load(p, Outer)
    p.write_text("- 1\n- 2\n")
    with pytest.raises(InputError, match="expected a mapping"):
        load(p, Outer)
    p.write_text("a: [1\n")
    with pytest.raises(InputError, match="not a YAML config"):
        load(p, Outer)
    with pytest.raises(InputError, match="config file not found"):
        load(tmp_path / "missing.yaml", Outer)


def test_resolve_order_and_an_empty_file(tmp_path):
    p = tmp_path / "e.yaml"
    p.write_text("")
    assert resolve(Outer, p) == Outer()
    p.write_text("lr: 0.5\nsteps: 7\n")
    assert resolve(Outer, p, ["steps=8"]) == Outer(lr=0.5, steps=8)
    assert resolve(Outer) == Outer()


def test_to_dict_dump_and_describe():
    d = to_dict(Outer(prefill=(5,)))
    assert d["prefill"] == [5] and d["inner"] == {"radius": 3.0, "top_k": 10,
                                                   "thresholds": {"isc": 0.91, "sc": 0.87}}
    assert dump(Outer()).splitlines()[0] == "mode: pano"
    text = describe(Outer())
    rows = {line.split(" = ")[0].strip(): line for line in text.splitlines() if " = " in line}
    assert rows["mode"].split(" = ")[1].split()[0] == "pano"
    assert "panoramas or virtual views" in rows["mode"]
    assert rows["steps"].strip() == "steps = null"
    assert rows["inner.radius"].strip() == "inner.radius = 3.0"
    assert rows["speed"].strip() == "speed = [1.0, 3.5]"
    assert rows["inner.thresholds"].strip() == "inner.thresholds = {isc: 0.91, sc: 0.87}"


@dataclass
class Bare:
    gates: tuple = (2.0, 1.0, 0.5)
    weights: dict = field(default_factory=lambda: {"a": 0.5})


def test_bare_tuple_and_dict_keep_their_defaults_item_type(tmp_path):
    cfg = override(Bare(), ["gates=[1, 0.5]", "weights.b=2"])
    assert cfg.gates == (1.0, 0.5) and all(type(g) is float for g in cfg.gates)
    assert cfg.weights == {"a": 0.5, "b": 2.0} and type(cfg.weights["b"]) is float
    save(cfg, tmp_path / "b.yaml")
    assert load(tmp_path / "b.yaml", Bare) == cfg
    with pytest.raises(InputError, match=r"config key 'gates\[0\]': expected float, got 'x'"):
        override(Bare(), ["gates=x,1"])


def test_a_preset_base_and_the_run_record(tmp_path):
    from superlidar.config import RECORD_NAME, record

    preset = Outer(lr=0.01, inner=Inner(top_k=3))
    p = tmp_path / "f.yaml"
    p.write_text("inner:\n  radius: 1.0\n")
    cfg = resolve(Outer, p, ["steps=4"], base=preset)
    assert cfg == Outer(lr=0.01, steps=4, inner=Inner(top_k=3, radius=1.0))
    assert resolve(Outer, None, ["steps=4"], base=preset) == Outer(lr=0.01, steps=4, inner=Inner(top_k=3))
    path = record(cfg, tmp_path)
    assert path == tmp_path / RECORD_NAME and load(path, Outer) == cfg
