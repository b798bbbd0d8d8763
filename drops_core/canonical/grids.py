"""Canonical pixel grids ↔ Gaussians, and the virtual views' table and EXRs on disk.

Back-projection (paper Sec. 3.1): pixel (x, y) of view j with depth D becomes an isotropic Gaussian at
μ = c2w_j · (ray_j(x, y) · D) with ray at unit depth (z = 1, camera space), std s = D / f_j · 0.95
(f_j = fx of view j), identity rotation and opacity 0.98 (``canonical_refine`` may refine scale and opacity per
Gaussian: the grids then carry them).

``views.parquet`` (one row per virtual left camera, columns ``VIEW_SCHEMA`` of drops_core.formats.views) is written
by ``virtual_stereo`` and again into the canonical artifact (drops_core.formats.grids: that artifact's writer and
reader).
"""

from __future__ import annotations

import numpy as np
import torch

from drops_core.cameras import Camera, invert_rigid, pixel_rays
from drops_core.canonical_grids import CanonicalGrids
from drops_core.splats import OPACITY, SCALE_FACTOR


# -- geometry -----------------------------------------------------------------------------------------------------
def world_rays(cams: list[Camera], device="cpu", dtype=torch.float32):
    """(origins [V, 3], rays [V, H, W, 3]): camera centres and world-space pixel rays scaled to unit camera z, so
    that the world point of depth D is ``origin + ray · D``."""
    o, r = [], []
    for c in cams:
        c2w = invert_rigid(c.w2c)
        o.append(c2w[:3, 3])
        r.append(pixel_rays(c.K, c.width, c.height) @ c2w[:3, :3].T)
    return (
        torch.tensor(np.stack(o), dtype=dtype, device=device),
        torch.tensor(np.stack(r), dtype=dtype, device=device),
    )


def backproject_grids(depth: torch.Tensor, cams: list[Camera]) -> tuple[torch.Tensor, torch.Tensor]:
    """depth [V, H, W] (camera z, metres) → (positions [V, H, W, 3] world, scales [V, H, W] std); differentiable."""
    o, r = world_rays(cams, depth.device, depth.dtype)
    pos = o[:, None, None, :] + r * depth[..., None]
    f = torch.tensor([c.fx for c in cams], dtype=depth.dtype, device=depth.device)
    return pos, depth / f[:, None, None] * SCALE_FACTOR


def grids_from_depth(
    depth, mask, colors, cams: list[Camera], features=None, dedup_masks=None, scales=None, opacities=None
) -> CanonicalGrids:
    """CanonicalGrids from depth [V,H,W], mask [V,H,W], colors [V,H,W,3] or None (numpy or torch); ``scales`` /
    ``opacities`` [V,H,W] refined per Gaussian (default: s = D / f · 0.95 and no per-Gaussian opacity)."""
    d = torch.as_tensor(np.asarray(depth) if not torch.is_tensor(depth) else depth).float()
    m = torch.as_tensor(np.asarray(mask) if not torch.is_tensor(mask) else mask).bool() & (d > 0)
    pos, s = backproject_grids(d, cams)
    if scales is not None:
        s = torch.as_tensor(scales).float()
    o = None if opacities is None else torch.as_tensor(opacities).float() * m
    return CanonicalGrids.from_tensors(pos * m[..., None], m, colors, s * m, features, dedup_masks, o)


def to_gaussian_set(grids: CanonicalGrids, keep: torch.Tensor | None = None):
    """The valid (optionally de-duplicated: ``keep`` [V, H, W] bool) grid pixels as a GaussianSet."""
    from drops_core.gaussians import GaussianSet

    m = grids.mask if keep is None else grids.mask & keep.bool()
    n = int(m.sum())
    q = torch.zeros(n, 4)
    q[:, 0] = 1.0
    s = grids.scales[m][:, None].expand(-1, 3).contiguous()
    o = torch.full((n,), OPACITY) if grids.opacities is None else grids.opacities[m].contiguous()
    return GaussianSet(grids.positions[m].contiguous(), q, s, o, grids.colors[m].contiguous(), torch.ones(n))
