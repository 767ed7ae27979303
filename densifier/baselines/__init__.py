"""Baselines of the paper's Table I, reimplemented from their papers.

* :func:`ip_basic` (Ku et al. 2018): classical morphology, numpy/OpenCV, no learning.
* :class:`densifier.baselines.s2d.SparseToDense` (Ma et al. 2019, supervised).
* :class:`densifier.baselines.pncnn.PNCNN` (Eldesokey et al. 2020, normalized convolution).
* :class:`densifier.baselines.lidarnet.LidarNet` (Dai et al. 2022).
* :class:`densifier.baselines.released.ReleasedNet` (the authors' released network: S2D + an
  additive quadratic compensation).

The learned ones are torch modules with ``forward(intensity (B,1,H,W), depth (B,1,H,W) metres)
-> {"intensity", "depth", ...}``; they are imported lazily so that ``ip_basic`` needs no torch.
"""

from densifier.baselines.ip_basic import ip_basic

__all__ = ["ip_basic"]
