"""`bench loops --reuse-keyframes` keeps a drive's keyframes as data (arrays in an .npz, the
structure as JSON): they come back equal, dtypes and all, and a file that carries code, an object
array or a class not ours is not read (and its code never runs): the keyframes are built again."""

from __future__ import annotations

import json
import pickle

import numpy as np

from evaluation.loops import _load, _save
from apps.loop_closure.keyframes import Keyframe, KeyframeSet
from apps.loop_closure.orb import Features


class Payload:
    """Unpickling this creates ``marker``: proof that a load ran code."""

    def __init__(self, marker):
        self.marker = str(marker)

    def __reduce__(self):
        return (open, (self.marker, "w"))


def _keyframes() -> KeyframeSet:
    rng = np.random.default_rng(3)
    kfs = []
    for i in range(2):
        n = 5 + i
        feats = Features(rng.random((n, 2), np.float32), rng.integers(0, 255, (n, 32), np.uint8),
                         rng.random((n, 3)), rng.random((n, 3)), rng.random(n, np.float32),
                         rng.integers(0, 8, n, np.int32))
        kfs.append(Keyframe(i, 0, 4 + 3 * i, np.float64(1000.25 + i), np.eye(4) + i, feats,
                            {"isc": rng.random((20, 60), np.float32),
                             "iris": {"code": rng.random((8, 90)) > 0.5, "mask": np.zeros((8, 90), bool),
                                      "image": rng.integers(0, 255, (80, 360), np.uint8)}},
                            rng.integers(0, 255, (6, 9), np.uint8), None,
                            {"fuse": 1.5, "orb": 2.25}))
    return KeyframeSet(kfs, "ip_basic", [[np.eye(4), np.eye(4) * 2]], [np.array([1.0, 2.0])],
                       ("iris", "isc", "ours"))


def _same(a, b) -> None:
    assert type(a) is type(b), (type(a), type(b))
    if isinstance(a, np.ndarray):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b)
        for x, y in zip(a, b):
            _same(x, y)
    elif isinstance(a, dict):
        assert a.keys() == b.keys()
        for k in a:
            _same(a[k], b[k])
    elif hasattr(a, "__dataclass_fields__"):
        for k in a.__dataclass_fields__:
            _same(getattr(a, k), getattr(b, k))
    else:
        assert a == b


def test_keyframes_come_back_equal(tmp_path):
    ks, path = _keyframes(), tmp_path / "drive.keyframes.npz"
    _save(ks, path)
    with np.load(path, allow_pickle=False) as z:     # plain arrays only: readable without pickle
        assert len(z.files) == 1 + 2 * (1 + 6 + 4 + 1) + 2 + 1   # tree; per keyframe pose, ORB, descriptors, thumbnail; odometry
    _same(ks, _load(path))


def test_a_cache_carrying_code_is_not_read_and_never_run(tmp_path, capsys):
    marker, path = tmp_path / "marker", tmp_path / "drive.keyframes.npz"
    pickle.loads(pickle.dumps(Payload(marker)))      # the payload is live
    assert marker.exists()
    marker.unlink()
    path.write_bytes(pickle.dumps(_keyframes().__dict__ | {"x": Payload(marker)}))
    assert _load(path) is None and not marker.exists()
    assert "not read" in capsys.readouterr().out
    # an object array (np.load would unpickle it) and a class that is not a keyframe class
    np.savez(path, __tree__=np.frombuffer(b'{"__array__": 0}', np.uint8),
             a0=np.array([Payload(marker)], dtype=object))
    assert _load(path) is None and not marker.exists()
    tree = json.dumps({"__class__": "Popen", "fields": {"args": "true"}}).encode()
    np.savez(path, __tree__=np.frombuffer(tree, np.uint8))
    assert _load(path) is None
    assert capsys.readouterr().out.count("building again") == 2
