"""The non-repeating-scan LiDAR simulator (Livox MID-360 model) and its procedural scenes.

* :mod:`superlidar.sim.pattern`: :class:`ScanPattern` (MID-360 model, Livox pattern files).
* :mod:`superlidar.sim.scenes`: ``SCENE_KINDS``, ``DEFAULT_SCENES``, :func:`make_scene`,
  :func:`make_world` (a fresh layout of a kind from a world seed).
* :mod:`superlidar.sim.lidar`: :class:`LidarSimulator` (embree ray casting, Eq. 6-7 intensity).

Submodules are imported lazily so that ``import superlidar.sim`` stays cheap.
"""

from __future__ import annotations

import importlib

_EXPORTS = {
    "ScanPattern": "superlidar.sim.pattern",
    "SCENE_KINDS": "superlidar.sim.scenes",
    "DEFAULT_SCENES": "superlidar.sim.scenes",
    "make_scene": "superlidar.sim.scenes",
    "make_world": "superlidar.sim.scenes",
    "wall_scene": "superlidar.sim.scenes",
    "Scene": "superlidar.sim.scenes",
    "LidarSimulator": "superlidar.sim.lidar",
}

__all__ = list(_EXPORTS)


def __getattr__(name):
    if name in _EXPORTS:
        return getattr(importlib.import_module(_EXPORTS[name]), name)
    raise AttributeError(f"module 'superlidar.sim' has no attribute {name!r}")
