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
METHODS = ("ours", "isc", "iris", "sc")


KEYFRAME_CACHE_VERSION = 2   # 2: keyframe time and pose at the fused cloud's instant


def keyframe_cache_path(bag: Path, kcfg, methods) -> Path:
    """Where :func:`cached_keyframes` keeps a drive's keyframes: the bag's name plus a hash of
    everything they depend on (the bag's size and time, the keyframe and ORB settings, whether
    ours is among the methods, the densifier weights' and their int8 calibration's bytes, whether
    the CPU runs bf16 natively: what the densifier's ``auto`` precision picks). Which descriptors a cached set
    holds is stored in it (``KeyframeSet.methods``)."""
    import hashlib
    from dataclasses import asdict

    from .orb import OrbConfig

    h = hashlib.sha256()
    files = sorted(bag.iterdir()) if bag.is_dir() else [bag]
    sizes = [(f.name, f.stat().st_size, int(f.stat().st_mtime)) for f in files]
    h.update(repr((KEYFRAME_CACHE_VERSION, sizes, asdict(kcfg), asdict(OrbConfig()),
                   "ours" in methods)).encode())
    if "ours" in methods and kcfg.densifier in ("auto", "model"):
        from densifier.infer import SHIPPED

        from densifier.int8 import calibration_path
        from superlidar.precision import bf16_supported

        w = Path(kcfg.weights) if kcfg.weights else SHIPPED["pano"]
        for f in (w, calibration_path(w)):    # the int8 calibration `auto` may run with
            if f.is_file():
                h.update(f.read_bytes())
        h.update(repr(bf16_supported("cpu")).encode())
    return bag.parent / f"{bag.name}.keyframes-{h.hexdigest()[:12]}.pkl"


def cached_keyframes(bag: Path, kcfg, methods, baselines, reuse: bool):
    """The drive's :class:`KeyframeSet`, built from the bag, or with ``reuse`` loaded from (or
    saved to) :func:`keyframe_cache_path`."""
    import pickle

    from superlidar.io import read_scans

    from .keyframes import add_descriptors, build_keyframes

    path = keyframe_cache_path(bag, kcfg, methods) if reuse else None
    if path is not None and path.is_file():
        with open(path, "rb") as f:
            ks = pickle.load(f)
        have = set(getattr(ks, "methods", ()))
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
    ks = build_keyframes([list(read_scans(bag))], kcfg, methods=tuple(methods), baselines=baselines)
    if path is not None:
        _save(ks, path)
    return ks


def _save(ks, path: Path) -> None:
    import pickle

    from superlidar.io.atomic import atomic_path

    with atomic_path(path) as tmp:
        with open(tmp, "wb") as f:
            pickle.dump(ks, f, protocol=pickle.HIGHEST_PROTOCOL)


def table(rows) -> str:
    """The Markdown loop table (precision '-' where nothing was detected)."""
    def f(v, nd=3):
        return "-" if v is None else (f"{v:.{nd}f}" if isinstance(v, float) else str(v))

    lines = ["| env | condition | speed m/s | method | detected | TP | FP | precision | recall | max F1 | "
             "ms/query | check ms | ATE odom m | ATE opt m |", "|" + "---|" * 14]
    for r in rows:
        lines.append(f"| {r['env']} | {r['condition']} | {r['speed']:.2f} | {r['method']} | {r['detected']} | "
                     f"{f(r['tp'])} | {f(r['fp'])} | {f(r['precision'] if r['detected'] else None)} | {f(r['recall'])} | "
                     f"{f(r['max_f1'])} | {f(r['ms_per_query'], 1)} | {f(r.get('ms_check_per_query'), 1)} | "
                     f"{f(r['ate_odometry'])} | "
                     f"{f(r['ate_optimized'])} |")
    return "\n".join(lines) + "\n"
