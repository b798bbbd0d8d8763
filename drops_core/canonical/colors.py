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

from dataclasses import dataclass

import numpy as np
import torch

from drops_core.cameras import Camera
from drops_core.canonical.render import camera_tensors
from drops_core.render import rasterize

VIEWS_PER_RENDER = 8  # training views rendered together (one rasteriser call) per de-duplication set
CG_CONVERGED = 1e-20  # squared residual norm at which conjugate gradients stop early


def _groups(num_views: int, num_sets: int, chunk: int) -> list[tuple[int, list[int]]]:
    """[(set, [view indices])] with view r in set r mod S, at most ``chunk`` views per group."""
    out = []
    for s in range(num_sets):
        views = list(range(s, num_views, num_sets))
        out += [(s, views[i : i + chunk]) for i in range(0, len(views), chunk)]
    return out


@dataclass
class ViewGroup:
    """Views rendered together with one de-duplication set: that set's fixed Gaussians (geometry, opacities and
    ``selection`` [V, H, W] bool, the grid pixels they are) and the views' cameras."""

    means: torch.Tensor
    quats: torch.Tensor
    scales: torch.Tensor
    opacities: torch.Tensor
    selection: torch.Tensor
    K: torch.Tensor
    w2c: torch.Tensor
    views: list[int]
    width: int
    height: int

    def render(self, color_grid: torch.Tensor, background: torch.Tensor) -> torch.Tensor:
        """[len(views), H, W, 3]: the group's views rendered with colours ``color_grid`` [V, H, W, 3]."""
        return rasterize(
            self.means,
            self.quats,
            self.scales,
            self.opacities,
            color_grid[self.selection],
            self.K,
            self.w2c,
            self.width,
            self.height,
            background=background,
        ).features


def view_groups(model, cams: list[Camera], keep_sets: torch.Tensor | None, chunk: int) -> list[ViewGroup]:
    """The training views in groups (:func:`_groups`), each with the model's Gaussians of its de-duplication set
    (all of them without ``keep_sets``)."""
    dev, dtype = model.color.device, model.color.dtype
    sets = [None] if keep_sets is None else [keep_sets[s].to(dev) for s in range(keep_sets.shape[0])]
    per_set = []  # per set: (means, quats, scales, opacities, selection)
    for keep in sets:
        means, q, sc, op, _ = model.gaussians(keep)
        per_set.append((means, q, sc, op, model.mask if keep is None else model.mask & keep))
    groups = []
    for s, views in _groups(len(cams), len(sets), chunk):
        K, w2c = camera_tensors([cams[r] for r in views], dev, dtype)
        groups.append(ViewGroup(*per_set[s], K, w2c, views, cams[0].width, cams[0].height))
    return groups


def adjoint(
    group: ViewGroup,
    image_weights: torch.Tensor,
    like: torch.Tensor,
    zero_bg: torch.Tensor,
    at: torch.Tensor | None = None,
) -> torch.Tensor:
    """Aᵀ y for the group's views: the gradient of ⟨render(c), y⟩ w.r.t. the colours c [V, H, W, 3] (shaped as
    ``like``), with y = ``image_weights`` · render(``at``) when ``at`` is given (the normal operator), else
    y = ``image_weights``."""
    with torch.enable_grad():
        x = (torch.zeros_like(like) if at is None else at.detach()).requires_grad_(True)
        img = group.render(x, zero_bg)
        (grad,) = torch.autograd.grad(img, x, image_weights if at is None else image_weights * img.detach())
    return grad


def normal_operator(colors: torch.Tensor, groups: list[ViewGroup], weights: torch.Tensor, zero_bg: torch.Tensor):
    """Σ_r A_rᵀ W_r A_r c for colours c [V, H, W, 3] (one forward and one backward pass per group)."""
    out = torch.zeros_like(colors)
    for g in groups:
        out += adjoint(g, weights[g.views], colors, zero_bg, at=colors)
    return out


