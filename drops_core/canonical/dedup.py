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

Depth test (``depth_test``): ``band`` (the stage's default) evaluates (a) and (b) together per depth band: the
pixel is empty when the placed Gaussians *within* |z − D_j| ≤ τ·D_j alone make its transmittance < 0.1,

    T_band = 1 − w_band / (1 − w_front),

with w_band, w_front the compositing weights of the placed Gaussians in the band and in front of it (front-to-back
compositing: the band's own coverage is its weight divided by the transmittance left by what is in front). The
weights come from one render with log-depth slabs (ratio 1 + τ/2) as features. ``expected`` is the literal form:
T of all placed Gaussians < 0.1 and |expected depth − D_j| ≤ τ·D_j. The two agree away from occlusion contours;
at a contour the splat tails of a nearer placed part (≈ 1 px past its silhouette) blend into the expected depth of
the surface behind, (b) fails there, and a ring of duplicates of that surface is kept (demo, cpu profile: 7.6 %
and 8.6 % of the kept Gaussians for the ±z starting views, almost all in such rings).
"""

from __future__ import annotations

import numpy as np
import torch

from drops_core.cameras import Camera
from drops_core.canonical.render import isotropic, render
from drops_core.splats import OPACITY


def view_order(start: int, num_views: int) -> list[int]:
    return [(start + k) % num_views for k in range(num_views)]


def empty_pixels(
    T: torch.Tensor,
    rendered_depth: torch.Tensor,
    depth: torch.Tensor,
    valid: torch.Tensor,
    transmittance: float,
    depth_tau: float,
) -> torch.Tensor:
    """[H, W] bool: valid pixels already represented (T < transmittance and |rendered − depth| ≤ τ·depth)."""
    covered = T < transmittance
    same = (rendered_depth - depth).abs() <= depth_tau * depth
    return valid & covered & same


def view_tau(cam: Camera, depth_tau: float, depth_tau_px: float | None) -> float:
    """The relative depth threshold of view ``cam``: ``depth_tau``, or (when not None) ``depth_tau_px`` / f (pixel
    footprints)."""
    return float(depth_tau) if depth_tau_px is None else float(depth_tau_px) / float(cam.fx)


DEPTH_TESTS = ("band", "expected")
MAX_SLABS = 512
EARLY_STOP_T = 0.01


@torch.no_grad()
def band_transmittance(means, scales, cam: Camera, depth, depth_tau: float) -> torch.Tensor:
    """[H, W] transmittance of the Gaussians (means [N,3], isotropic std ``scales`` [N], opacity 0.98) that lie
    within |z − depth| ≤ ``depth_tau``·depth of each pixel (``depth`` [H, W] camera z), ignoring those in front
    of or behind that band: 1 − w_band / (1 − w_front) from one render with log-depth slabs as features (the band
    is widened to whole slabs: at most ±1.5 τ). Pixels without depth, or with nothing but occluders (1 − w_front
    < 1e-3), get 1. The rasteriser stops a pixel once T·(1 − α) ≤ 1e-4 (gsplat), so with opacity 0.98 up to
    0.005 of transmittance can be left unassigned behind a dense occluder: a final transmittance below
    ``EARLY_STOP_T`` counts as that remainder (not a hole) and is left out of the band's share."""
    depth = torch.as_tensor(depth, dtype=means.dtype)
    if means.shape[0] == 0:
        return torch.ones_like(depth)
    w2c = torch.tensor(cam.w2c, dtype=means.dtype)
    z = means @ w2c[2, :3] + w2c[2, 3]
    front = z > 1e-6
    zv = z[front]
    if zv.numel() == 0:
        return torch.ones_like(depth)
    z0 = float(zv.min())
    ratio = 1.0 + 0.5 * float(depth_tau)
    span = float(np.log(max(float(zv.max()), z0 * (1 + 1e-6)) / z0))
    ratio = max(ratio, float(np.exp(span / (MAX_SLABS - 1))))  # bounded feature count
    log_ratio = float(np.log(ratio))
    num_slabs = int(span / log_ratio) + 1
    slab = torch.zeros_like(z, dtype=torch.long)
    slab[front] = (torch.log(zv / z0) / log_ratio).floor().long().clamp(0, num_slabs - 1)
    feats = torch.nn.functional.one_hot(slab, num_slabs).to(means.dtype) * front[:, None].to(means.dtype)
    q, sc = isotropic(scales)
    slab_weights, _, alpha = render(means, q, sc, torch.full_like(scales, OPACITY), feats, [cam])
    slab_weights = slab_weights[0]  # [H, W, num_slabs]
    t_final = 1 - alpha[0, ..., 0]
    rest = torch.where(t_final < EARLY_STOP_T, t_final, torch.zeros_like(t_final))
    d = depth.clamp(min=1e-12)
    lo = (torch.log(d * (1 - depth_tau) / z0) / log_ratio).floor()
    hi = (torch.log(d * (1 + depth_tau) / z0) / log_ratio).floor()
    cum = torch.cat([torch.zeros_like(slab_weights[..., :1]), slab_weights.cumsum(-1)], -1)  # cum[..., i] = Σ_{k<i} w_k
    idx = lambda t: t.clamp(0, num_slabs).long()[..., None]  # noqa: E731
    w_front = torch.gather(cum, -1, idx(lo)).squeeze(-1)
    w_upto = torch.gather(cum, -1, idx(hi + 1)).squeeze(-1)
    t_front = 1 - w_front - rest
    cover = (w_upto - w_front) / t_front.clamp(min=1e-3)
    band_t = torch.where((t_front > 1e-3) & (depth > 0), 1 - cover, torch.ones_like(cover))
    return band_t.clamp(0, 1)


@torch.no_grad()
def dedup_set(
    start: int,
    positions,
    scales,
    mask,
    depth,
    cams: list[Camera],
    transmittance: float,
    depth_tau: float,
    depth_tau_px: float | None,
    depth_test: str,
) -> torch.Tensor:
    """Keep masks [V, H, W] bool for starting view ``start``. positions [V,H,W,3], scales [V,H,W] (std),
    mask [V,H,W] bool, depth [V,H,W] (camera z of each grid pixel in its own view). ``depth_tau_px``: see
    :func:`view_tau`; ``depth_test``: ``band`` or ``expected`` (module docstring)."""
    if depth_test not in DEPTH_TESTS:
        raise ValueError(f"dedup depth_test must be one of {DEPTH_TESTS}, got {depth_test!r}")
    keep = torch.zeros_like(mask)
    keep[start] = mask[start]
    placed_means = [positions[start][mask[start]]]
    placed_scales = [scales[start][mask[start]]]
    for j in view_order(start, mask.shape[0])[1:]:
        means, stds = torch.cat(placed_means), torch.cat(placed_scales)
        tau = view_tau(cams[j], depth_tau, depth_tau_px)
        if depth_test == "band":
            empty = mask[j] & (band_transmittance(means, stds, cams[j], depth[j], tau) < transmittance)
        else:
            q, sc = isotropic(stds)
            ones = torch.ones(means.shape[0], 1, dtype=means.dtype)
            _, rd, alpha = render(means, q, sc, torch.full_like(stds, OPACITY), ones, [cams[j]])
            empty = empty_pixels(1 - alpha[0, ..., 0], rd[0, ..., 0], depth[j], mask[j], transmittance, tau)
        keep[j] = mask[j] & ~empty
        placed_means.append(positions[j][keep[j]])
        placed_scales.append(scales[j][keep[j]])
    return keep


def dedup_masks(
    positions,
    scales,
    mask,
    depth,
    cams: list[Camera],
    transmittance: float,
    depth_tau: float,
    *,
    depth_tau_px: float | None,
    depth_test: str,
    starts=None,
) -> torch.Tensor:
    """[S, V, H, W] bool: one keep-mask set (:func:`dedup_set`) per starting view in ``starts`` (default: every
    view)."""
    starts = range(mask.shape[0]) if starts is None else starts
    return torch.stack(
        [
            dedup_set(s, positions, scales, mask, depth, cams, transmittance, depth_tau, depth_tau_px, depth_test)
            for s in starts
        ]
    )
