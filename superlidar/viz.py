"""Rerun logging shared by every command (``--rrd FILE``).

``with recording(path, app_id, root) as rec:`` gives a ``rerun.RecordingStream`` that saves to
``path`` (written to a temporary name and renamed when the block ends, so an interrupted command
never leaves a half-written recording), or ``None`` when no path was asked for. Every helper below
is a no-op on ``None``, so commands log unconditionally. Open the file with ``rerun FILE``.

Conventions of every recording: a command logs under its own root entity (``densify``, ``lanes``,
``loops``), its 3D world at ``<root>/world`` (REP-103, z up); per-frame data on the ``frame``
sequence timeline (the default one, named in every blueprint) and on ``sensor_time``, the sweep's
stamp as a real timestamp; run-level results (trajectories, loop edges, metrics) static, so they
show wherever the time cursor is. A recording carries its layout (``send_layout``); the demo joins
several into one recording (``join_recordings``), each part keeping its root.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

WORLD = "world"
TIMELINE = "frame"            # the default timeline of every recording
TIME = "sensor_time"          # the sweep's stamp, a timestamp (seconds since 1970)
NO_RETURN_RADIUS = 4          # px: a pixel farther than this from every return had none to show
DEPTH_COLORMAP = "turbo"
POINT_RADIUS_UI = 1.5         # 3D points drawn this many UI points wide, at any distance
LINE_WIDTH_UI = 3.0           # 3D lines (paths) likewise


@contextlib.contextmanager
def recording(path: str | os.PathLike | None, app_id: str = "superlidar", root: str | None = None,
              name: str | None = None):
    """A recording saved to ``path`` (None: no recording, ``None`` yielded). ``root``: the
    command's root entity; its ``<root>/world`` gets z-up view coordinates. ``name``: the
    recording's name in the viewer (default: ``root``)."""
    if path is None:
        yield None
        return
    import rerun as rr

    from superlidar.io.atomic import atomic_path, native_path

    native_path(path, "--rrd")
    with atomic_path(Path(path), suffix=".rrd") as tmp:
        rec = rr.RecordingStream(app_id)
        rec.save(native_path(tmp, "--rrd"))
        rec.set_log_time_enabled(False)     # only ``frame`` and ``sensor_time``: no wall-clock axis
        rec.set_log_tick_enabled(False)
        if name or root:
            rec.send_recording_name(name or root)
        rec.log(world(root), rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        try:
            yield rec
        finally:
            rec.flush()
            rec.disconnect()


def world(root: str | None = None) -> str:
    """The entity of a command's 3D world."""
    return f"{root}/{WORLD}" if root else WORLD


def set_frame(rec, index: int, stamp: float | None = None) -> None:
    """Data logged next belongs to frame ``index`` (and to the sweep stamp ``stamp``, seconds
    since 1970, on ``sensor_time``)."""
    if rec is None:
        return
    rec.set_time(TIMELINE, sequence=int(index))
    if stamp is not None:
        rec.set_time(TIME, timestamp=float(stamp))


def no_return(sparse_depth: np.ndarray, radius: int = NO_RETURN_RADIUS) -> np.ndarray:
    """True where a sparse image (depth, 0 = no return) has no return within ``radius`` pixels
    (a square window): there a dense image only shows what the network made up, and a preview
    shows it empty. (H, W) or (B, H, W) in, bool of the same shape out."""
    import cv2

    d = np.asarray(sparse_depth)
    hit = (d > 0).astype(np.uint8)
    k = np.ones((2 * radius + 1, 2 * radius + 1), np.uint8)
    near = np.stack([cv2.dilate(h, k) for h in hit.reshape(-1, *hit.shape[-2:])]).reshape(hit.shape)
    return near == 0


def blank(img: np.ndarray, empty: np.ndarray | None) -> np.ndarray:
    """``img`` with 0 ("no return") where ``empty`` is True; unchanged when ``empty`` is None."""
    return img if empty is None else np.where(empty, np.zeros((), img.dtype), img)


def to_u8(img01: np.ndarray) -> np.ndarray:
    """A [0, 1] float image as uint8 (NaN as 0)."""
    return (np.clip(np.nan_to_num(img01), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def log_image(rec, entity: str, img01: np.ndarray, empty: np.ndarray | None = None,
              static: bool = False) -> None:
    """A [0, 1] float image (grey) or an (H, W, 3) uint8 colour image; black where ``empty``."""
    if rec is None:
        return
    import rerun as rr

    img = img01 if img01.dtype == np.uint8 else to_u8(img01)
    rec.log(entity, rr.Image(blank(img, empty if img.ndim == 2 or empty is None else empty[..., None])),
            static=static)


def log_depth(rec, entity: str, depth_m: np.ndarray, empty: np.ndarray | None = None) -> None:
    """A depth image (m) in the depth colour map; 0 (and ``empty``) is the viewer's no-data."""
    if rec is None:
        return
    import rerun as rr

    d = blank(np.asarray(depth_m, dtype=np.float32), empty)
    rec.log(entity, rr.DepthImage(d, meter=1.0, colormap=DEPTH_COLORMAP))


def intensity_colours(values: np.ndarray) -> np.ndarray:
    """(N, 3) uint8 colours of intensities in [0, 1]: stretched to the scan's 99th percentile
    and mapped into the bright part of ``turbo``, so dark surfaces stay visible on the viewer's
    dark background."""
    import matplotlib

    v = np.nan_to_num(np.asarray(values, np.float64))
    top = float(np.percentile(v, 99)) if len(v) else 1.0
    v = np.clip(v / (top if top > 0 else 1.0), 0.0, 1.0)
    return (matplotlib.colormaps["turbo"](0.15 + 0.8 * v)[:, :3] * 255).astype(np.uint8)


def log_points(rec, entity: str, xyz: np.ndarray, values: np.ndarray | None = None,
               radius: float | None = None, static: bool = False) -> None:
    """3D points, coloured by ``values`` (e.g. intensity / 255) when given; ``radius`` in metres
    (None: :data:`POINT_RADIUS_UI` UI points at any distance)."""
    if rec is None:
        return
    import rerun as rr

    colors = None if values is None else intensity_colours(values)
    radii = rr.Radius.ui_points(POINT_RADIUS_UI) if radius is None else radius
    rec.log(entity, rr.Points3D(np.asarray(xyz, dtype=np.float32), colors=colors, radii=radii),
            static=static)


def log_trajectory(rec, entity: str, poses, color=(255, 160, 0), radius: float | None = None,
                   static: bool = False) -> None:
    """A trajectory (sequence of 4x4 world_T_sensor, or (N, 3) positions) as a 3D line strip;
    ``radius`` in metres (None: :data:`LINE_WIDTH_UI` UI points wide at any distance)."""
    if rec is None or len(poses) == 0:
        return
    xyz = np.asarray(poses, dtype=np.float64)
    xyz = xyz[:, :3, 3] if xyz.ndim == 3 else xyz
    log_lines3d(rec, entity, [xyz], color, radius, static)


def log_lines3d(rec, entity: str, strips, color=(0, 200, 255), radius: float | None = None,
                static: bool = False) -> None:
    if rec is None:
        return
    import rerun as rr

    radii = rr.Radius.ui_points(LINE_WIDTH_UI / 2) if radius is None else radius
    rec.log(entity, rr.LineStrips3D([np.asarray(s, dtype=np.float32) for s in strips],
                                    colors=[color], radii=radii), static=static)


def log_pose(rec, entity: str, world_T_sensor: np.ndarray, axis_length: float = 1.0) -> None:
    """The sensor pose, drawn as its axes (x red forward, y green left, z blue up)."""
    if rec is None:
        return
    import rerun as rr

    T = np.asarray(world_T_sensor, dtype=np.float64)
    rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]),
            rr.TransformAxes3D(axis_length))


