"""Canonical pixel grids ↔ Gaussians, and the virtual views' table and EXRs on disk.

Back-projection (paper Sec. 3.1): pixel (x, y) of view j with depth D becomes an isotropic Gaussian at
μ = c2w_j · (ray_j(x, y) · D) with ray at unit depth (z = 1, camera space), std s = D / f_j · 0.95
(f_j = fx of view j), identity rotation and opacity 0.98 (``canonical_refine`` may refine scale and opacity per
Gaussian: the grids then carry them).

``views.parquet`` (one row per virtual left camera, columns ``VIEW_SCHEMA``) is written by ``virtual_stereo`` and
again into the canonical artifact (drops_core.formats.grids, which holds that artifact's writer and reader).
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pyarrow as pa
import torch

from drops_core.cameras import Camera, invert_rigid, pixel_rays
from drops_core.formats.grids import CanonicalGrids, depth_of
from drops_core.io import read_table, write_table
from drops_core.io.exr import read_exr_channels

SCALE_FACTOR = 0.95   # s = depth / f · 0.95
OPACITY = 0.98

VIEW_SCHEMA = pa.schema([("view", pa.int32()), ("width", pa.int32()), ("height", pa.int32()),
                         ("fx", pa.float64()), ("fy", pa.float64()), ("cx", pa.float64()), ("cy", pa.float64()),
                         ("w2c", pa.list_(pa.float64())), ("baseline", pa.float64())])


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
    """CanonicalGrids from depth [V,H,W], mask [V,H,W], colors [V,H,W,3] or None (numpy or torch); ``scales`` /
    ``opacities`` [V,H,W] refined per Gaussian (default: s = D / f · 0.95 and no per-Gaussian opacity)."""
    d = torch.as_tensor(np.asarray(depth) if not torch.is_tensor(depth) else depth).float()
    m = torch.as_tensor(np.asarray(mask) if not torch.is_tensor(mask) else mask).bool() & (d > 0)
    pos, s = backproject_grids(d, cams)
    if scales is not None:
        s = torch.as_tensor(scales).float()
    o = None if opacities is None else torch.as_tensor(opacities).float() * m
    return CanonicalGrids.from_tensors(pos * m[..., None], m, colors, s * m, features, dedup_masks, o)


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


# -- views table --------------------------------------------------------------------------------------------------
def write_views(path, cams: list[Camera], baseline: float) -> Path:
    cols = {"view": list(range(len(cams))), "width": [c.width for c in cams], "height": [c.height for c in cams],
            "fx": [c.fx for c in cams], "fy": [c.fy for c in cams], "cx": [c.cx for c in cams],
            "cy": [c.cy for c in cams], "w2c": [[float(v) for v in c.w2c.reshape(16)] for c in cams],
            "baseline": [float(baseline)] * len(cams)}
    return write_table(path, cols, VIEW_SCHEMA)


def read_views(path) -> tuple[list[Camera], float]:
    """views.parquet → (cameras sorted by view, baseline)."""
    rows = sorted(read_table(path).to_pylist(), key=lambda r: r["view"])
    cams = [Camera(r["fx"], r["fy"], r["cx"], r["cy"], np.asarray(r["w2c"], np.float64).reshape(4, 4),
                   int(r["width"]), int(r["height"])) for r in rows]
    return cams, float(rows[0]["baseline"]) if rows else 0.0


# -- canonical artifact -------------------------------------------------------------------------------------------
def read_view_channels(folder, prefix: str, num_views: int) -> tuple[list[dict[str, np.ndarray]], np.ndarray | None]:
    """Per view j the channels of ``{prefix}_{j:02d}.exr`` by name ([H, W] each), and the ``features_{j:02d}.exr``
    stack [V, H, W, F] (None unless every view has one)."""
    folder = Path(folder)
    chans, feats = [], []
    for j in range(num_views):
        a, names = read_exr_channels(folder / f"{prefix}_{j:02d}.exr")
        chans.append({n: a[..., i] for i, n in enumerate(names)})
        fp = folder / f"features_{j:02d}.exr"
        if fp.is_file():
            feats.append(read_exr_channels(fp)[0])
    return chans, (np.stack(feats) if feats and len(feats) == num_views else None)


def load_virtual_views(folder):
    """The ``virtual_stereo`` artifact → (left cameras, baseline m, colours [V, H, W, 3], masks [V, H, W] bool,
    depths [V, H, W] camera z metres (0 = none), features [V, H, W, F] or None)."""
    cams, baseline = read_views(Path(folder) / "views.parquet")
    chans, feats = read_view_channels(folder, "view", len(cams))
    return (cams, baseline, np.stack([np.stack([ch["R"], ch["G"], ch["B"]], -1) for ch in chans]),
            np.stack([ch["A"] > 0.5 for ch in chans]), np.stack([ch["Z"] for ch in chans]), feats)
