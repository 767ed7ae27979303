"""The learning core: U-Net + AFM + DCM densifier (paper Sec. III-B, III-C), its training, inference
and export. ``from densifier import Densifier`` loads trained weights for inference."""

from __future__ import annotations

__all__ = ["Densifier", "DensifyResult"]


def __getattr__(name):  # keep `import densifier` light (no torch until needed)
    if name in __all__:
        from densifier import infer
        return getattr(infer, name)
    raise AttributeError(name)
