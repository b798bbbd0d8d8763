"""The canonical Gaussians as per-view pixel grids: :class:`CanonicalGrids`, the type the motion models operate on
(written and read by drops_core.formats.grids, built by drops_core.canonical.grids), the camera depth of its
positions and the paper's nominal splats.

Flat order: the N valid Gaussians are the pixels with ``mask`` on, view-major then row-major (exactly
``positions[mask]``). Every per-Gaussian tensor in drops_core.motion ([N, ...]) uses this order.
"""

from __future__ import annotations

from dataclasses import dataclass, fields, replace

import numpy as np
import torch
from torch import Tensor

from drops_core.cameras import Camera
from drops_core.splats import SCALE_FACTOR


@dataclass
class CanonicalGrids:
    """The canonical Gaussians as per-view pixel grids (no I/O here; see the module docstring for the order)."""

    positions: Tensor  # [V, H, W, 3] float32, world metres
    mask: Tensor  # [V, H, W] bool, canonical foreground
    colors: Tensor | None = None  # [V, H, W, 3] in [0, 1]
    scales: Tensor | None = None  # [V, H, W] isotropic std-dev, metres
    features: Tensor | None = None  # [V, H, W, F] (DINO) or None
    dedup_masks: Tensor | None = None  # [S, V, H, W] bool, True = keep (not a duplicate)
    opacities: Tensor | None = None  # [V, H, W] in (0, 1) when refined per Gaussian; None = one fixed opacity

    def __post_init__(self):
        V, H, W, three = self.positions.shape
        if three != 3:
            raise ValueError(f"positions must be [V,H,W,3], got {tuple(self.positions.shape)}")
        if tuple(self.mask.shape) != (V, H, W):
            raise ValueError(f"mask must be [{V},{H},{W}], got {tuple(self.mask.shape)}")
        self.mask = self.mask.bool()
        for name, shape in (("colors", (V, H, W, 3)), ("scales", (V, H, W)), ("opacities", (V, H, W))):
            t = getattr(self, name)
            if t is not None and tuple(t.shape) != shape:
                raise ValueError(f"{name} must be {shape}, got {tuple(t.shape)}")
        if self.features is not None and tuple(self.features.shape[:3]) != (V, H, W):
            raise ValueError(f"features must be [V,H,W,F], got {tuple(self.features.shape)}")
        if self.dedup_masks is not None:
            if tuple(self.dedup_masks.shape[1:]) != (V, H, W):
                raise ValueError(f"dedup_masks must be [S,V,H,W], got {tuple(self.dedup_masks.shape)}")
            self.dedup_masks = self.dedup_masks.bool()

    @classmethod
    def from_tensors(
        cls, positions, mask, colors=None, scales=None, features=None, dedup_masks=None, opacities=None
    ) -> CanonicalGrids:
        """Build from array-likes (numpy or torch); positions/colors/scales/features/opacities -> float32, mask and
        dedup_masks -> bool."""

        def f32(x):
            return None if x is None else torch.as_tensor(x).float()

        def as_bool(x):
            return None if x is None else torch.as_tensor(x).bool()

        return cls(
            f32(positions), as_bool(mask), f32(colors), f32(scales), f32(features), as_bool(dedup_masks), f32(opacities)
        )

    # -- shapes -------------------------------------------------------------------------
    @property
    def num_views(self) -> int:
        return self.positions.shape[0]

    @property
    def height(self) -> int:
        return self.positions.shape[1]

    @property
    def width(self) -> int:
        return self.positions.shape[2]

    @property
    def num_gaussians(self) -> int:
        return int(self.mask.sum())

    @property
    def num_dedup_sets(self) -> int:
        return 0 if self.dedup_masks is None else self.dedup_masks.shape[0]

    def to(self, device) -> CanonicalGrids:
        kw = {
            f.name: (None if getattr(self, f.name) is None else getattr(self, f.name).to(device)) for f in fields(self)
        }
        return CanonicalGrids(**kw)

    # -- flat indexing -------------------------------------------------------------------
    def flat_index(self) -> Tensor:
        """[V, H, W] int64: the flat index of each valid pixel, -1 elsewhere."""
        idx = torch.full(self.mask.shape, -1, dtype=torch.long, device=self.mask.device)
        idx[self.mask] = torch.arange(self.num_gaussians, device=self.mask.device)
        return idx

    def pixel_of(self) -> Tensor:
        """[N, 3] int64 (view, row, col) of every flat Gaussian."""
        return self.mask.nonzero()

    def flatten(self, grid: Tensor) -> Tensor:
        """[V, H, W, ...] -> [N, ...] (valid pixels in flat order)."""
        return grid[self.mask]

    def unflatten(self, values: Tensor, fill: float = 0.0) -> Tensor:
        """[N, ...] -> [V, H, W, ...] with ``fill`` at invalid pixels."""
        out = values.new_full(tuple(self.mask.shape) + tuple(values.shape[1:]), fill)
        out[self.mask] = values
        return out

    def flat_positions(self) -> Tensor:
        return self.flatten(self.positions)  # [N, 3]

    def flat_scales(self) -> Tensor | None:
        return None if self.scales is None else self.flatten(self.scales)  # [N]

    def flat_opacities(self) -> Tensor | None:
        return None if self.opacities is None else self.flatten(self.opacities)  # [N]

    def flat_colors(self) -> Tensor | None:
        return None if self.colors is None else self.flatten(self.colors)  # [N, 3]

    def flat_features(self) -> Tensor | None:
        return None if self.features is None else self.flatten(self.features)  # [N, F]

    # -- de-duplication ------------------------------------------------------------------
    def dedup_active(self, s: int | None) -> Tensor:
        """[N] bool: Gaussians kept by de-duplication set ``s`` (all True if s is None or no sets)."""
        if s is None or self.dedup_masks is None:
            return torch.ones(self.num_gaussians, dtype=torch.bool, device=self.mask.device)
        return self.dedup_masks[s][self.mask]

    def sample_dedup(self, generator: torch.Generator | None = None) -> tuple[int | None, Tensor]:
        """Uniformly sample one de-duplication set (Appendix: one set per iteration)."""
        if self.dedup_masks is None:
            return None, self.dedup_active(None)
        s = int(torch.randint(self.num_dedup_sets, (1,), generator=generator))
        return s, self.dedup_active(s)

    # -- normalisation -------------------------------------------------------------------
    def bbox(self) -> tuple[Tensor, float]:
        """(centre [3], diagonal length) of the axis-aligned box of the valid positions (metres)."""
        p = self.flat_positions()
        if p.shape[0] == 0:
            return torch.zeros(3, device=p.device), 1.0
        lo, hi = p.min(0).values, p.max(0).values
        diag = float((hi - lo).norm())
        return 0.5 * (lo + hi), (diag if diag > 0 else 1.0)


def depth_of(grids: CanonicalGrids, cams: list[Camera]) -> torch.Tensor:
    """[V, H, W] camera z of every grid position in its own view (0 outside the mask)."""
    w2c = torch.tensor(np.stack([c.w2c for c in cams]), dtype=grids.positions.dtype)
    z = torch.einsum("vhwk,vk->vhw", grids.positions, w2c[:, 2, :3]) + w2c[:, 2, 3][:, None, None]
    return z * grids.mask


def nominal_splats(grids: CanonicalGrids, cams: list[Camera]) -> CanonicalGrids:
    """``grids`` with the paper's fixed splats (s = D / f · 0.95, no per-Gaussian opacity: every Gaussian
    ``OPACITY``) in place of refined ones; positions, colours, features and de-duplication sets unchanged."""
    f = torch.tensor([c.fx for c in cams], dtype=grids.positions.dtype)
    scales = depth_of(grids, cams) / f[:, None, None] * SCALE_FACTOR
    return replace(grids, scales=scales * grids.mask, opacities=None)
