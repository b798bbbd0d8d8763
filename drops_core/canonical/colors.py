"""Least-squares colour solve for the canonical grids (geometry fixed).

With depth, scale and opacity fixed the rendered image is affine in the per-Gaussian colours c:
Î_r = A_r c + b_r, b_r = T_r · background (the render with all colours 0). The L2-optimal colours on the training
views solve the normal equations

    Σ_r A_rᵀ W_r A_r c = Σ_r A_rᵀ W_r (I_r − b_r),

which :func:`solve_colors` does with conjugate gradients, starting from the current colours: A_r c is a render,
A_rᵀ y is the rasteriser's backward (the autograd gradient of ⟨render(c), y⟩ w.r.t. c), so one CG iteration costs
one forward and one backward pass over the training views. W_r are per-pixel weights (e.g. the pre-scan mask: only
object pixels carry the object's colour; pixels outside it say where the silhouette is, which colours cannot
change). CG started from c0 never moves a Gaussian that no training view sees (its rows of AᵀWA are 0), and a
few iterations act as the regulariser of this badly conditioned deconvolution; the result is clamped to [0, 1].

De-duplication sets: with ``keep_sets`` [S, V, H, W] each training view is rendered with one set (view r with set
r mod S), so the colours fit every set the refinement and the motion fit draw, at the cost of one pass.
"""

from __future__ import annotations

import numpy as np
import torch

from drops_core.cameras import Camera
from drops_core.canonical.render import camera_tensors
from drops_core.render import rasterize


def _groups(num_views: int, num_sets: int, chunk: int) -> list[tuple[int, list[int]]]:
    """[(set, [view indices])] with view r in set r mod S, at most ``chunk`` views per group."""
    out = []
    for s in range(num_sets):
        views = list(range(s, num_views, num_sets))
        out += [(s, views[i:i + chunk]) for i in range(0, len(views), chunk)]
    return out


@torch.no_grad()
def solve_colors(model, cams: list[Camera], images, background, keep_sets: torch.Tensor | None = None,
                 weights=None, iterations: int = 10, chunk: int = 8, log=None) -> dict:
    """Set ``model.color`` (a :class:`~drops_core.canonical.refine.GridModel`) to the least-squares colours on
    ``cams`` / ``images`` [R, H, W, 3] (on ``background`` [3]) with the model's geometry; ``weights`` [R, H, W]
    (default 1); ``keep_sets`` [S, V, H, W] bool de-duplication sets (default: all Gaussians). Returns
    {"iterations", "residual_first_last" (weighted RMS of the image residual), "clamped_fraction"}."""
    R = len(cams)
    w, h = cams[0].width, cams[0].height
    dev, dt = model.color.device, model.color.dtype
    Y = torch.as_tensor(np.asarray(images), dtype=dt, device=dev)
    W = (torch.ones(Y.shape[:3], dtype=dt, device=dev) if weights is None
         else torch.as_tensor(np.asarray(weights), dtype=dt, device=dev))[..., None]
    bg = torch.as_tensor(np.asarray(background), dtype=dt, device=dev)
    zero_bg = torch.zeros_like(bg)
    sets = [None] if keep_sets is None else [keep_sets[s].to(dev) for s in range(keep_sets.shape[0])]
    groups = _groups(R, len(sets), chunk)
    per_set = []                                            # per set: (means, quats, scales, opacities, selection)
    for keep in sets:
        means, q, sc, op, _ = model.gaussians(keep)
        per_set.append((means, q, sc, op, model.mask if keep is None else model.mask & keep))
    geo = []                                                # per group: (*per_set[s], K, w2c, views)
    for s, views in groups:
        K, w2c = camera_tensors([cams[r] for r in views], dev, dt)
        geo.append((*per_set[s], K, w2c, views))

    def render(col_grid, g, background):
        means, q, sc, op, m, K, w2c, _ = g
        return rasterize(means, q, sc, op, col_grid[m], K, w2c, w, h, background=background).features

    def normal(p):                                          # Σ_r A_rᵀ W_r A_r p  (one forward + backward)
        out = torch.zeros_like(p)
        for g in geo:
            with torch.enable_grad():
                x = p.detach().requires_grad_(True)
                img = render(x, g, zero_bg)
                (gr,) = torch.autograd.grad(img, x, W[g[7]] * img.detach())
            out += gr
        return out

    def residual_rms(c):
        se, n = 0.0, 0.0
        for g in geo:
            r = (render(c, g, bg) - Y[g[7]]) * W[g[7]]
            se += float((r * r).sum())
            n += float(W[g[7]].sum()) * 3
        return (se / max(n, 1.0)) ** 0.5

    c0 = model.color.detach().clone() * model.mask[..., None]
    rhs = torch.zeros_like(c0)
    for g in geo:                                           # Σ_r A_rᵀ W_r (I_r − b_r)
        b = render(torch.zeros_like(c0), g, bg)
        with torch.enable_grad():
            x = torch.zeros_like(c0).requires_grad_(True)
            img = render(x, g, zero_bg)
            (gr,) = torch.autograd.grad(img, x, W[g[7]] * (Y[g[7]] - b))
        rhs += gr
    first = residual_rms(c0)
    x = c0
    r = rhs - normal(x)
    p = r.clone()
    rs = float((r * r).sum())
    done = 0
    for it in range(int(iterations)):
        if rs <= 1e-20:
            break
        Ap = normal(p)
        pAp = float((p * Ap).sum())
        if pAp <= 0:
            break
        a = rs / pAp
        x = x + a * p
        r = r - a * Ap
        rs_new = float((r * r).sum())
        p = r + (rs_new / rs) * p
        rs = rs_new
        done = it + 1
    seen = model.mask[..., None].expand_as(x)
    clamped = float(((x < 0) | (x > 1))[seen].float().mean()) if bool(seen.any()) else 0.0
    model.color.copy_(torch.where(seen, x.clamp(0, 1), model.color))
    last = residual_rms(model.color.clamp(0, 1))
    if log is not None:
        log.info("canonical colours: least squares, %d CG iterations, weighted RMS residual %.4f -> %.4f, "
                 "%.1f%% clamped", done, first, last, 100 * clamped)
    return {"iterations": done, "residual_first_last": [first, last], "clamped_fraction": clamped}
