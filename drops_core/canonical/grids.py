"""Canonical pixel grids ↔ Gaussians, and the canonical artifact on disk.

Back-projection (paper Sec. 3.1): pixel (x, y) of view j with depth D becomes an isotropic Gaussian at
μ = c2w_j · (ray_j(x, y) · D) with ray at unit depth (z = 1, camera space), std s = D / f_j · 0.95
(f_j = fx of view j), identity rotation and opacity 0.98 (``canonical_refine`` may refine scale and opacity per
Gaussian: the grids then carry them).

On disk (the ``canonical_refine`` artifact): ``views.parquet`` (one row per virtual left camera, columns
``VIEW_SCHEMA`` of drops_core.formats.views), ``grid_{j:02d}.exr`` with channels X,Y,Z (world metres), R,G,B, mask,
scale (std, metres), depth (camera z, metres) and, when opacity was refined per Gaussian, opacity (absent: every
Gaussian has ``OPACITY``), optional ``features_{j:02d}.exr`` (channels f000..), and ``dedup_{s:02d}.exr`` per
starting view s with one channel per view ``v00``, ``v01``, … (1 = keep).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import torch

from drops_core.cameras import Camera, invert_rigid, pixel_rays
from drops_core.errors import InputError
from drops_core.formats.views import read_view_channels, read_views, write_views
from drops_core.io import write_exr
from drops_core.io.exr import read_exr_channels
from drops_core.motion.grids import CanonicalGrids

SCALE_FACTOR = 0.95   # s = depth / f · 0.95
OPACITY = 0.98
GRID_CHANNELS = ("X", "Y", "Z", "R", "G", "B", "mask", "scale", "depth")


# -- geometry -----------------------------------------------------------------------------------------------------
def world_rays(cams: list[Camera], device="cpu", dtype=torch.float32):
    """(origins [V, 3], rays [V, H, W, 3]): camera centres and world-space pixel rays scaled to unit camera z, so
    that the world point of depth D is ``origin + ray · D``."""
    o, r = [], []
    for c in cams:
        c2w = invert_rigid(c.w2c)
        o.append(c2w[:3, 3])
        r.append(pixel_rays(c.K, c.width, c.height) @ c2w[:3, :3].T)
    return (torch.tensor(np.stack(o), dtype=dtype, device=device),
            torch.tensor(np.stack(r), dtype=dtype, device=device))


def backproject_grids(depth: torch.Tensor, cams: list[Camera]) -> tuple[torch.Tensor, torch.Tensor]:
    """depth [V, H, W] (camera z, metres) → (positions [V, H, W, 3] world, scales [V, H, W] std); differentiable."""
    o, r = world_rays(cams, depth.device, depth.dtype)
    pos = o[:, None, None, :] + r * depth[..., None]
    f = torch.tensor([c.fx for c in cams], dtype=depth.dtype, device=depth.device)
    return pos, depth / f[:, None, None] * SCALE_FACTOR


def grids_from_depth(depth, mask, colors, cams: list[Camera], features=None, dedup_masks=None, scales=None,
                     opacities=None) -> CanonicalGrids:
    """CanonicalGrids from depth [V,H,W], mask [V,H,W], colors [V,H,W,3] (numpy or torch); ``scales`` /
    ``opacities`` [V,H,W] refined per Gaussian (default: s = D / f · 0.95 and no per-Gaussian opacity)."""
    d = torch.as_tensor(np.asarray(depth) if not torch.is_tensor(depth) else depth).float()
    m = torch.as_tensor(np.asarray(mask) if not torch.is_tensor(mask) else mask).bool() & (d > 0)
    pos, s = backproject_grids(d, cams)
    if scales is not None:
        s = torch.as_tensor(scales).float()
    o = None if opacities is None else torch.as_tensor(opacities).float() * m
    return CanonicalGrids.from_tensors(pos * m[..., None], m, colors, s * m, features, dedup_masks, o)


def depth_of(grids: CanonicalGrids, cams: list[Camera]) -> torch.Tensor:
    """[V, H, W] camera z of every grid position (0 outside the mask)."""
    w2c = torch.tensor(np.stack([c.w2c for c in cams]), dtype=grids.positions.dtype)
    z = torch.einsum("vhwk,vk->vhw", grids.positions, w2c[:, 2, :3]) + w2c[:, 2, 3][:, None, None]
    return z * grids.mask


def nominal_splats(grids: CanonicalGrids, cams: list[Camera]) -> CanonicalGrids:
    """``grids`` with the paper's fixed splats (s = D / f · 0.95, no per-Gaussian opacity: every Gaussian
    ``OPACITY``) in place of refined ones; positions, colours, features and de-duplication sets unchanged."""
    f = torch.tensor([c.fx for c in cams], dtype=grids.positions.dtype)
    scales = depth_of(grids, cams) / f[:, None, None] * SCALE_FACTOR
    return dataclasses.replace(grids, scales=scales * grids.mask, opacities=None)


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


# -- canonical artifact -------------------------------------------------------------------------------------------
def save_canonical(folder, grids: CanonicalGrids, cams: list[Camera], baseline: float = 0.0) -> Path:
    """Write views.parquet, grid_XX.exr, features_XX.exr (if any) and dedup_XX.exr (if any) into ``folder``."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    write_views(folder / "views.parquet", cams, baseline)
    depth = depth_of(grids, cams)
    for j in range(grids.num_views):
        m = grids.mask[j].float()
        arr = torch.cat([grids.positions[j], grids.colors[j], m[..., None], grids.scales[j][..., None],
                         depth[j][..., None]], -1)
        names = GRID_CHANNELS
        if grids.opacities is not None:
            arr, names = torch.cat([arr, grids.opacities[j][..., None]], -1), GRID_CHANNELS + ("opacity",)
        write_exr(folder / f"grid_{j:02d}.exr", arr.detach().numpy(), names)
        if grids.features is not None:
            F = grids.features.shape[-1]
            write_exr(folder / f"features_{j:02d}.exr", grids.features[j].detach().numpy(),
                      tuple(f"f{k:03d}" for k in range(F)))
    if grids.dedup_masks is not None:
        names = tuple(f"v{j:02d}" for j in range(grids.num_views))
        for s in range(grids.num_dedup_sets):
            write_exr(folder / f"dedup_{s:02d}.exr", grids.dedup_masks[s].permute(1, 2, 0).float().numpy(), names)
    return folder


