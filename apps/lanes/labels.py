"""Lane labels from the scene's geometry: the 3D lanes as labels use them (double lines merged),
the ray-cast dense view at a true pose, and the TuSimple labels visible in it. The lane dataset's
builder and the replay's ``--labels <bag>.lanes.json`` label with the same functions."""

from __future__ import annotations

import numpy as np


# -- labels ------------------------------------------------------------------------------------
def merge_double_lines(lanes: list, styles: list | None) -> list[np.ndarray]:
    """The scene's lane polylines with each double line (two strands 0.24 m apart, style
    ``"double"``, consecutive) replaced by its centre line: one lane boundary is one label, as
    in TuSimple (whose annotators draw a double line as one lane). Without styles (or with a
    style list of another length) the lanes are returned as they are."""
    lanes = [np.asarray(l, dtype=np.float64) for l in lanes]
    if not styles or len(styles) != len(lanes):
        return lanes
    out, i = [], 0
    while i < len(lanes):
        a = lanes[i]
        if (styles[i] == "double" and i + 1 < len(lanes) and styles[i + 1] == "double"
                and lanes[i + 1].shape == a.shape):
            out.append(0.5 * (a + lanes[i + 1]))
            i += 2
        else:
            out.append(a)
            i += 1
    return out


def dense_view(sim, world_T_sensor: np.ndarray, rig, t: float, view: str = "front",
               seed: int = 0) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The exact dense view at a pose: one ray per pixel centre (H * W rays).

    Returns float32 (intensity [0, 1], range m, reflectance [0, 1]) images, 0 where no return.
    Noise-free: a return counts where the sensor's reflectivity-dependent maximum range
    (``R_max = 40 m (rho sqrt(cos a) / 0.1)^0.269``, x 0.9 by day) reaches it; intensity is
    Eq. 6-7 quantised to Livox counts, like a sweep's points. Moving agents stand at time ``t``.
    """
    from superlidar.intensity import intensity_linear, quantize_livox

    T = np.asarray(world_T_sensor, np.float64)
    b = rig.pixel_bearings(view).reshape(-1, 3)
    d = np.ascontiguousarray((b @ T[:3, :3].T).astype(np.float32))
    o = np.ascontiguousarray(np.broadcast_to(T[:3, 3].astype(np.float32), d.shape))
    res = sim.trace(o, d, np.full(len(d), t), np.random.default_rng(seed), sim._agents_at(t))
    dist, rho, cos_a = res["dist"], res["rho"], res["cos"]
    sn = sim.sensor
    ok = np.isfinite(dist) & (dist >= sn.min_range)
    rho_eff = np.maximum(rho, 1e-4) * np.sqrt(np.clip(cos_a, 1e-4, 1.0))
    r_max = np.minimum(sn.range_at_10pct * (rho_eff * 10.0) ** sn.range_exponent, sn.max_range_cap)
    if sim.condition == "day":
        r_max = r_max * sn.day_range_factor
    ok &= dist <= r_max
    R = np.where(ok, dist, 0.0).astype(np.float32)
    raw = np.zeros(len(R), np.float32)
    if ok.any():
        raw[ok] = quantize_livox(intensity_linear(R[ok], cos_a[ok], rho[ok], sim.model), rho[ok] > 1.0)
    refl = np.where(ok, np.minimum(rho, 1.0), 0.0).astype(np.float32)
    shape = (rig.height, rig.width)
    return (raw / 255.0).reshape(shape), R.reshape(shape), refl.reshape(shape)


def geometry_labels(sim, lanes_world, world_T_sensor, rig, t: float, seed: int = 0):
    """``(labels, (intensity, depth, reflectance))``: the TuSimple lanes of the front view at a
    true pose, a lane point kept only where the scene's ray-cast depth (:func:`dense_view`,
    agents at time ``t``) shows it, and that dense view: labels from geometry, whatever a
    densifier makes of the view."""
    from superlidar.sim.dataset import lane_labels

    view = dense_view(sim, world_T_sensor, rig, t, seed=seed)
    return lane_labels(lanes_world, world_T_sensor, rig, "front", depth=view[1]), view


def label_lanes(scene) -> list:
    """The 3D lanes of a street scene as the labels use them (double centre lines merged)."""
    from superlidar.sim.simulate import scene_lanes

    return merge_double_lines(scene_lanes(scene), list(getattr(scene, "lane_styles", [])))
