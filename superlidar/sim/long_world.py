"""A large world for long drives, built to make LiDAR odometry drift: the loop closure's test.

One lap (the scene's ``drive_path``, closed, counter-clockwise from the hub at the origin) runs
through what a MID-360's odometry finds hard, each drawn afresh from the world seed:

* **a long featureless corridor** (25-40 m, 2.6-3.6 m wide, plain walls and a ceiling at 3 m,
  open at both ends): along its axis nothing constrains a scan match;
* **a fast turn** at its exit (a sharp 90 deg corner) and a **slalom** (corners every 6 m,
  1.5-2.5 m to either side) on the way back;
* **a ramp** (0.8-1.5 m up at 10-14 %, a deck of 4-8 m, down again, 5 m wide, side walls): the
  height changes, the robot pitches (``Scene.ground_height`` carries it to the drive);
* **an open field** with little structure (3-6 lamp poles, at most 2 trees) inside and north of
  the lap, crossed on the way back;
* a **hub** with a few buildings at the start, where every lap begins and ends.

:func:`superlidar.sim.loop_drive.long_route` turns the lap into a drive of any length, both
directions.
"""

from __future__ import annotations

import numpy as np

from superlidar.sim.scenes import Kit, Scene

KIND = "long_loop"


def _ramp_profile(rise: float, slope: float, deck: float, blend: float = 2.0, step: float = 0.05):
    """(u, h): height along the ramp from its foot, C1 (the slope goes 0 -> slope -> 0 -> -slope
    -> 0 with linear blends of ``blend`` m), up ``rise`` m, a flat ``deck``, down again."""
    up = rise / slope + blend                      # length of one ramp, blends included
    knots_u = np.cumsum([0.0, blend, up - 2 * blend, blend, deck, blend, up - 2 * blend, blend])
    knots_s = np.array([0.0, slope, slope, 0.0, 0.0, -slope, -slope, 0.0])
    u = np.arange(0.0, knots_u[-1] + step / 2, step)
    s = np.interp(u, knots_u, knots_s)
    h = np.concatenate([[0.0], np.cumsum(0.5 * (s[1:] + s[:-1]) * np.diff(u))])
    return u, np.maximum(h, 0.0)


def make_long_world(world: int = 0, seed: int = 1000) -> Scene:
    """The long-drive world of world seed ``world`` (and kind seed ``seed``); see the module doc."""
    from superlidar.sim.seeds import sub_seed

    rng = np.random.default_rng(sub_seed("long", int(world), int(seed)))
    lc, w = rng.uniform(25, 40), rng.uniform(2.6, 3.6)           # corridor
    xc0 = 8.0
    xc1 = xc0 + lc
    xr = xc1 + rng.uniform(6, 9)                                # the north leg (ramp) at x = xr
    rise, slope, deck = rng.uniform(0.8, 1.5), rng.uniform(0.10, 0.14), rng.uniform(4, 8)
    ramp_u, ramp_h = _ramp_profile(rise, slope, deck)
    yr0 = rng.uniform(6, 8)
    yr1 = yr0 + ramp_u[-1]
    ytop = yr1 + rng.uniform(6, 9)
    wr = 5.0
    extent = (-30.0, -25.0, xr + 30.0, ytop + 35.0)
    name = f"{KIND}-w{int(world)}"
    k = Kit(name, KIND, int(seed), extent, fill="grass", ground_pixel=0.08)
    k.rng = np.random.default_rng(sub_seed("long-objects", int(world), int(seed)))
    k.ground.paint_rect(0.0, 0.0, 14.0, 14.0, 0.0, "paving")     # the hub's square
    # the corridor: two plain walls and a ceiling, open at both ends
    for side in (-1, 1):
        k.b.box(((xc0 + xc1) / 2, side * (w / 2 + 0.15), 1.5), (lc, 0.3, 3.0), 0.0, k.m["concrete"])
    k.b.box(((xc0 + xc1) / 2, 0.0, 3.1), (lc, w + 0.6, 0.2), 0.0, k.m["concrete"])
    # the ramp along +y at x = xr: its top as 0.5 m strips, vertical side walls down to the ground
    ys = yr0 + np.arange(0.0, ramp_u[-1] + 0.25, 0.5)
    hs = np.interp(ys - yr0, ramp_u, ramp_h)
    xa, xb = xr - wr / 2, xr + wr / 2
    for (y0, h0), (y1, h1) in zip(zip(ys[:-1], hs[:-1]), zip(ys[1:], hs[1:])):
        k.b.quad((xa, y0, h0), (xb, y0, h0), (xb, y1, h1), (xa, y1, h1), k.m["concrete"],
                 origin=(0, 0, 0), u=(1, 0, 0), v=(0, 1, 0))
        for x in (xa, xb):
            if max(h0, h1) > 1e-3:
                k.b.quad((x, y0, 0.0), (x, y1, 0.0), (x, y1, h1), (x, y0, h0), k.m["kerb"],
                         origin=(x, 0.0, 0.0), u=(0, 1, 0), v=(0, 0, 1))

    def ground_height(x, y, _u=ramp_u, _h=ramp_h):
        x, y = np.asarray(x, np.float64), np.asarray(y, np.float64)
        on = (np.abs(x - xr) <= wr / 2) & (y >= yr0) & (y <= yr1)
        return np.where(on, np.interp(y - yr0, _u, _h), 0.0)

    # the lap: east through the corridor, a sharp corner, north over the ramp, west across the
    # open field, south through the slalom back to the hub
    amp = rng.uniform(1.5, 2.5)
    slalom = [((amp if i % 2 == 0 else -amp), y)
              for i, y in enumerate(np.arange(ytop - 10.0, 9.0, -6.0))]
    lap = [(0.0, 0.0), (xr, 0.0), (xr, ytop), (0.0, ytop)] + slalom + [(0.0, 0.0)]
    k.drive_path = lap
    k.keep_path_free(np.array(lap), 3.0)
    for cx, cy in ((-4.5, 0.0), (0.0, -4.5)):      # the balloon turns at the hub stay free
        k.occupy(cx, cy, 4.0)
    # the hub's buildings (structure to recognise a place by), a bench, a tree
    for bx, by in ((-16.0, 13.0), (-16.0, -13.0), (14.0, -14.0)):
        k.building(bx + rng.uniform(-2, 2), by + rng.uniform(-2, 2), rng.uniform(8, 12),
                   rng.uniform(7, 11), rng.uniform(6, 14), 0.0)
    k.bench(-6.0, 7.0, 0.0)
    k.tree(6.0, 7.0 + rng.uniform(0, 2))
    # beyond the ramp: a building or two, far from the path
    for _ in range(int(rng.integers(1, 3))):
        k.building(xr + rng.uniform(14, 20), rng.uniform(0, ytop), rng.uniform(8, 14),
                   rng.uniform(8, 14), rng.uniform(5, 12), 0.0)
    # the open field: a few poles and trees, nothing else
    field = (3.0, w / 2 + 4.0, xr - 4.0, ytop + 30.0)
    k.scatter(int(rng.integers(3, 7)), lambda x, y: k.pole(x, y, 5.0), margin=0.0, region=field, r=1.0)
    k.scatter(int(rng.integers(0, 3)), lambda x, y: k.tree(x, y), margin=0.0, region=field, r=2.0)
    scene = k.finish()
    scene.ground_height = ground_height
    return scene
