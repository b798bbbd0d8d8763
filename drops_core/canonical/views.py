"""Render the virtual stereo views of the foreground Gaussians and estimate their depth (stage virtual_stereo).

Per left view j: colour [H, W, 3] (un-premultiplied rendered colour on mask pixels, background elsewhere), mask
[H, W] bool (rendered fg alpha > ``alpha_threshold`` and a depth exists), depth [H, W] (metres, 0 = none) from
the depth provider ``provider`` (drops_core.canonical.stereo.DEPTH).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from drops_core.cameras import Camera
from drops_core.canonical import stereo
from drops_core.canonical.render import render
from drops_core.canonical.virtual_cameras import foreground_bbox, inward_cameras
from drops_core.geometry import BBox
from drops_core.params.virtual_stereo import Params

DEFAULT_BACKGROUND = (1.0, 1.0, 1.0)  # behind the stereo images when the scene declares no background colour


@dataclass
class VirtualViews:
    cams: list[Camera]  # left cameras
    baseline: float  # metres
    box: BBox  # foreground box (no margin)
    colors: np.ndarray  # [V, H, W, 3]
    masks: np.ndarray  # [V, H, W] bool
    depths: np.ndarray  # [V, H, W] metres
    info: dict  # provider, baseline_m, valid_fraction (per view), fg_pixels


def camera_z_range(box: BBox, cam: Camera) -> tuple[float, float]:
    """(near, far) camera z of the box corners, near clamped to a positive value."""
    z = box.corners() @ cam.w2c[2, :3] + cam.w2c[2, 3]
    return max(float(z.min()), 1e-3 * box.diagonal), float(z.max())


def render_left_views(gaussians, cams: list[Camera], background: np.ndarray, alpha_threshold: float):
    """Colour render of ``cams`` → (colours [V, H, W, 3] un-premultiplied on the mask, ``background`` elsewhere;
    masks [V, H, W] alpha > ``alpha_threshold``; the left images [V, H, W, 3] composited over ``background``)."""
    g = gaussians
    with torch.no_grad():
        col, _, alpha = render(g.means, g.quats, g.scales, g.opacities, g.colors, cams)
    col, alpha = col.numpy(), alpha[..., 0].numpy()  # [V,H,W,3], [V,H,W]
    masks = alpha > alpha_threshold
    unprem = col / np.maximum(alpha, 1e-6)[..., None]
    colors = np.where(masks[..., None], np.clip(unprem, 0, 1), background).astype(np.float32)
    left_imgs = np.clip(col + (1 - alpha)[..., None] * background, 0, 1)
    return colors, masks, left_imgs


def build_virtual_views(
    gs, cfg: Params, background=None, device="cpu", log: logging.Logger | None = None
) -> VirtualViews:
    """``gs``: the pre-scan GaussianSet; ``cfg`` the virtual_stereo params (lengths ``baseline``, ``margin``,
    ``distance`` are fractions of the foreground box diagonal); ``background`` [3] for the stereo images (default
    white). A mask pixel without a finite positive depth leaves the mask."""
    log = log or logging.getLogger("drops")
    depth_of = stereo.DEPTH.get(cfg.provider)
    fg = gs.fg.numpy() > cfg.fg_threshold
    box = foreground_bbox(gs.means.numpy(), gs.fg.numpy(), cfg.fg_threshold, cfg.bbox_quantile)
    cam_box = box.expanded(cfg.margin)
    cams = inward_cameras(
        box, cfg.num_views, cfg.placement, cfg.resolution, cfg.distance, gs.means.numpy()[fg], cfg.margin
    )
    baseline = float(cfg.baseline) * box.diagonal
    fg_gaussians = gs.subset(torch.from_numpy(fg))
    bg = np.asarray(background if background is not None else DEFAULT_BACKGROUND, np.float32)
    colors, masks, left_imgs = render_left_views(fg_gaussians, cams, bg, cfg.alpha_threshold)
    depths = np.zeros(masks.shape, np.float32)
    info = {"provider": cfg.provider, "baseline_m": baseline, "valid_fraction": []}
    for j, cam in enumerate(cams):
        view = stereo.StereoView(fg_gaussians, cam, camera_z_range(cam_box, cam), left_imgs[j], masks[j], baseline, bg)
        d, valid_fraction = depth_of(view, cfg, device)
        info["valid_fraction"].append(valid_fraction)
        d = np.where(masks[j] & (d > 0) & np.isfinite(d), d, 0.0).astype(np.float32)
        depths[j] = d
        masks[j] &= d > 0
    info["fg_pixels"] = int(masks.sum())
    log.info(
        "virtual_stereo: %d views (%s), provider %s, baseline %.4f m, %d foreground pixels",
        len(cams),
        cfg.placement,
        cfg.provider,
        baseline,
        info["fg_pixels"],
    )
    return VirtualViews(cams, baseline, box, colors, masks, depths, info)
