"""The pre-scan 3DGS optimisation loop (Kerbl et al. 2023) with a distilled foreground channel.

One pass renders features [r, g, b, fg] (``fg`` = sigmoid of a per-Gaussian logit, composited like colour);
the loss is (1 − λ) L1 + λ (1 − SSIM) on RGB plus ``fg_weight`` · BCE(rendered fg, mask). Colour is the degree-0
SH term only (view-independent RGB). Learning rates follow 3DGS; the position lr is scaled by the scene extent
(camera radius) and decays exponentially. Conventions: OpenCV cameras, world-to-camera 4×4, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch

from drops_core.gaussians import SH_C0, GaussianSet
from drops_core.metrics.image import ssim
from drops_core.params.prescan_3dgs import Params
from drops_core.prescan.densify import PARAM_NAMES, DensityController
from drops_core.prescan.views import PrescanView, camera_extent
from drops_core.render import rasterize

LOG_EVERY = 50  # iterations between loss-curve rows


def _logit(p: torch.Tensor, eps: float = 1e-4) -> torch.Tensor:
    p = p.clamp(eps, 1 - eps)
    return torch.log(p / (1 - p))


def to_params(g: GaussianSet, device) -> dict:
    """GaussianSet → dict of leaf parameters (see densify.PARAM_NAMES)."""
    t = {
        "means": g.means,
        "log_scales": g.scales.clamp(min=1e-12).log(),
        "quats": torch.nn.functional.normalize(g.quats, dim=-1),
        "opacity_logits": _logit(g.opacities),
        "colors": (g.colors - 0.5) / SH_C0,
        "fg_logits": _logit(g.fg.float(), 1e-2),
    }
    return {k: torch.nn.Parameter(v.detach().float().to(device).contiguous()) for k, v in t.items()}


def rgb_of(params: dict) -> torch.Tensor:  # [N, 3]
    return (params["colors"] * SH_C0 + 0.5).clamp(min=0)


def to_gaussians(params: dict) -> GaussianSet:
    with torch.no_grad():
        return GaussianSet(
            means=params["means"].detach().clone(),
            quats=torch.nn.functional.normalize(params["quats"].detach(), dim=-1),
            scales=params["log_scales"].detach().exp(),
            opacities=torch.sigmoid(params["opacity_logits"].detach()),
            colors=rgb_of(params).detach().clamp(0, 1),
            fg=torch.sigmoid(params["fg_logits"].detach()),
        ).to("cpu")


def render_views(g: GaussianSet, cams: list, background, backend: str, device):
    """Render [rgb, fg] of a GaussianSet in each camera → (rgb [C,H,W,3], fg [C,H,W], alpha [C,H,W], depth)."""
    g = g.to(device)
    feats = torch.cat([g.colors, g.fg[:, None]], 1)
    bg = torch.cat([torch.as_tensor(background, dtype=torch.float32, device=device), torch.zeros(1, device=device)])
    rgbs, fgs, alphas, depths = [], [], [], []
    with torch.no_grad():
        for cam in cams:
            K = torch.as_tensor(cam.K, dtype=torch.float32, device=device)
            w2c = torch.as_tensor(cam.w2c, dtype=torch.float32, device=device)
            out = rasterize(
                g.means,
                g.quats,
                g.scales,
                g.opacities,
                feats,
                K,
                w2c,
                cam.width,
                cam.height,
                background=bg,
                backend=backend,
            )
            rgbs.append(out.features[0, ..., :3].clamp(0, 1))
            fgs.append(out.features[0, ..., 3].clamp(0, 1))
            alphas.append(out.alpha[0, ..., 0])
            depths.append(out.depth[0, ..., 0])
    return torch.stack(rgbs).cpu(), torch.stack(fgs).cpu(), torch.stack(alphas).cpu(), torch.stack(depths).cpu()


def camera_extent_of(views: list[PrescanView]) -> float:
    return camera_extent([v.camera for v in views])[1]


def fit(
    views: list[PrescanView],
    init: GaussianSet,
    cfg: Params,
    background,
    extent: float | None = None,
    device="cpu",
    progress=None,
    log_every: int = LOG_EVERY,
):
    """Optimise ``init`` on ``views`` (the training views only) with the schedule, loss weights and densification
    of ``cfg``. Returns (GaussianSet, history).

    ``background`` [3] is composited behind the Gaussians (use the colour the images were rendered over; black
    when unknown); the fg channel's background is 0. ``extent`` (metres) scales the position learning rate and
    the densification thresholds (default: the training cameras' radius). ``progress(iterable)`` may wrap the
    iteration range (a tqdm bar gets the running loss as postfix). ``history``: list of {it, loss, l1, fg_bce, n}
    every ``log_every`` iterations and at the last one. Gaussians below ``cfg.min_opacity`` at the end are
    dropped (unless that is all of them)."""
    if not views:
        raise ValueError("no training views")
    threads = torch.get_num_threads()
    if cfg.torch_threads > 0:
        torch.set_num_threads(cfg.torch_threads)
    try:
        return _fit(views, init, cfg, background, extent, device, progress, log_every)
    finally:
        torch.set_num_threads(threads)


@dataclass
class TrainingViews:
    """The training views as tensors on the fit's device."""

    images: torch.Tensor  # [V, H, W, 3] in [0, 1]
    masks: torch.Tensor  # [V, H, W] foreground probability
    Ks: torch.Tensor  # [V, 3, 3]
    w2cs: torch.Tensor  # [V, 4, 4] world-to-camera
    width: int
    height: int
    background: torch.Tensor  # [4]: the RGB background, then 0 for the fg channel


def _training_views(views: list[PrescanView], background, dev: torch.device) -> TrainingViews:
    images = torch.as_tensor(np.stack([v.image for v in views]), dtype=torch.float32, device=dev)
    masks = torch.as_tensor(np.stack([v.mask for v in views]), dtype=torch.float32, device=dev)
    Ks = torch.as_tensor(np.stack([v.camera.K for v in views]), dtype=torch.float32, device=dev)
    w2cs = torch.as_tensor(np.stack([v.camera.w2c for v in views]), dtype=torch.float32, device=dev)
    width, height = views[0].camera.width, views[0].camera.height
    if any((v.camera.width, v.camera.height) != (width, height) for v in views):
        raise ValueError("all pre-scan views must share one image size")
    bg = torch.cat([torch.as_tensor(background, dtype=torch.float32, device=dev), torch.zeros(1, device=dev)])
    return TrainingViews(images, masks, Ks, w2cs, width, height, bg)


def _optimiser(params: dict, cfg: Params, lr_means: float) -> torch.optim.Adam:
    """Adam with one param group per name (``group["name"]``, in the order of PARAM_NAMES: ``means`` first)."""
    lrs = {
        "means": lr_means,
        "log_scales": cfg.lr_scales,
        "quats": cfg.lr_quats,
        "opacity_logits": cfg.lr_opacity,
        "colors": cfg.lr_colors,
        "fg_logits": cfg.lr_fg,
    }
    return torch.optim.Adam([{"params": [params[k]], "lr": lrs[k], "name": k} for k in PARAM_NAMES], eps=1e-15)


def _loss(params: dict, data: TrainingViews, idx: torch.Tensor, cfg: Params, densifying: bool):
    """Render the views ``idx`` → (loss, l1, fg BCE, rasteriser output); while ``densifying`` the projected means
    keep their gradient for the density controller."""
    feats = torch.cat([rgb_of(params), torch.sigmoid(params["fg_logits"])[:, None]], 1)  # [N, 4]
    out = rasterize(
        params["means"],
        params["quats"],
        params["log_scales"].exp(),
        torch.sigmoid(params["opacity_logits"]),
        feats,
        data.Ks[idx],
        data.w2cs[idx],
        data.width,
        data.height,
        background=data.background,
        backend=cfg.backend,
    )
    means2d = out.meta["means2d"]
    if densifying and means2d.requires_grad:
        means2d.retain_grad()
    pred = out.features[..., :3]  # [C, H, W, 3]
    fg_pred = out.features[..., 3].clamp(1e-5, 1 - 1e-5)  # [C, H, W]
    gt = data.images[idx]
    l1 = (pred - gt).abs().mean()
    loss = (1 - cfg.ssim_weight) * l1
    if cfg.ssim_weight > 0:
        loss = loss + cfg.ssim_weight * (1 - ssim(pred.permute(0, 3, 1, 2), gt.permute(0, 3, 1, 2)))
    bce = torch.nn.functional.binary_cross_entropy(fg_pred, data.masks[idx])
    loss = loss + cfg.fg_weight * bce
    return loss, l1, bce, out


@torch.no_grad()
def _step(
    params: dict, opt, ctl: DensityController, out, data: TrainingViews, cfg: Params, it: int, densifying: bool
) -> int:
    """After the backward pass of iteration ``it``: gradient statistics, the Adam step, then densification and
    opacity reset when they are due. Returns the number of Gaussians before densifying."""
    if densifying and out.meta["means2d"].grad is not None:
        ctl.accumulate(out.meta["means2d"].grad, out.meta["radii"], data.width, data.height)
    opt.step()
    n = params["means"].shape[0]
    if densifying and it >= cfg.densify_from and it % cfg.densify_every == 0:
        past_reset = cfg.opacity_reset_every > 0 and it > cfg.opacity_reset_every
        ctl.densify_and_prune(params, opt, data.width, data.height, prune_big=past_reset)
    if densifying and cfg.opacity_reset_every > 0 and it % cfg.opacity_reset_every == 0:
        ctl.reset_opacity(params, opt)
    return n


@torch.no_grad()
def _drop_transparent(params: dict, min_opacity: float) -> None:
    """The final clean-up: drop the Gaussians below ``min_opacity`` (unless that is all of them)."""
    keep = torch.sigmoid(params["opacity_logits"]) >= min_opacity
    if bool(keep.any()):
        for k in PARAM_NAMES:
            params[k] = torch.nn.Parameter(params[k].detach()[keep])


def _fit(views, init, cfg: Params, background, extent, device, progress, log_every):
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    dev = torch.device(device)
    extent = float(extent if extent is not None else camera_extent_of(views))
    data = _training_views(views, background, dev)
    params = to_params(init, dev)
    lr_means = cfg.lr_means * extent
    opt = _optimiser(params, cfg, lr_means)
    ctl = DensityController(params["means"].shape[0], extent, cfg, dev)
    decay = math.log(cfg.lr_means_final / cfg.lr_means)
    history, running = [], None
    steps = range(1, cfg.iterations + 1)
    bar = progress(steps) if progress is not None else steps
    for it in bar:
        t = (it - 1) / max(cfg.iterations - 1, 1)
        opt.param_groups[0]["lr"] = lr_means * math.exp(decay * t)
        idx = torch.as_tensor(rng.choice(len(views), min(cfg.batch_size, len(views)), replace=False), device=dev)
        densifying = it <= cfg.densify_until
        loss, l1, bce, out = _loss(params, data, idx, cfg, densifying)
        opt.zero_grad(set_to_none=True)
        loss.backward()
        n = _step(params, opt, ctl, out, data, cfg, it, densifying)
        lv = float(loss.detach())
        running = lv if running is None else 0.95 * running + 0.05 * lv
        if it % log_every == 0 or it == cfg.iterations:
            history.append({"it": it, "loss": lv, "l1": float(l1.detach()), "fg_bce": float(bce.detach()), "n": n})
            if hasattr(bar, "set_postfix"):
                bar.set_postfix(loss=f"{running:.4f}", n=n)
    _drop_transparent(params, cfg.min_opacity)
    return to_gaussians(params), history