def load_canonical(folder) -> tuple[CanonicalGrids, list[Camera]]:
    """Read a canonical artifact folder → (CanonicalGrids, virtual left cameras)."""
    folder = Path(folder)
    if not (folder / "views.parquet").is_file():
        raise InputError(f"{folder} is not a canonical artifact (no views.parquet); run `drops run <scene> "
                         f"--until canonical_refine`")
    cams, _ = read_views(folder / "views.parquet")
    chans, feats = read_view_channels(folder, "grid", len(cams))
    pos = [np.stack([ch["X"], ch["Y"], ch["Z"]], -1) for ch in chans]
    col = [np.stack([ch["R"], ch["G"], ch["B"]], -1) for ch in chans]
    mask = [ch["mask"] > 0.5 for ch in chans]
    scale = [ch["scale"] for ch in chans]
    opacity = np.stack([ch["opacity"] for ch in chans]) if all("opacity" in ch for ch in chans) else None
    dedup = []
    s = 0
    while (folder / f"dedup_{s:02d}.exr").is_file():
        a, names = read_exr_channels(folder / f"dedup_{s:02d}.exr")
        dedup.append(np.moveaxis(a, -1, 0)[[names.index(f"v{j:02d}") for j in range(len(cams))]] > 0.5)
        s += 1
    grids = CanonicalGrids.from_tensors(np.stack(pos), np.stack(mask), np.stack(col), np.stack(scale), feats,
                                        np.stack(dedup) if dedup else None, opacity)
    return grids, cams