def log_text(rec, entity: str, markdown: str) -> None:
    """A static markdown document (metrics tables, legends) for a text view."""
    if rec is None:
        return
    import rerun as rr

    rec.log(entity, rr.TextDocument(markdown, media_type=rr.MediaType.MARKDOWN), static=True)


# -- layouts --------------------------------------------------------------------------------------
def blueprint(*parts, active_tab: int | str | None = None):
    """A ``rerun.blueprint.Blueprint`` of one container (or several, as tabs), opening on the
    ``frame`` timeline at its latest frame with the side panels folded away."""
    import rerun.blueprint as rrb

    root = parts[0] if len(parts) == 1 else rrb.Tabs(*parts, active_tab=active_tab)
    return rrb.Blueprint(root, rrb.TimePanel(timeline=TIMELINE, play_state="following", state="collapsed"),
                         rrb.BlueprintPanel(state="collapsed"), rrb.SelectionPanel(state="collapsed"),
                         auto_views=False)


def world_view(root: str | None, name: str = "world", eye=None, contents=None):
    """The 3D view of ``<root>/world``; ``eye``: (position, look_target) in the world, or None
    (the viewer's own choice)."""
    import rerun.blueprint as rrb

    kw = {} if contents is None else {"contents": contents}
    if eye is not None:
        kw["eye_controls"] = rrb.EyeControls3D(position=eye[0], look_target=eye[1], eye_up=(0, 0, 1))
    return rrb.Spatial3DView(name=name, origin=world(root), **kw)


