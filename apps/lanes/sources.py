"""The image the lane detector is fed: what the densifier buys it (issue 38, item 4).

``ours`` the views densifier (its L2 or L3 and D2, :class:`apps.lanes.replay.LanePipeline`'s
``source``); ``ip_basic`` IP-basic's fill of the fused front view (Ku et al. 2018, fast mode:
intensity and depth filled, no compensation); ``sparse`` the fused front view as projected.
The same lane model, refinement and far-end step run on each; the visibility step runs where
the view has a dense depth (ours, IP-basic), not on the sparse view (no road to fit there).
"""

from __future__ import annotations

import numpy as np

from superlidar.errors import InputError

SOURCES = ("ours", "ip_basic", "sparse")


class IPBasicViews:
    """IP-basic in a views densifier's place: ``densify`` returns its filled intensity as both
    L3 and L2 (it compensates nothing) and its filled depth as D2."""

    path = None

    def densify(self, intensity: np.ndarray, depth: np.ndarray):
        from densifier.baselines import ip_basic
        from densifier.infer import DensifyResult

        inten, dep = ip_basic(intensity, depth, wrap=False, mode="fast")
        return DensifyResult(inten, inten, dep)


def source_pipeline(source: str, weights=None, densifier=None, precision: str = "auto",
                    detect=None):
    """The :class:`~apps.lanes.replay.LanePipeline` of one image source, the lane model and the
    steps after it set by ``detect`` (:class:`apps.lanes.config.LaneDetectConfig`; its
    ``source`` picks ours' L2 or L3 and must not be ``sparse`` when ``source`` is ``ours``)."""
    from apps.lanes.config import LaneDetectConfig
    from apps.lanes.replay import LanePipeline

    if source not in SOURCES:
        raise InputError(f"unknown image source {source!r}; choose from {', '.join(SOURCES)}")
    kw = (detect or LaneDetectConfig()).pipeline_kwargs()
    if source == "ours":
        if kw["source"] == "sparse":
            raise InputError("detect.source=sparse feeds no densified view: ask for the sparse "
                             "source in sources instead")
        return LanePipeline(weights, densifier, precision=precision, **kw)
    if source == "ip_basic":
        kw["source"] = "densified-l2"        # L2 = L3 here: IP-basic's fill
        return LanePipeline(weights, IPBasicViews(), precision=precision, **kw)
    kw["source"] = "sparse"
    return LanePipeline(weights, None, precision=precision, **kw)
