"""The densifier's images as shown (Rerun recordings and PNG previews) and its Rerun layout.

Under ``densify/``: per view (``pano``, or ``front``/``left``/``back``/``right``) the sparse input,
L2, L3 and D2 (depth colour map), each in its own 2D view; the 3D world with the fused sweep, the
sensor's path and axes. L2, L3 and D2 are empty where the sparse input had no return within
:data:`superlidar.viz.NO_RETURN_RADIUS` pixels: the network fills every pixel, but where the
sensor saw nothing (the sky) what it fills is made up, and a person should see no surface there.
"""

from __future__ import annotations

import numpy as np

from superlidar import viz

ROOT = "densify"
IMAGES = {"sparse": "sparse input (fused sweeps)", "L2": "L2: dense intensity",
          "L3": "L3: calibrated intensity", "D2": "D2: dense depth (m)"}
MAX_POINTS = 20000                                # of each fused sweep in the 3D world


def shown(sparse_intensity, sparse_depth, raw_intensity, intensity, depth) -> dict[str, np.ndarray]:
    """The four images of one view as they are shown: ``sparse``, ``L2``, ``L3``, ``D2``, the
    dense three 0 where the sparse input had no return near (:func:`superlidar.viz.no_return`)."""
    empty = viz.no_return(sparse_depth)
    return {"sparse": sparse_intensity, "L2": viz.blank(raw_intensity, empty),
            "L3": viz.blank(intensity, empty), "D2": viz.blank(depth, empty)}


def preview_rows(images: dict[str, np.ndarray], max_depth: float = 40.0) -> list[np.ndarray]:
    """The rows of a PNG preview, each in [0, 1]: sparse, L2, L3, D2 / ``max_depth``."""
    return [images["sparse"], images["L2"], images["L3"], images["D2"] / max_depth]


def log_frame(rec, views: dict[str, dict[str, np.ndarray]], T, poses, fused) -> None:
    """One densified frame (the caller set its time): ``views`` {view name: :func:`shown`
    images}, ``T`` the frame's pose, ``poses`` the path so far, ``fused`` the fused sweep (sensor
    frame)."""
    if rec is None:
        return
    for name, imgs in views.items():
        e = f"{ROOT}/{name}"
        viz.log_image(rec, f"{e}/sparse", imgs["sparse"])
        viz.log_image(rec, f"{e}/L2", imgs["L2"])
        viz.log_image(rec, f"{e}/L3", imgs["L3"])
        viz.log_depth(rec, f"{e}/D2", imgs["D2"])
    W = viz.world(ROOT)
    viz.log_pose(rec, f"{W}/sensor", T)
    viz.log_trajectory(rec, f"{W}/trajectory", poses)
    step = max(1, len(fused) // MAX_POINTS)
    viz.log_points(rec, f"{W}/points", fused.xyz[::step] @ T[:3, :3].T + T[:3, 3],
                   fused.intensity[::step] / 255.0)


def densify_layout(root: str = ROOT, views=("pano",), eye=None):
    """The densify run's views (a container, for :func:`superlidar.viz.blueprint`): a panorama's
    four images one above the other beside the world; four virtual cameras as tabs of 2 x 2.
    ``eye``: the world view's (:func:`superlidar.viz.eye_behind` the sensor path)."""
    import rerun.blueprint as rrb

    def images(v, box):
        return box(*[rrb.Spatial2DView(name=f"{v}: {title}" if v != "pano" else title,
                                       origin=f"{root}/{v}/{k}") for k, title in IMAGES.items()],
                   name=v)

    world = viz.world_view(root, "world: sweep, sensor path", eye)
    if tuple(views) == ("pano",):
        return rrb.Horizontal(images("pano", rrb.Vertical), world, column_shares=[2.2, 1], name="densify")
    return rrb.Horizontal(rrb.Tabs(*[images(v, lambda *a, name: rrb.Grid(*a, grid_columns=2, name=name))
                                     for v in views]),
                          world, column_shares=[2, 1], name="densify")