def eye_over(points: np.ndarray, elevation_deg: float = 60.0) -> tuple[np.ndarray, np.ndarray] | None:
    """An eye (position, target) that sees all of ``points`` (N, 3): above their centre, drawn
    back along their longest horizontal direction, so a long path runs up the view; None for no
    point."""
    p = np.asarray(points, np.float64).reshape(-1, 3)
    p = p[np.isfinite(p).all(1)]
    if not len(p):
        return None
    lo, hi = p.min(0), p.max(0)
    centre = 0.5 * (lo + hi)
    xy = p[:, :2] - p[:, :2].mean(0)
    axis = np.linalg.svd(xy, full_matrices=False)[2][0] if len(p) > 1 and np.ptp(xy, 0).max() > 0 \
        else np.array([1.0, 0.0])
    e = np.radians(elevation_deg)
    d = np.array([-axis[0] * np.cos(e), -axis[1] * np.cos(e), np.sin(e)])
    dist = max(1.45 * float(np.linalg.norm(hi - lo)), 5.0)   # the whole path in a ~50 deg view
    return centre + d * dist, centre


def eye_behind(positions: np.ndarray, back: float = 16.0, up: float = 10.0, ahead: float = 8.0):
    """An eye (position, target) behind and above the last of a path's ``positions`` (N, 3),
    looking ahead along its last heading; None for no position."""
    p = np.asarray(positions, np.float64).reshape(-1, 3)
    if not len(p):
        return None
    d = p[-1] - p[max(0, len(p) - 6)]
    d[2] = 0.0
    n = float(np.linalg.norm(d))
    d = d / n if n > 1e-6 else np.array([1.0, 0.0, 0.0])
    return p[-1] - back * d + (0.0, 0.0, up), p[-1] + ahead * d


def logged_path(path: str | os.PathLike, entity: str) -> np.ndarray:
    """(N, 3) points of the last line strip logged at ``entity`` in a ``.rrd`` (a trajectory), or
    (0, 3) when there is none."""
    from rerun.chunk import RrdReader

    strips = [v for c in RrdReader(str(path)).stream() if c.entity_path == "/" + entity.strip("/")
              for v in c.to_record_batch().to_pydict().get("LineStrips3D:strips", []) if v]
    return np.asarray(strips[-1][0], np.float64).reshape(-1, 3) if strips else np.zeros((0, 3))


def send_layout(rec, layout) -> None:
    """Send ``layout`` (a ``Blueprint``) with the recording, as its default and active one."""
    if rec is None:
        return
    rec.send_blueprint(layout, make_active=True, make_default=True)


def join_recordings(parts: list[str | os.PathLike], out: str | os.PathLike, layout,
                    app_id: str = "superlidar-demo", name: str = "demo") -> None:
    """One recording at ``out`` holding every entity of the recordings ``parts`` (each under its
    own root, so nothing collides) and one ``layout``; written atomically."""
    import rerun as rr
    from rerun.chunk import RrdReader

    from superlidar.io.atomic import atomic_path, native_path

    with atomic_path(Path(out), suffix=".rrd") as tmp:
        rec = rr.RecordingStream(app_id)
        rec.save(native_path(tmp, "--rrd"))
        rec.send_recording_name(name)
        for p in parts:
            rec.send_chunks([c for c in RrdReader(str(p)).stream()
                             if not c.entity_path.startswith("/__properties")])
        send_layout(rec, layout)
        rec.flush()
        rec.disconnect()


