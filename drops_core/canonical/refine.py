"""Photometric refinement of the canonical depth and colour grids on the pre-scan views (paper Eq. canonref):

    L = mean_r [ L1(Î_r, I_r) + λ_ssim (1 − SSIM(Î_r, I_r)) ] + λ_tv Σ_j [ TV(log D_j) + TV(C_j) ]

Parametrisation: D_j = D0_j · exp(δ_j) (log-depth offset, so steps are scale-relative), colours C_j clamped to
[0, 1]; only mask pixels are Gaussians (μ = o_j + ray · D, s = D / f · 0.95, opacity 0.98, identity rotation —
the paper's values). Optionally (``lr_scale`` / ``lr_opacity`` > 0) the per-Gaussian scale and opacity are free too:
s = D / f · 0.95 · exp(σ_j) with σ_j clamped to log(``scale_range``) (the range keeps neighbouring pixels'
splats overlapping: no holes), and opacity = sigmoid(ω_j), ω_j starting at logit(0.98).
Each iteration renders a random batch of ``batch_views`` training pre-scan views (images on the stage's
background: the scene's backdrop, or black outside the GT mask) with Adam; all learning rates decay exponentially
to ``lr_final_factor`` of their start. The step sizes and weights are the stage's params
(drops_core.params.canonical_refine).
"""

from __future__ import annotations

import numpy as np
import torch

from drops_core.cameras import Camera
from drops_core.canonical.grids import world_rays
from drops_core.canonical.render import camera_tensors, isotropic
from drops_core.canonical.tv import masked_tv
from drops_core.metrics.image import ssim
from drops_core.params.canonical_refine import Params
from drops_core.render import rasterize
from drops_core.splats import OPACITY, SCALE_FACTOR

REFINE_SEED = 0  # the generator of the refinement's view batches and de-duplication set draws


def mask_border(mask: torch.Tensor, width: int) -> torch.Tensor:
    """[V, H, W] bool: the pixels of ``mask`` within ``width`` pixels (chessboard distance) of a pixel outside it
    (image edges count as outside)."""
    outside = (~mask).float()[:, None]
    near = (
        torch.nn.functional.max_pool2d(
            torch.nn.functional.pad(outside, [width] * 4, value=1.0), 2 * width + 1, stride=1
        )[:, 0]
        > 0
    )
    return mask & near


class GridModel(torch.nn.Module):
    """Differentiable canonical grids: depth0 [V,H,W] (metres), colors0 [V,H,W,3], mask [V,H,W] bool.

    Scale and opacity are the paper's fixed values unless ``learn_scale`` (σ clamped to log(``scale_range``),
    which it then needs) / ``learn_opacity`` (ω free on the mask, or only within ``opacity_border`` pixels of its
    edge); ``log_scale0`` / ``opacity0`` [V,H,W] start them elsewhere than at 0 / 0.98."""

    def __init__(
        self,
        depth0,
        colors0,
        mask,
        cams: list[Camera],
        learn_scale: bool = False,
        learn_opacity: bool = False,
        scale_range: tuple[float, float] | None = None,
        log_scale0=None,
        opacity0=None,
        opacity_border: int | None = None,
    ):
        super().__init__()
        if learn_scale and scale_range is None:
            raise ValueError("GridModel: learn_scale needs a scale_range (the clamp of the refined scale)")
        self.register_buffer("depth0", torch.as_tensor(depth0, dtype=torch.float32))
        self.register_buffer("mask", torch.as_tensor(mask).bool() & (self.depth0 > 0))
        o, r = world_rays(cams)
        self.register_buffer("origins", o)  # [V, 3]
        self.register_buffer("rays", r)  # [V, H, W, 3]
        self.register_buffer("focal", torch.tensor([c.fx for c in cams], dtype=torch.float32))
        self.log_offset = torch.nn.Parameter(torch.zeros_like(self.depth0))  # [V, H, W]
        self.color = torch.nn.Parameter(torch.as_tensor(colors0, dtype=torch.float32).clone())  # [V, H, W, 3]
        self.learn_scale, self.learn_opacity = bool(learn_scale), bool(learn_opacity)
        self.scale_log_range = (
            None if scale_range is None else (float(np.log(scale_range[0])), float(np.log(scale_range[1])))
        )
        init_log_scale = torch.zeros_like(self.depth0) if log_scale0 is None else torch.as_tensor(log_scale0).float()
        init_opacity = torch.full_like(self.depth0, OPACITY) if opacity0 is None else torch.as_tensor(opacity0).float()
        self.log_scale = torch.nn.Parameter(init_log_scale.clone(), requires_grad=self.learn_scale)  # σ [V, H, W]
        self.opacity_logit = torch.nn.Parameter(
            torch.logit(init_opacity.clamp(1e-4, 1 - 1e-4)), requires_grad=self.learn_opacity
        )  # ω [V, H, W]
        free = self.mask if opacity_border is None else mask_border(self.mask, int(opacity_border))
        self.register_buffer("opacity_free", free)  # where ω is used, else OPACITY

    def depth(self) -> torch.Tensor:  # [V, H, W]
        return self.depth0 * torch.exp(self.log_offset) * self.mask

    def colors(self) -> torch.Tensor:  # [V, H, W, 3]
        return self.color.clamp(0, 1)

    def scales(self) -> torch.Tensor:  # [V, H, W] std-dev, metres
        s = self.depth() / self.focal[:, None, None] * SCALE_FACTOR
        return s * torch.exp(self.log_scale.clamp(*self.scale_log_range)) if self.learn_scale else s

    def opacities(self) -> torch.Tensor:  # [V, H, W]
        fixed = torch.full_like(self.depth0, OPACITY)
        return torch.where(self.opacity_free, torch.sigmoid(self.opacity_logit), fixed) if self.learn_opacity else fixed

    def gaussians(self, keep: torch.Tensor | None = None):
        """(means [N,3], quats [N,4], scales [N,3], opacities [N], colors [N,3]) of the mask pixels (only those of
        ``keep`` [V,H,W] bool too, e.g. one de-duplication set, when given)."""
        d = self.depth()
        m = self.mask if keep is None else self.mask & keep.bool()
        pos = self.origins[:, None, None, :] + self.rays * d[..., None]  # [V, H, W, 3]
        q, sc = isotropic(self.scales()[m])
        return pos[m], q, sc, self.opacities()[m], self.colors()[m]

    def tv(self) -> torch.Tensor:
        logd = torch.log(self.depth0.clamp(min=1e-6)) + self.log_offset
        return masked_tv(logd, self.mask) + masked_tv(self.colors(), self.mask)


