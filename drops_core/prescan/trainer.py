"""The pre-scan 3DGS optimisation loop (Kerbl et al. 2023) with a distilled foreground channel.

One pass renders features [r, g, b, fg] (``fg`` = sigmoid of a per-Gaussian logit, composited like colour);
the loss is (1 − λ) L1 + λ (1 − SSIM) on RGB plus ``fg_weight`` · BCE(rendered fg, mask). Colour is the degree-0
SH term only (view-independent RGB). Learning rates follow 3DGS; the position lr is scaled by the scene extent
(camera radius) and decays exponentially. Conventions: OpenCV cameras, world-to-camera 4×4, metres.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import torch

from drops_core.gaussians import SH_C0, GaussianSet
from drops_core.prescan.densify import PARAM_NAMES, DensifyConfig, DensityController
from drops_core.ssim import ssim
from drops_core.prescan.views import PrescanView
from drops_core.render import rasterize


@dataclass
class TrainConfig:
    iterations: int = 2000
    batch_size: int = 1               # views per iteration
    lr_means: float = 1.6e-4          # × extent, decays to lr_means_final × extent
    lr_means_final: float = 1.6e-6
    lr_scales: float = 5e-3           # log-scales
    lr_quats: float = 1e-3
    lr_opacity: float = 5e-2          # logits
    lr_colors: float = 2.5e-3         # SH DC coefficients (rgb = 0.5 + SH_C0 · dc)
    lr_fg: float = 2.5e-2             # fg logits
    ssim_weight: float = 0.2
    fg_weight: float = 0.1
    densify_from: int = 100
    densify_until: int = 1500
    densify_every: int = 100
    opacity_reset_every: int = 1000   # 0 = never
    densify: DensifyConfig = field(default_factory=DensifyConfig)
    seed: int = 0
    backend: str = "auto"
    torch_threads: int = 0            # > 0: torch intra-op threads during the fit (CPU; restored after)


def _logit(p: torch.Tensor, eps: float = 1e-4) -> torch.Tensor:
    p = p.clamp(eps, 1 - eps)
    return torch.log(p / (1 - p))


def to_params(g: GaussianSet, device) -> dict:
    """GaussianSet → dict of leaf parameters (see densify.PARAM_NAMES)."""
    t = {"means": g.means, "log_scales": g.scales.clamp(min=1e-12).log(),
         "quats": torch.nn.functional.normalize(g.quats, dim=-1), "opacity_logits": _logit(g.opacities),
         "colors": (g.colors - 0.5) / SH_C0, "fg_logits": _logit(g.fg.float(), 1e-2)}
    return {k: torch.nn.Parameter(v.detach().float().to(device).contiguous()) for k, v in t.items()}


def rgb_of(params: dict) -> torch.Tensor:  # [N, 3]
    return (params["colors"] * SH_C0 + 0.5).clamp(min=0)


def to_gaussians(params: dict) -> GaussianSet:
    with torch.no_grad():
        return GaussianSet(means=params["means"].detach().clone(), quats=torch.nn.functional.normalize(
            params["quats"].detach(), dim=-1), scales=params["log_scales"].detach().exp(),
            opacities=torch.sigmoid(params["opacity_logits"].detach()), colors=rgb_of(params).detach().clamp(0, 1),
            fg=torch.sigmoid(params["fg_logits"].detach())).to("cpu")


def render_views(g: GaussianSet, cams: list, background, backend: str = "auto", device="cpu"):
    """Render [rgb, fg] of a GaussianSet in each camera → (rgb [C,H,W,3], fg [C,H,W], alpha [C,H,W], depth)."""
    g = g.to(device)
    feats = torch.cat([g.colors, g.fg[:, None]], 1)
    bg = torch.cat([torch.as_tensor(background, dtype=torch.float32, device=device), torch.zeros(1, device=device)])
    rgbs, fgs, alphas, depths = [], [], [], []
    with torch.no_grad():
        for cam in cams:
            K = torch.as_tensor(cam.K, dtype=torch.float32, device=device)
            w2c = torch.as_tensor(cam.w2c, dtype=torch.float32, device=device)
            out = rasterize(g.means, g.quats, g.scales, g.opacities, feats, K, w2c, cam.width, cam.height,
                            background=bg, backend=backend)
            rgbs.append(out.features[0, ..., :3].clamp(0, 1))
            fgs.append(out.features[0, ..., 3].clamp(0, 1))
            alphas.append(out.alpha[0, ..., 0])
            depths.append(out.depth[0, ..., 0])
    return torch.stack(rgbs).cpu(), torch.stack(fgs).cpu(), torch.stack(alphas).cpu(), torch.stack(depths).cpu()


def camera_extent_of(views: list[PrescanView]) -> float:
    from drops_core.prescan.views import camera_extent

    return camera_extent([v.camera for v in views])[1]


def fit(views: list[PrescanView], init: GaussianSet, cfg: TrainConfig, background=(0.0, 0.0, 0.0),
        extent: float | None = None, device="cpu", progress=None, log_every: int = 50):
    """Optimise ``init`` on ``views`` (the training views only). Returns (GaussianSet, history).

    ``background`` [3] is composited behind the Gaussians (use the colour the images were rendered over; black
    when unknown); the fg channel's background is 0. ``progress(iterable)`` may wrap the iteration range (a tqdm
    bar gets the running loss as postfix). ``history``: list of {it, loss, l1, fg_bce, n}."""
    if not views:
        raise ValueError("no training views")
    threads = torch.get_num_threads()
    if cfg.torch_threads > 0:
        torch.set_num_threads(cfg.torch_threads)
    try:
        return _fit(views, init, cfg, background, extent, device, progress, log_every)
    finally:
        torch.set_num_threads(threads)


def _fit(views, init, cfg, background, extent, device, progress, log_every):
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    dev = torch.device(device)
    extent = float(extent if extent is not None else camera_extent_of(views))
    imgs = torch.as_tensor(np.stack([v.image for v in views]), dtype=torch.float32, device=dev)  # [V, H, W, 3]
    masks = torch.as_tensor(np.stack([v.mask for v in views]), dtype=torch.float32, device=dev)  # [V, H, W]
    Ks = torch.as_tensor(np.stack([v.camera.K for v in views]), dtype=torch.float32, device=dev)
    w2cs = torch.as_tensor(np.stack([v.camera.w2c for v in views]), dtype=torch.float32, device=dev)
    W, H = views[0].camera.width, views[0].camera.height
    if any((v.camera.width, v.camera.height) != (W, H) for v in views):
        raise ValueError("all pre-scan views must share one image size")
    bg = torch.cat([torch.as_tensor(background, dtype=torch.float32, device=dev), torch.zeros(1, device=dev)])

    params = to_params(init, dev)
    lrs = {"means": cfg.lr_means * extent, "log_scales": cfg.lr_scales, "quats": cfg.lr_quats,
           "opacity_logits": cfg.lr_opacity, "colors": cfg.lr_colors, "fg_logits": cfg.lr_fg}
    opt = torch.optim.Adam([{"params": [params[k]], "lr": lrs[k], "name": k} for k in PARAM_NAMES], eps=1e-15)
    ctl = DensityController(params["means"].shape[0], extent, cfg.densify, dev)
    decay = math.log(cfg.lr_means_final / cfg.lr_means)

    history = []
    steps = range(1, cfg.iterations + 1)
    bar = progress(steps) if progress is not None else steps
    run = None
    for it in bar:
        t = (it - 1) / max(cfg.iterations - 1, 1)
        opt.param_groups[0]["lr"] = lrs["means"] * math.exp(decay * t)
        idx = torch.as_tensor(rng.choice(len(views), min(cfg.batch_size, len(views)), replace=False), device=dev)
        feats = torch.cat([rgb_of(params), torch.sigmoid(params["fg_logits"])[:, None]], 1)  # [N, 4]
        out = rasterize(params["means"], params["quats"], params["log_scales"].exp(),
                        torch.sigmoid(params["opacity_logits"]), feats, Ks[idx], w2cs[idx], W, H,
                        background=bg, backend=cfg.backend)
        means2d = out.meta["means2d"]
        densifying = it <= cfg.densify_until
        if densifying and means2d.requires_grad:
            means2d.retain_grad()
        pred = out.features[..., :3]                          # [C, H, W, 3]
        fg_pred = out.features[..., 3].clamp(1e-5, 1 - 1e-5)  # [C, H, W]
        gt = imgs[idx]
        l1 = (pred - gt).abs().mean()
        loss = (1 - cfg.ssim_weight) * l1
        if cfg.ssim_weight > 0:
            loss = loss + cfg.ssim_weight * (1 - ssim(pred.permute(0, 3, 1, 2), gt.permute(0, 3, 1, 2)))
        bce = torch.nn.functional.binary_cross_entropy(fg_pred, masks[idx])
        loss = loss + cfg.fg_weight * bce
        opt.zero_grad(set_to_none=True)
        loss.backward()
        with torch.no_grad():
            if densifying and means2d.grad is not None:
                ctl.accumulate(means2d.grad, out.meta["radii"], W, H)
            opt.step()
            n = params["means"].shape[0]
            if densifying and it >= cfg.densify_from and it % cfg.densify_every == 0:
                past_reset = cfg.opacity_reset_every > 0 and it > cfg.opacity_reset_every
                ctl.densify_and_prune(params, opt, W, H, prune_big=past_reset)
            if densifying and cfg.opacity_reset_every > 0 and it % cfg.opacity_reset_every == 0:
                ctl.reset_opacity(params, opt)
        lv = float(loss.detach())
        run = lv if run is None else 0.95 * run + 0.05 * lv
        if it % log_every == 0 or it == cfg.iterations:
            history.append({"it": it, "loss": lv, "l1": float(l1.detach()), "fg_bce": float(bce.detach()), "n": n})
            if hasattr(bar, "set_postfix"):
                bar.set_postfix(loss=f"{run:.4f}", n=n)
    # final clean-up: drop what is (nearly) transparent
    with torch.no_grad():
        keep = torch.sigmoid(params["opacity_logits"]) >= cfg.densify.min_opacity
        if bool(keep.any()):
            for k in PARAM_NAMES:
                params[k] = torch.nn.Parameter(params[k].detach()[keep])
    return to_gaussians(params), history