# -- reading a recording back ---------------------------------------------------------------------
CONTAINER_KINDS = {1: "tabs", 2: "horizontal", 3: "vertical", 4: "grid"}


def describe(path: str | os.PathLike) -> dict:
    """What a ``.rrd`` holds, read with rerun's own reader (tests and the screenshot check use
    it): ``recordings`` [(application id, name)], ``entities`` {path: sorted archetype names},
    ``static`` {path: logged static only}, ``timelines`` {name: arrow type}, and of its blueprint
    ``timeline`` (the time panel's), ``views`` [(kind, name, origin)] and ``layout``, the tree of
    containers ({"kind", "shares", "columns", "active", "children"}) with views as leaves
    ({"kind", "name", "origin"}); ``layout`` is None without a blueprint."""
    import uuid

    from rerun.chunk import RrdReader

    r = RrdReader(str(path))
    recs = r.recordings()
    out = {"recordings": [], "entities": {}, "static": {}, "timelines": {}, "views": [],
           "timeline": None, "layout": None}
    name = None
    for c in r.stream(store=recs[0]) if recs else []:
        b = c.to_record_batch()
        ent = c.entity_path
        for f in b.schema:
            meta = {k.decode(): v.decode() for k, v in (f.metadata or {}).items()}
            if meta.get("rerun:kind") == "index":
                out["timelines"][f.name] = str(f.type)
            elif meta.get("rerun:kind") == "data" and not ent.startswith("/__properties"):
                arch = meta.get("rerun:archetype", "").rsplit(".", 1)[-1]
                out["entities"].setdefault(ent, set()).add(arch)
            if f.name.endswith("RecordingInfo:name"):
                name = b.column(f.name).to_pylist()[0]
                name = name[0] if isinstance(name, list) else name
        if not ent.startswith("/__properties"):
            out["static"][ent] = out["static"].get(ent, True) and c.is_static
    out["entities"] = {k: sorted(v) for k, v in out["entities"].items()}
    out["recordings"] = [(e.application_id, name) for e in recs]
    bps = r.blueprints()
    if not bps:
        return out
    rows: dict[str, dict] = {}
    for c in r.stream(store=bps[0]):       # the last value of each component wins
        for k, v in c.to_record_batch().to_pydict().items():
            if v and v[-1] is not None:
                rows.setdefault(c.entity_path.lstrip("/"), {})[k] = v[-1]
    out["timeline"] = (rows.get("time_panel", {}).get("TimePanelBlueprint:timeline") or [None])[0]

    def node(key: str):
        d = rows.get(key, {})
        if key.startswith("view/"):
            leaf = {"kind": d["ViewBlueprint:class_identifier"][0],
                    "name": (d.get("ViewBlueprint:display_name") or [None])[0],
                    "origin": d["ViewBlueprint:space_origin"][0], "key": key}
            out["views"].append((leaf["kind"], leaf["name"], leaf["origin"]))
            return leaf
        kind = CONTAINER_KINDS.get(d.get("ContainerBlueprint:container_kind", [0])[0], "?")
        return {"kind": kind, "name": (d.get("ContainerBlueprint:display_name") or [None])[0],
                "shares": d.get("ContainerBlueprint:col_shares" if kind == "horizontal"
                                else "ContainerBlueprint:row_shares"),
                "columns": (d.get("ContainerBlueprint:grid_columns") or [None])[0],
                "active": (d.get("ContainerBlueprint:active_tab") or [None])[0],
                "key": key, "children": [node(k) for k in d.get("ContainerBlueprint:contents", [])]}

    root = rows.get("viewport", {}).get("ViewportBlueprint:root_container")
    if root is not None:
        out["layout"] = node(f"container/{uuid.UUID(bytes=bytes(root[0]))}")
    return out