def render_model(model: GridModel, cams: list[Camera], background, keep: torch.Tensor | None = None) -> torch.Tensor:
    """Render the grid Gaussians (only those of ``keep`` [V,H,W] when given) into ``cams`` → [C, H, W, 3]
    composited on ``background`` [3]."""
    means, q, s, o, c = model.gaussians(keep)
    K, w2c = camera_tensors(cams)
    bg = torch.as_tensor(background, dtype=torch.float32)
    out = rasterize(means, q, s, o, c, K, w2c, cams[0].width, cams[0].height, background=bg)
    return out.features


def render_alpha(model: GridModel, cams: list[Camera], keep: torch.Tensor | None = None) -> torch.Tensor:
    """[C, H, W] accumulated opacity of the grid Gaussians (only those of ``keep`` when given) in ``cams``."""
    means, q, s, o, c = model.gaussians(keep)
    K, w2c = camera_tensors(cams)
    out = rasterize(means, q, s, o, c[:, :1], K, w2c, cams[0].width, cams[0].height)
    return out.alpha[..., 0]


def refine(
    model: GridModel,
    cams: list[Camera],
    images: np.ndarray,
    background,
    cfg: Params,
    progress=None,
    log=None,
    dedup: torch.Tensor | None = None,
) -> list[float]:
    """Optimise ``model`` on pre-scan views (cams, images [R, H, W, 3] in [0, 1] on ``background``) with the
    schedule and loss weights of ``cfg``; returns the loss history. ``dedup`` [S, V, H, W] bool: de-duplication
    mask sets; each iteration then renders only the Gaussians kept by one set drawn at random (the way the DMP fit
    and the exports use the grids). ``progress``: optional wrapper (e.g. ctx.progress) around the iteration
    range."""
    target = torch.as_tensor(images, dtype=torch.float32)
    groups = [{"params": [model.log_offset], "lr": cfg.lr_depth}, {"params": [model.color], "lr": cfg.lr_color}]
    if model.learn_scale and cfg.lr_scale > 0:
        groups.append({"params": [model.log_scale], "lr": cfg.lr_scale})
    if model.learn_opacity and cfg.lr_opacity > 0:
        groups.append({"params": [model.opacity_logit], "lr": cfg.lr_opacity})
    opt = torch.optim.Adam(groups)
    gamma = cfg.lr_final_factor ** (1.0 / max(cfg.iterations, 1))
    sched = torch.optim.lr_scheduler.ExponentialLR(opt, gamma)
    generator = torch.Generator().manual_seed(REFINE_SEED)
    num_views = len(cams)
    history = []
    steps = range(cfg.iterations)
    for i in progress(steps, total=cfg.iterations) if progress else steps:
        idx = torch.randperm(num_views, generator=generator)[: min(cfg.batch_views, num_views)].tolist()
        keep = None if dedup is None else dedup[int(torch.randint(dedup.shape[0], (1,), generator=generator))]
        pred = render_model(model, [cams[k] for k in idx], background, keep)  # [B, H, W, 3]
        gt = target[idx]
        loss = (pred - gt).abs().mean() + cfg.ssim_weight * (1 - ssim(pred.permute(0, 3, 1, 2), gt.permute(0, 3, 1, 2)))
        if cfg.tv_weight > 0:
            loss = loss + cfg.tv_weight * model.tv()
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()
        sched.step()
        history.append(loss.item())
        if log is not None and (i % 50 == 0 or i == cfg.iterations - 1):
            log.debug("canonical refine it %d loss %.4f", i, history[-1])
    return history
