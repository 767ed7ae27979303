"""Rerun logging shared by every command (``--rrd FILE``).

``with recording(path) as rec:`` gives a ``rerun.RecordingStream`` that saves to ``path``
(written to a temporary name and renamed when the block ends, so an interrupted command never
leaves a half-written recording), or ``None`` when no path was asked for. Every helper below is a
no-op on ``None``, so commands log unconditionally. Open the file with ``rerun FILE``.
"""

from __future__ import annotations

import contextlib
import os
from pathlib import Path

import numpy as np

WORLD = "world"


@contextlib.contextmanager
def recording(path: str | os.PathLike | None, app_id: str = "superlidar"):
    if path is None:
        yield None
        return
    import rerun as rr

    from superlidar.io.atomic import atomic_path, native_path

    native_path(path, "--rrd")
    with atomic_path(Path(path), suffix=".rrd") as tmp:
        rec = rr.RecordingStream(app_id)
        rec.save(native_path(tmp, "--rrd"))
        rec.log(WORLD, rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        try:
            yield rec
        finally:
            rec.flush()
            rec.disconnect()


def set_frame(rec, index: int, stamp: float | None = None) -> None:
    if rec is None:
        return
    rec.set_time("frame", sequence=int(index))
    if stamp is not None:
        rec.set_time("sensor_time", duration=float(stamp))


def _to_u8(img01: np.ndarray) -> np.ndarray:
    return (np.clip(np.nan_to_num(img01), 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)


def log_image(rec, entity: str, img01: np.ndarray) -> None:
    """A [0, 1] float image (grey) or an (H, W, 3) uint8 colour image."""
    if rec is None:
        return
    import rerun as rr

    img = img01 if img01.dtype == np.uint8 else _to_u8(img01)
    rec.log(entity, rr.Image(img))


def log_depth(rec, entity: str, depth_m: np.ndarray) -> None:
    if rec is None:
        return
    import rerun as rr

    rec.log(entity, rr.DepthImage(np.asarray(depth_m, dtype=np.float32), meter=1.0))


def log_points(rec, entity: str, xyz: np.ndarray, values: np.ndarray | None = None,
               radius: float = 0.03) -> None:
    """3D points, coloured by ``values`` in [0, 1] (e.g. intensity / 255) when given."""
    if rec is None:
        return
    import rerun as rr

    colors = None
    if values is not None:
        import matplotlib

        colors = (matplotlib.colormaps["viridis"](np.clip(values, 0, 1))[:, :3] * 255).astype(np.uint8)
    rec.log(entity, rr.Points3D(np.asarray(xyz, dtype=np.float32), colors=colors, radii=radius))


def log_trajectory(rec, entity: str, poses, color=(255, 160, 0)) -> None:
    """A trajectory (sequence of 4x4 world_T_sensor) as a 3D line strip."""
    if rec is None or len(poses) == 0:
        return
    import rerun as rr

    xyz = np.asarray([np.asarray(p)[:3, 3] for p in poses], dtype=np.float32)
    rec.log(entity, rr.LineStrips3D([xyz], colors=[color]))


def log_lines3d(rec, entity: str, strips, color=(0, 200, 255), radius: float | None = None) -> None:
    if rec is None:
        return
    import rerun as rr

    rec.log(entity, rr.LineStrips3D([np.asarray(s, dtype=np.float32) for s in strips],
                                    colors=[color], radii=radius))


def log_pose(rec, entity: str, world_T_sensor: np.ndarray) -> None:
    if rec is None:
        return
    import rerun as rr

    T = np.asarray(world_T_sensor, dtype=np.float64)
    rec.log(entity, rr.Transform3D(translation=T[:3, 3], mat3x3=T[:3, :3]))
