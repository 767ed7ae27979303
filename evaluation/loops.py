"""The paper's loop-closure experiment on the simulator: environments x day / night / day-night,
at the two speeds of its speed table (0.73 and 1.52 m/s), ours vs ISC, IRIS and Scan Context.

Each drive goes out along the scene's path and back 1 m beside it (or around it when the path is
closed), so every place is revisited, in the opposite direction on the way back (a 360 deg
panorama must still recognise it). ``day`` and ``night`` are separate single-session runs; ``day-night`` queries
the night drive's keyframes against the day drive's (multi-session, the other session only).
Scenes are built from their kind with seed ``1000 + S`` (never the dataset's training scenes) and
the drives with seed ``S``. Bags are cached in ``--cache`` and reused.

Writes ``--json`` as ``{"runs": [{"env", "condition", "speed", "method", "detected", "tp", "fp",
"precision", "recall", "max_f1", "ms_per_query", "ms_check_per_query", "ate_odometry",
"ate_optimized", ...}]}`` (``ms_per_query``: the method; ``ms_check_per_query``: the geometric check) plus,
in ``--out``, a Markdown table ``loops.md`` and PR curves ``pr_<env>_<condition>_<speed>.png``.
"""

from __future__ import annotations

from pathlib import Path


DEFAULT_ENVS = "atrium,garden,plaza"


KEYFRAME_CACHE_VERSION = 3   # 2: keyframe time and pose at the fused cloud's instant;
                             # 3: the descriptors configured for the sensor and mount


def keyframe_cache_path(bag: Path, kcfg, methods) -> Path:
    """Where :func:`cached_keyframes` keeps a drive's keyframes: the bag's name plus a hash of
    everything they depend on (the bag's size and time, the keyframe and ORB settings, whether
    ours is among the methods, the densifier weights' and their int8 calibration's bytes, whether
    the CPU runs bf16 natively: what the densifier's ``auto`` precision picks). Which descriptors a cached set
    holds is stored in it (``KeyframeSet.methods``)."""
    import hashlib
    from dataclasses import asdict

    from apps.loop_closure.keyframes import densifier_weights
    from apps.loop_closure.orb import OrbConfig

    h = hashlib.sha256()
    files = sorted(bag.iterdir()) if bag.is_dir() else [bag]
    sizes = [(f.name, f.stat().st_size, int(f.stat().st_mtime)) for f in files]
    h.update(repr((KEYFRAME_CACHE_VERSION, sizes, asdict(kcfg), asdict(OrbConfig()),
                   "ours" in methods)).encode())
    w = densifier_weights(kcfg.densifier, kcfg.weights) if "ours" in methods else None
    if w is not None:
        from densifier.int8 import calibration_path
        from superlidar.precision import bf16_supported

        for f in (w, calibration_path(w)):    # the int8 calibration `auto` may run with
            if f.is_file():
                h.update(f.read_bytes())
        h.update(repr(bf16_supported("cpu")).encode())
    return bag.parent / f"{bag.name}.keyframes-{h.hexdigest()[:12]}.npz"


def cached_keyframes(bag: Path, kcfg, methods, baselines, reuse: bool, odometry=None):
    """The drive's :class:`KeyframeSet`, built from the bag, or with ``reuse`` loaded from (or
    saved to) :func:`keyframe_cache_path`; ``odometry``: the bag's sweep poses where known (a
    set of the same bag on another image source), so KISS-ICP does not run again."""
    from superlidar.io import read_scans

    from apps.loop_closure.keyframes import add_descriptors, build_keyframes

    path = keyframe_cache_path(bag, kcfg, methods) if reuse else None
    ks = _load(path) if path is not None and path.is_file() else None
    if ks is not None:
        have = set(ks.methods)
        if set(methods) <= have:
            print(f"keyframes reused from {path}")
            return ks
        missing = set(methods) - have
        if "ours" not in missing:                # only descriptors: from the kept odometry
            print(f"keyframes reused from {path}; adding {', '.join(sorted(missing))}")
            ks = add_descriptors(ks, [list(read_scans(bag))], {m: baselines[m] for m in missing}, kcfg)
            _save(ks, path)
            return ks
        methods = sorted(set(methods) | have)    # made again, for all
    ks = build_keyframes([list(read_scans(bag))], kcfg, methods=tuple(methods), baselines=baselines,
                         odometry_poses=None if odometry is None else [odometry])
    if path is not None:
        _save(ks, path)
    return ks


def loop_sources(cfg) -> list[str]:
    """The image sources ours runs on in ``bench loops``: ``cfg.sources``, else
    ``cfg.keyframes.densifier`` alone (InputError on an unknown one or a repeat)."""
    from apps.loop_closure.keyframes import DENSIFIERS
    from superlidar.errors import InputError

    sources = list(cfg.sources) if cfg.sources else [cfg.keyframes.densifier]
    bad = [s for s in sources if s not in DENSIFIERS]
    if bad or len(set(sources)) < len(sources):
        raise InputError(f"sources {sources}: each once, from {', '.join(DENSIFIERS)}")
    return sources


def threshold_keys(methods, sources) -> list[str]:
    """The ``detect.thresholds`` keys a ``bench loops`` run of ``methods`` on ``sources`` reads
    (``auto``: the model's, and ip_basic's where the model does not load)."""
    from apps.loop_closure.detect import threshold_key

    keys = [threshold_key(m) for m in methods if m != "ours"]
    if "ours" in methods:
        for s in sources:
            keys += [threshold_key("ours", n) for n in (["model", "ip_basic"] if s == "auto" else [s])]
    return keys


