"""Every densification network by name: ``build_model(arch, **kwargs) -> nn.Module``.

All share ``forward(intensity (B,1,H,W), depth (B,1,H,W) metres) -> {"intensity", "depth",
["compensated"]}``. "ours" is :class:`densifier.model.SuperDensifier`; the learned baselines are
imported lazily from :mod:`densifier.baselines` (written by the evaluation side).
"""

from __future__ import annotations

import importlib

ARCHS: dict[str, str] = {
    "ours": "densifier.model:SuperDensifier",
    "s2d": "densifier.baselines.s2d:SparseToDense",
    "pncnn": "densifier.baselines.pncnn:PNCNN",
    "lidarnet": "densifier.baselines.lidarnet:LidarNet",
    "released": "densifier.baselines.released:ReleasedNet",
}


def model_class(arch: str):
    if arch not in ARCHS:
        raise KeyError(f"unknown arch {arch!r}; choose one of {', '.join(ARCHS)}")
    module, name = ARCHS[arch].split(":")
    return getattr(importlib.import_module(module), name)


def build_model(arch: str, **kwargs):
    """Instantiate ``arch`` with ``kwargs`` (for "ours": width, afm, dcm, circular, geometry, ...)."""
    return model_class(arch)(**kwargs)


def default_kwargs(arch: str, mode: str, width: int | None = None, afm: bool = True,
                   dcm: bool = True, passthrough: bool = False, prefill: tuple = ()) -> dict:
    """Constructor arguments the training command passes for ``arch`` in ``mode`` (pano|views)."""
    if arch != "ours":
        kw = {"circular": mode == "pano"}      # every model wraps the panorama in azimuth
        if width is not None:
            kw["width"] = int(width)
        return kw
    kw = {"afm": bool(afm), "dcm": bool(dcm), "passthrough": bool(passthrough),
          "prefill": [int(k) for k in prefill], "circular": mode == "pano",
          "geometry": "pano" if mode == "pano" else "view"}
    if width is not None:
        kw["width"] = int(width)
    return kw
