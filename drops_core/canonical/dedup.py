"""De-duplication masks (paper Appendix "Deduplication Masks").

For a starting view s: back-project every valid pixel of view s. Then, for each next view j in the order
s+1, s+2, …, V−1, 0, …, s−1: render the depth and transmittance of the Gaussians placed so far into view j, mark
pixel (x, y) of j empty when the already placed surface covers it,

    (a) rendered transmittance T < ``transmittance`` (0.1)  — something opaque is already there, and
    (b) |rendered depth − D_j| ≤ ``depth_tau`` · D_j          — and it is the same surface,

and back-project the kept pixels of j before moving on. One mask set per starting view.

On the wording: the Appendix lists (a) and (b) as two reasons to mark a pixel empty. Read literally ("a or b"),
every uncovered pixel (rendered depth 0) would be empty, and a surface hidden behind the placed Gaussians (covered
from j, at another depth) would be dropped; the rule is meant as "already represented" = covered (a) at a matching
depth, i.e. a pixel is *kept* when it is not covered or when the covering surface is at another depth (b fails).
The depth threshold is relative (τ·D_j, τ = 0.01): the paper's absolute 0.01 equals this at ≈ 1 m, and the
relative form works for scenes of any scale. ``depth_tau_px`` (when given) replaces it by a resolution-aware
threshold in pixel footprints, τ_px · D_j / f_j: the depth quantisation of two grids of the same surface scales with
the footprint, so coarse grids (few pixels across the object) need a wider relative band than 512-px ones.
"""

from __future__ import annotations

import numpy as np
import torch

from drops_core.cameras import Camera
from drops_core.canonical.grids import OPACITY
from drops_core.canonical.render import isotropic, render


def view_order(start: int, num_views: int) -> list[int]:
    return [(start + k) % num_views for k in range(num_views)]


def empty_pixels(T: torch.Tensor, rendered_depth: torch.Tensor, depth: torch.Tensor, valid: torch.Tensor,
                 transmittance: float = 0.1, depth_tau: float = 0.01) -> torch.Tensor:
    """[H, W] bool: valid pixels already represented (T < transmittance and |rendered − depth| ≤ τ·depth)."""
    covered = T < transmittance
    same = (rendered_depth - depth).abs() <= depth_tau * depth
    return valid & covered & same


def view_tau(cam: Camera, depth_tau: float = 0.01, depth_tau_px: float | None = None) -> float:
    """The relative depth threshold of view ``cam``: ``depth_tau``, or ``depth_tau_px`` / f (pixel footprints)."""
    return float(depth_tau) if depth_tau_px is None else float(depth_tau_px) / float(cam.fx)


@torch.no_grad()
def dedup_set(start: int, positions, scales, mask, depth, cams: list[Camera], transmittance: float = 0.1,
              depth_tau: float = 0.01, depth_tau_px: float | None = None) -> torch.Tensor:
    """Keep masks [V, H, W] bool for starting view ``start``. positions [V,H,W,3], scales [V,H,W] (std),
    mask [V,H,W] bool, depth [V,H,W] (camera z of each grid pixel in its own view). ``depth_tau_px``: see
    :func:`view_tau`."""
    V = mask.shape[0]
    keep = torch.zeros_like(mask)
    keep[start] = mask[start]
    placed_mu = [positions[start][mask[start]]]
    placed_s = [scales[start][mask[start]]]
    for j in view_order(start, V)[1:]:
        mu, s = torch.cat(placed_mu), torch.cat(placed_s)
        q, sc = isotropic(s)
        ones = torch.ones(mu.shape[0], 1, dtype=mu.dtype)
        _, rd, alpha = render(mu, q, sc, torch.full_like(s, OPACITY), ones, [cams[j]])
        empty = empty_pixels(1 - alpha[0, ..., 0], rd[0, ..., 0], depth[j], mask[j], transmittance,
                             view_tau(cams[j], depth_tau, depth_tau_px))
        keep[j] = mask[j] & ~empty
        placed_mu.append(positions[j][keep[j]])
        placed_s.append(scales[j][keep[j]])
    return keep


def dedup_masks(positions, scales, mask, depth, cams: list[Camera], transmittance: float = 0.1,
                depth_tau: float = 0.01, starts=None, depth_tau_px: float | None = None) -> torch.Tensor:
    """[S, V, H, W] bool: one keep-mask set per starting view (all V by default)."""
    starts = range(mask.shape[0]) if starts is None else starts
    return torch.stack([dedup_set(s, positions, scales, mask, depth, cams, transmittance, depth_tau, depth_tau_px)
                        for s in starts])
