"""Total variation of masked pixel grids (only pairs of neighbouring pixels that are both valid count)."""

from __future__ import annotations

import torch


def masked_tv(grid: torch.Tensor, mask: torch.Tensor) -> torch.Tensor:
    """Σ_views ( mean_valid-horizontal-pairs |Δx| + mean_valid-vertical-pairs |Δy| ), |Δ| averaged over channels.

    grid [V, H, W] or [V, H, W, C]; mask [V, H, W] bool. A ramp g = a·x has TV a per view; a constant grid 0."""
    g = grid if grid.dim() == 4 else grid[..., None]
    m = mask.to(g.dtype)
    dx = (g[:, :, 1:] - g[:, :, :-1]).abs().mean(-1)  # [V, H, W-1]
    dy = (g[:, 1:] - g[:, :-1]).abs().mean(-1)  # [V, H-1, W]
    mx = m[:, :, 1:] * m[:, :, :-1]
    my = m[:, 1:] * m[:, :-1]
    tx = (dx * mx).sum((1, 2)) / mx.sum((1, 2)).clamp(min=1)
    ty = (dy * my).sum((1, 2)) / my.sum((1, 2)).clamp(min=1)
    return (tx + ty).sum()
