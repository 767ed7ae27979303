"""Drives that come back to where they went: the loop-closure experiment's drives.

Each drive goes out along the scene's path and back 1 m beside it (or around it when the path is
closed), so every place is revisited, in the opposite direction on the way back.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np


def is_closed(path) -> bool:
    """Whether a drive path ends where it starts (a lap) rather than at another place."""
    wp = np.asarray(path, dtype=float)
    return bool(np.allclose(wp[0], wp[-1]))


def closed_path(scene, offset: float = 1.0, max_length: float | None = None) -> np.ndarray:
    """The scene's drive path, closed: itself if it already is (one lap), else out and back
    ``offset`` m to the left of the way out (a thin racetrack), the way out cut to
    ``max_length / 2`` so that the drive comes back within its duration. Reversing on the very
    same line would make the drive turn 180 deg on the spot in one sweep (the smoothed path has a
    cusp there), which no robot does and no LiDAR odometry follows."""
    wp = np.asarray(scene.drive_path, dtype=float)
    if is_closed(wp):
        return wp
    if max_length is not None:
        s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))]
        half = 0.5 * max_length
        if s[-1] > half:
            k = int(np.searchsorted(s, half))
            end = wp[k - 1] + (wp[k] - wp[k - 1]) * (half - s[k - 1]) / max(s[k] - s[k - 1], 1e-9)
            wp = np.concatenate([wp[:k], end[None]])
    d = np.diff(wp, axis=0)
    d /= np.maximum(np.linalg.norm(d, axis=1, keepdims=True), 1e-9)
    seg_n = np.stack([-d[:, 1], d[:, 0]], 1)                   # left normal of each segment
    n = np.concatenate([seg_n[:1], seg_n[:-1] + seg_n[1:], seg_n[-1:]])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-9)
    back = (wp + offset * n)[::-1]
    return np.concatenate([wp, back, wp[:1]])


def start_at(path, fraction: float) -> np.ndarray:
    """The closed ``path`` driven from ``fraction`` (0..1) of its length on: the same loop, from
    another place and heading (a second session of one place that began elsewhere)."""
    wp = np.asarray(path, dtype=float)
    if not 0.0 <= fraction < 1.0:
        raise ValueError(f"start fraction {fraction}: expected 0 <= f < 1")
    if fraction == 0.0:
        return wp
    s = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(wp, axis=0), axis=1))]
    at = fraction * s[-1]
    k = int(np.searchsorted(s, at, side="right"))          # s[k-1] <= at < s[k]
    p = wp[k - 1] + (wp[k] - wp[k - 1]) * (at - s[k - 1]) / max(s[k] - s[k - 1], 1e-9)
    return np.concatenate([p[None], wp[k:], wp[1:k], p[None]])


def simulate_loop_drive(kind: str, seed: int, speed: float, condition: str, duration: float, cache: Path,
                        whole_lap: bool = True, world: int | None = None, start: float = 0.0):
    """(bag path, gt path) of one drive, simulated unless already in ``cache``. An out-and-back
    drive fits in ``duration``; a closed path is driven for one whole lap, however long
    (``whole_lap=False``: for ``duration`` at most). The scene is the kind's seed ``1000 +
    seed``, its fixed plan or with ``world`` a fresh layout (:func:`make_world`). ``start``: the
    drive begins that fraction of the closed path along it (:func:`start_at`)."""
    from superlidar.sim.drives import make_drive
    from superlidar.sim.scenes import make_world
    from superlidar.sim.simulate import simulate_bag

    tag = f"s{seed}" if world is None else f"w{world}_s{seed}"
    name = (f"{kind}_{tag}_{speed:.2f}_{condition}_{duration:.0f}_back{'' if whole_lap else '_cut'}"
            + (f"_start{start:.2f}" if start else ""))
    bag = cache / name
    gt = Path(str(bag) + ".gt.tum")
    if bag.exists() and gt.exists():
        return bag, gt
    scene = make_world(kind, world, seed=1000 + seed)
    drive_seed = seed if condition == "day" else seed + 1     # the two drives differ a little
    # 0.85: the turns and the start and stop are slower than the cruise speed
    path = start_at(closed_path(scene, max_length=0.85 * speed * duration), start)
    drive = make_drive(scene, "robot", speed=speed, seed=drive_seed, waypoints=path, n_stops=0)
    dur = float(drive.duration if is_closed(scene.drive_path) and whole_lap
                else min(duration, drive.duration))
    simulate_bag(scene, seed=drive_seed, duration=dur, out=bag, condition=condition, drive=drive,
                 progress=True)
    return bag, gt
