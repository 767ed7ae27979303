"""One safe checkpoint loader: the shipped files as they are, a header on new ones, and one clear
line (exit 2) for random bytes, a pickle that carries code, another model's weights and a
missing file."""

import hashlib
import pickle
from pathlib import Path

import pytest
import torch

from superlidar.checkpoint import FORMAT, kind_of, load_checkpoint, save_checkpoint
from superlidar.cli import main
from superlidar.errors import InputError

WEIGHTS = Path(__file__).resolve().parents[1] / "weights"
LANES = WEIGHTS / "lanes_laneatt.pt"
VIEWS = WEIGHTS / "densifier_views.pt"


class Payload:
    """Unpickling this calls ``open(marker, "w")``: a file appears if the loader runs code."""

    def __init__(self, marker: Path):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _expected_kind(name: str) -> str:
    """The kind of a shipped file, from its name alone."""
    base = "lanes" if name.startswith("lanes_") else "densifier"
    return base + "-int8" if name.endswith(".int8.pt") else base


def test_every_shipped_file_loads_as_it_is_with_its_kind():
    files = sorted(WEIGHTS.glob("*.pt"))
    assert len(files) >= 13
    for path in files:
        before = hashlib.sha256(path.read_bytes()).hexdigest()
        kind = _expected_kind(path.name)
        ck = load_checkpoint(path, kind)
        assert kind_of(ck) == kind, path.name
        assert hashlib.sha256(path.read_bytes()).hexdigest() == before


def test_keys_of_the_layouts_before_the_header():
    obs = {"x": torch.zeros(1)}
    assert kind_of({"arch": "ours", "kwargs": {}, "state_dict": {}}) == "densifier"
    assert kind_of({"arch": "laneatt", "config": {}, "state_dict": {}}) == "lanes"
    assert kind_of({"observers": obs, "weights_sha256": "ab", "blocks": ["enc.1"]}) == "densifier-int8"
    assert kind_of({"observers": obs, "weights_sha256": "ab", "source": "dense"}) == "lanes-int8"
    assert kind_of({"hello": 1}) is None and kind_of([1, 2]) is None
    assert kind_of({"format": FORMAT, "kind": "nonsense", "state_dict": {}}) is None


def test_save_writes_the_header_and_loads_back(tmp_path):
    sd = {"w": torch.arange(6.0).reshape(2, 3)}
    save_checkpoint(tmp_path / "a.pt", "lanes", {"arch": "laneatt", "config": {"img_h": 240},
                                                 "state_dict": sd, "format": "old", "log": [{"step": 1}]})
    raw = torch.load(tmp_path / "a.pt", weights_only=True)
    assert raw["format"] == "superlidar-checkpoint/1" and raw["kind"] == "lanes"
    ck = load_checkpoint(tmp_path / "a.pt", "lanes")
    assert torch.equal(ck["state_dict"]["w"], sd["w"]) and ck["log"] == [{"step": 1}]
    assert [p.name for p in tmp_path.iterdir()] == ["a.pt"]       # no temporary left beside it
    with pytest.raises(InputError, match="a lane-model file, not a densifier checkpoint"):
        load_checkpoint(tmp_path / "a.pt", "densifier")


def test_random_bytes_and_a_missing_file(tmp_path):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(bytes(range(256)) * 64)
    for kind in ("densifier", "lanes", "densifier-int8"):
        with pytest.raises(InputError, match="not a readable") as err:
            load_checkpoint(junk, kind)
        assert "\n" not in str(err.value) and str(junk) in str(err.value)
    with pytest.raises(InputError, match="no such densifier file"):
        load_checkpoint(tmp_path / "missing.pt", "densifier")


def test_a_pickle_carrying_code_is_refused_and_never_run(tmp_path):
    marker = tmp_path / "marker"
    zipped, plain = tmp_path / "evil.pt", tmp_path / "evil.pkl"
    torch.save({"arch": "ours", "kwargs": {}, "state_dict": Payload(marker)}, zipped)
    plain.write_bytes(pickle.dumps({"arch": "laneatt", "config": Payload(marker)}, protocol=2))
    # the payload is live: plain unpickling runs it (the marker is then removed for the real check)
    pickle.loads(plain.read_bytes())
    assert marker.exists()
    marker.unlink()

    from apps.lanes.model import load_checkpoint as load_lanes
    from densifier import Densifier

    for path in (zipped, plain):
        for load in (lambda p: Densifier.load(p), load_lanes, lambda p: load_checkpoint(p, "lanes-int8")):
            with pytest.raises(InputError, match="not a readable") as err:
                load(path)
            assert "\n" not in str(err.value)
        assert not marker.exists()
    with pytest.raises(InputError, match=r"pickled code or objects \(io.open\)"):
        load_checkpoint(plain, "lanes")
    assert not marker.exists()


def test_an_int8_calibration_carrying_code_is_refused(tmp_path):
    import shutil

    from densifier.int8 import calibration_path, load_calibration

    weights = tmp_path / "w.pt"
    shutil.copy(VIEWS, weights)
    marker = tmp_path / "marker"
    torch.save({"observers": Payload(marker), "weights_sha256": "x", "blocks": []}, calibration_path(weights))
    with pytest.raises(InputError, match="pickled code"):
        load_calibration(weights)
    assert not marker.exists()


def test_another_models_weights(tmp_path):
    from apps.lanes.model import load_checkpoint as load_lanes
    from densifier import Densifier

    with pytest.raises(InputError, match="a lane-model file, not a densifier checkpoint"):
        Densifier.load(LANES)
    with pytest.raises(InputError, match="a densifier file, not a lane-model checkpoint"):
        load_lanes(VIEWS)


@pytest.mark.parametrize("argv", [
    ["export-onnx", "--weights", "{junk}", "--out", "{out}/x.onnx"],
    ["export-onnx", "--weights", "{evil}", "--out", "{out}/x.onnx"],
    ["export-onnx", "--weights", "{lanes}", "--out", "{out}/x.onnx"],
    ["export-onnx", "--weights", "{missing}", "--out", "{out}/x.onnx"],
    ["lanes", "{bag}", "--out", "{out}/lanes", "--weights", "{views}"],
    ["lanes", "{bag}", "--out", "{out}/lanes", "--weights", "{evil}"],
])
def test_the_commands_say_it_in_one_line_and_exit_2(argv, tmp_path, capsys):
    (tmp_path / "junk.pt").write_bytes(b"\x00garbage" * 100)
    marker = tmp_path / "marker"
    torch.save({"arch": "laneatt", "config": {}, "state_dict": Payload(marker)}, tmp_path / "evil.pt")
    (tmp_path / "out").mkdir()
    paths = {"junk": tmp_path / "junk.pt", "evil": tmp_path / "evil.pt", "missing": tmp_path / "none.pt",
             "lanes": LANES, "views": VIEWS, "bag": tmp_path / "no_bag", "out": tmp_path / "out"}
    assert main([a.format(**paths) for a in argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("superlidar: error:") and "\n" not in err
    assert ".pt" in err and "no_bag" not in err           # the weights are what it names
    assert not marker.exists() and list((tmp_path / "out").iterdir()) == []
