"""Drives that come back to where they went: the loop-closure experiment's drives.

Each drive goes out along the scene's path and back 1 m beside it (or around it when the path is
closed), so every place is revisited, in the opposite direction on the way back. Long drives
(:func:`simulate_long_drive`) go round the long world's lap (:mod:`superlidar.sim.long_world`)
both ways for as long as asked, with a vibrating mount and fast turns.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from superlidar.config import knob
from superlidar.errors import InputError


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


# ----------------------------------------------------------------------------- long drives
@dataclass
class LongRouteConfig:
    """A long drive through :func:`superlidar.sim.long_world.make_long_world`: laps of its lap,
    every other one the other way round, for ``duration`` seconds (``bench loops``' duration)."""

    offset: float = knob(0.6, "keep this far right of the lap's centre line (m): the two "
                              "directions pass 2x apart", low=0.0)
    turn_radius: float = knob(2.0, "radius of the balloon turn that reverses at the hub (m)",
                              low=0.5)
    lateral_accel: float = knob(1.5, "the turns' lateral acceleration limit (m/s^2): fast turns",
                                low=0.1)
    corner_sigma: float = knob(0.8, "corner rounding (m)", low=0.1)
    vibration_m: float = knob(0.002, "the mount's vibration, RMS per axis at cruise (m)", low=0.0)
    vibration_deg: float = knob(0.2, "... and per rotation axis (deg)", low=0.0)


def _balloon(point, heading, radius: float, ahead: float = 1.0, n: int = 20) -> np.ndarray:
    """Waypoints of a balloon turn that leaves ``point`` ahead along unit ``heading`` and comes
    back to it heading the other way: a circle of ``radius`` whose nearest point lies ``ahead``
    m on (a right turn onto it, once round to the left, a right turn off it)."""
    h = np.asarray(heading, float)
    n_left = np.array([-h[1], h[0]])
    c = np.asarray(point, float) + (ahead + radius) * h
    phi = np.pi + np.linspace(0.0, 2 * np.pi, n + 1)           # from the near point, to the left
    return c + radius * (np.cos(phi)[:, None] * h + np.sin(phi)[:, None] * n_left)


def long_route(lap, length: float, offset: float = 0.6, turn_radius: float = 2.0) -> np.ndarray:
    """Waypoints of a drive of at least ``length`` m along the closed ``lap`` (first waypoint =
    last, the hub): the lap forward, a balloon turn, the lap backwards, a balloon turn, ... each
    pass ``offset`` m to the right of the centre line, so every place is revisited in both
    directions from the second lap on."""
    from superlidar.sim.scenes import offset_polyline

    wp = np.asarray(lap, float)
    if len(wp) < 3 or not is_closed(wp):
        raise InputError("a long route needs a closed lap (its last waypoint its first)")
    if not length > 0:
        raise InputError(f"a long route needs a positive length, got {length}")
    passes = [offset_polyline(wp, -offset), offset_polyline(wp[::-1], -offset)]
    lap_len = float(np.linalg.norm(np.diff(wp, axis=0), axis=1).sum())
    out, total, k = [passes[0]], lap_len, 0
    while total < length:
        a, b = passes[k % 2], passes[(k + 1) % 2]
        heading = a[-1] - a[-2]
        heading /= np.linalg.norm(heading)
        turn = _balloon(wp[0], heading, turn_radius)
        out += [turn, b]
        total += lap_len + 2 * np.pi * turn_radius
        k += 1
    return np.concatenate(out)


def simulate_long_drive(seed: int, speed: float, condition: str, duration: float, cache: Path,
                        world: int | None = None, route: LongRouteConfig | None = None):
    """(bag path, gt path) of a ``duration`` s long drive (:func:`long_route`) in the long world
    of world seed ``world`` (None: 0) with kind seed ``1000 + seed``, simulated unless already in
    ``cache``; day and night drives differ a little, as :func:`simulate_loop_drive`'s."""
    import hashlib
    from dataclasses import asdict

    from superlidar.sim.long_world import make_long_world
    from superlidar.sim.simulate import simulate_bag

    route = route or LongRouteConfig()
    w = 0 if world is None else int(world)
    tag = hashlib.sha256(repr(sorted(asdict(route).items())).encode()).hexdigest()[:8]
    bag = cache / f"long_w{w}_s{seed}_{speed:.2f}_{condition}_{duration:.0f}_{tag}"
    gt = Path(str(bag) + ".gt.tum")
    if bag.exists() and gt.exists():
        return bag, gt
    scene = make_long_world(w, seed=1000 + seed)
    drive = long_drive(scene, seed if condition == "day" else seed + 1, speed, duration, route)
    simulate_bag(scene, seed=drive.seed, duration=min(duration, drive.duration), out=bag,
                 condition=condition, drive=drive, progress=True)
    return bag, gt


def long_drive(scene, seed: int, speed: float, duration: float, route: LongRouteConfig | None = None):
    """The :class:`~superlidar.sim.drives.Drive` of a long route through ``scene`` that lasts at
    least ``duration`` s (its lap is the scene's ``drive_path``)."""
    from superlidar.sim.drives import make_drive

    route = route or LongRouteConfig()
    length = 1.1 * speed * duration + 20.0          # the turns are slower than the cruise
    for _ in range(5):
        wp = long_route(scene.drive_path, length, route.offset, route.turn_radius)
        drive = make_drive(scene, "robot", speed=speed, seed=seed, waypoints=wp, n_stops=0,
                           lateral_accel=route.lateral_accel, corner_sigma=route.corner_sigma,
                           vibration_m=route.vibration_m, vibration_deg=route.vibration_deg)
        if drive.duration >= duration:
            return drive
        length *= 1.5
    raise InputError(f"no long route of {duration:.0f} s found in {scene.name}")