def right_hand_side(groups: list[ViewGroup], images, weights, background, zero_bg, like) -> torch.Tensor:
    """Σ_r A_rᵀ W_r (I_r − b_r), b_r the render with every colour 0 (the background showing through)."""
    rhs = torch.zeros_like(like)
    for g in groups:
        b = g.render(torch.zeros_like(like), background)
        rhs += adjoint(g, weights[g.views] * (images[g.views] - b), like, zero_bg)
    return rhs


def weighted_rms(colors: torch.Tensor, groups: list[ViewGroup], images, weights, background) -> float:
    """The weighted RMS of the image residual render(colors) − images over the groups' views."""
    squared_error, weight_sum = 0.0, 0.0
    for g in groups:
        r = (g.render(colors, background) - images[g.views]) * weights[g.views]
        squared_error += float((r * r).sum())
        weight_sum += float(weights[g.views].sum()) * 3
    return (squared_error / max(weight_sum, 1.0)) ** 0.5


def conjugate_gradients(apply_normal, rhs: torch.Tensor, x: torch.Tensor, iterations: int):
    """(x, iterations done): CG on ``apply_normal``(x) = ``rhs`` from ``x``, at most ``iterations`` steps (fewer
    once the residual vanishes or the operator stops being positive along the search direction)."""
    residual = rhs - apply_normal(x)
    direction = residual.clone()
    residual_sq = float((residual * residual).sum())
    done = 0
    for it in range(int(iterations)):
        if residual_sq <= CG_CONVERGED:
            break
        normal_direction = apply_normal(direction)
        curvature = float((direction * normal_direction).sum())
        if curvature <= 0:
            break
        step = residual_sq / curvature
        x = x + step * direction
        residual = residual - step * normal_direction
        residual_sq_new = float((residual * residual).sum())
        direction = residual + (residual_sq_new / residual_sq) * direction
        residual_sq = residual_sq_new
        done = it + 1
    return x, done


@torch.no_grad()
def solve_colors(
    model,
    cams: list[Camera],
    images,
    background,
    keep_sets: torch.Tensor | None = None,
    weights=None,
    *,
    iterations: int,
    log=None,
) -> dict:
    """Set ``model.color`` (a :class:`~drops_core.canonical.refine.GridModel`) to the least-squares colours on
    ``cams`` / ``images`` [R, H, W, 3] (on ``background`` [3]) with the model's geometry, ``iterations`` CG steps
    from the current colours; ``weights`` [R, H, W] (None: 1); ``keep_sets`` [S, V, H, W] bool de-duplication
    sets (None: all Gaussians). Returns {"iterations", "residual_first_last" (weighted RMS of the image residual),
    "clamped_fraction"}."""
    dev, dtype = model.color.device, model.color.dtype
    targets = torch.as_tensor(np.asarray(images), dtype=dtype, device=dev)
    pixel_weights = (
        torch.ones(targets.shape[:3], dtype=dtype, device=dev)
        if weights is None
        else torch.as_tensor(np.asarray(weights), dtype=dtype, device=dev)
    )[..., None]
    bg = torch.as_tensor(np.asarray(background), dtype=dtype, device=dev)
    zero_bg = torch.zeros_like(bg)
    groups = view_groups(model, cams, keep_sets, VIEWS_PER_RENDER)
    start = model.color.detach().clone() * model.mask[..., None]
    rhs = right_hand_side(groups, targets, pixel_weights, bg, zero_bg, start)
    first = weighted_rms(start, groups, targets, pixel_weights, bg)
    solution, done = conjugate_gradients(
        lambda c: normal_operator(c, groups, pixel_weights, zero_bg), rhs, start, iterations
    )
    seen = model.mask[..., None].expand_as(solution)
    clamped = float(((solution < 0) | (solution > 1))[seen].float().mean()) if bool(seen.any()) else 0.0
    model.color.copy_(torch.where(seen, solution.clamp(0, 1), model.color))
    last = weighted_rms(model.color.clamp(0, 1), groups, targets, pixel_weights, bg)
    if log is not None:
        log.info(
            "canonical colours: least squares, %d CG iterations, weighted RMS residual %.4f -> %.4f, %.1f%% clamped",
            done,
            first,
            last,
            100 * clamped,
        )
    return {"iterations": done, "residual_first_last": [first, last], "clamped_fraction": clamped}