def source_name(densifier: str) -> str:
    """The image source of a :attr:`KeyframeSet.densifier` description: model, ip_basic,
    pncnn or none (what ran: ``auto`` is model, or ip_basic where the weights did not load)."""
    return densifier.split()[0] if densifier else "n/a"


def condition_keyframes(by_condition: dict, condition: str):
    """``(KeyframeSet, queries)`` of one condition of a drive from its ``{"day": set, "night":
    set}``: a single session, or for ``day-night`` the day set then the night set as session 1,
    whose keyframes are the queries. The keyframes are copies (indices and sessions renumbered),
    the sets given stay as they are."""
    from dataclasses import replace

    from apps.loop_closure.keyframes import KeyframeSet

    parts = [by_condition["day"], by_condition["night"]] if condition == "day-night" \
        else [by_condition[condition]]
    kfs = []
    for si, part in enumerate(parts):
        kfs += [replace(k, index=len(kfs) + i, session=si) for i, k in enumerate(part.keyframes)]
    first = parts[0]
    ks = KeyframeSet(kfs, first.densifier, sum((p.odometry for p in parts), []),
                     sum((p.sweep_stamps for p in parts), []), first.methods)
    return ks, (ks.sessions() == 1 if condition == "day-night" else None)


# The cache is data, never code: the arrays in an ``.npz`` read with ``allow_pickle=False``, the
# structure around them as JSON in its ``__tree__`` entry, rebuilt only into the classes named here.
def _cache_classes() -> dict:
    from apps.loop_closure.keyframes import Keyframe, KeyframeSet
    from apps.loop_closure.orb import Features

    return {"KeyframeSet": KeyframeSet, "Keyframe": Keyframe, "Features": Features}


def _encode(obj, arrays: list):
    """``obj`` as JSON-able data, each array replaced by its index in ``arrays``."""
    from dataclasses import fields, is_dataclass

    import numpy as np

    if isinstance(obj, np.ndarray):
        if obj.dtype.hasobject:
            raise TypeError("an object array cannot be cached without pickle")
        arrays.append(obj)
        return {"__array__": len(arrays) - 1}
    if isinstance(obj, np.generic):
        return {"__scalar__": obj.dtype.str, "v": obj.item()}
    if obj is None or isinstance(obj, (bool, int, float, str)):
        return obj
    if isinstance(obj, (list, tuple)):
        items = [_encode(v, arrays) for v in obj]
        return {"__tuple__": items} if isinstance(obj, tuple) else items
    if isinstance(obj, dict) and all(isinstance(k, str) for k in obj):
        return {"__dict__": {k: _encode(v, arrays) for k, v in obj.items()}}
    if is_dataclass(obj) and type(obj).__name__ in _cache_classes():
        return {"__class__": type(obj).__name__,
                "fields": {f.name: _encode(getattr(obj, f.name), arrays) for f in fields(obj)}}
    raise TypeError(f"a {type(obj).__name__} cannot be cached")


def _decode(data, z, classes: dict):
    import numpy as np

    if isinstance(data, list):
        return [_decode(v, z, classes) for v in data]
    if not isinstance(data, dict):
        return data
    if "__array__" in data:
        return z[f"a{int(data['__array__'])}"]
    if "__scalar__" in data:
        return np.dtype(data["__scalar__"]).type(data["v"])
    if "__tuple__" in data:
        return tuple(_decode(v, z, classes) for v in data["__tuple__"])
    if "__dict__" in data:
        return {k: _decode(v, z, classes) for k, v in data["__dict__"].items()}
    return classes[data["__class__"]](**{k: _decode(v, z, classes) for k, v in data["fields"].items()})


def _load(path: Path):
    """The :class:`KeyframeSet` kept in ``path``, or None (said) where the file is not one."""
    import json

    import numpy as np

    try:
        with np.load(path, allow_pickle=False) as z:
            ks = _decode(json.loads(z["__tree__"].tobytes().decode()), z, _cache_classes())
        if type(ks).__name__ != "KeyframeSet":
            raise ValueError("it holds no keyframe set")
        return ks
    except Exception as exc:   # not a zip, an object array, bad JSON, a class not ours: rebuilt
        print(f"keyframe cache {path} not read ({type(exc).__name__}: {exc}); building again")
        return None


def _save(ks, path: Path) -> None:
    import json

    import numpy as np

    from superlidar.io.atomic import atomic_path

    arrays: list = []
    tree = json.dumps(_encode(ks, arrays)).encode()
    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            np.savez(f, __tree__=np.frombuffer(tree, np.uint8), **{f"a{i}": a for i, a in enumerate(arrays)})


def table(rows) -> str:
    """The Markdown loop table (precision '-' where nothing was detected)."""
    def f(v, nd=3):
        return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))

    lines = ["| env | condition | speed m/s | method | source | threshold | detected | TP | FP | "
             "precision | recall | max F1 | ms/query | check ms | ATE odom m | ATE opt m | "
             "RPE/10 m odom | RPE/10 m opt |",
             "|" + "---|" * 18]
    for r in rows:
        lines.append(f"| {r['env']} | {r['condition']} | {r['speed']:.2f} | {r['method']} | "
                     f"{r.get('source', '-')} | {f(r.get('threshold'))} | {r['detected']} | "
                     f"{f(r['tp'])} | {f(r['fp'])} | {f(r['precision'] if r['detected'] else None)} | {f(r['recall'])} | "
                     f"{f(r['max_f1'])} | {f(r['ms_per_query'], 1)} | {f(r.get('ms_check_per_query'), 1)} | "
                     f"{f(r['ate_odometry'])} | "
                     f"{f(r['ate_optimized'])} | {f(r.get('rpe_t_odometry'))} | "
                     f"{f(r.get('rpe_t_optimized'))} |")
    return "\n".join(lines) + "\n"
