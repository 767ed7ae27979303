"""Lane non-maximum suppression on the CPU, in PyTorch (LaneATT's NMS without its CUDA kernel).

Two lanes are duplicates when the mean horizontal distance over the rows both of them cover is
below ``threshold`` pixels. Lanes that share no row are never duplicates.
"""

from __future__ import annotations

import torch


def pairwise_lane_distance(xs: torch.Tensor) -> torch.Tensor:
    """(N, N) mean |x_i - x_j| over rows valid (finite) in both lanes; inf where none are shared."""
    m = torch.isfinite(xs)
    x = torch.where(m, xs, torch.zeros((), dtype=xs.dtype))
    both = (m[:, None] & m[None]).to(xs.dtype)
    d = ((x[:, None] - x[None]).abs() * both).sum(-1)
    n = both.sum(-1)
    return torch.where(n > 0, d / n.clamp_min(1), torch.full_like(d, float("inf")))


def lane_nms(xs: torch.Tensor, scores: torch.Tensor, threshold: float,
             top_k: int | None = None) -> torch.Tensor:
    """Indices of the lanes kept, best score first.

    ``xs`` (N, S) lane x per row, NaN where a lane has no point; ``scores`` (N,). Greedy: take the
    best remaining lane, drop every lane within ``threshold`` of it, repeat (at most ``top_k``).
    """
    if xs.numel() == 0:
        return torch.zeros(0, dtype=torch.long)
    order = torch.argsort(scores, descending=True)
    dup = pairwise_lane_distance(xs[order].float()) < threshold
    alive = torch.ones(len(order), dtype=torch.bool)
    keep = []
    for i in range(len(order)):
        if not alive[i]:
            continue
        keep.append(i)
        if top_k is not None and len(keep) >= top_k:
            break
        alive &= ~dup[i]
    return order[torch.tensor(keep, dtype=torch.long)]
