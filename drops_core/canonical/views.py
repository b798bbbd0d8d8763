"""Render the virtual stereo views of the foreground Gaussians and estimate their depth (stage virtual_stereo).

Per left view j: colour [H, W, 3] (un-premultiplied rendered colour on mask pixels, background elsewhere), mask
[H, W] bool (rendered fg alpha > ``alpha_threshold`` and a depth exists), depth [H, W] (metres, 0 = none).
"""

from __future__ import annotations

import logging
from dataclasses import dataclass

import numpy as np
import torch

from drops_core.cameras import Camera
from drops_core.canonical import stereo
from drops_core.canonical.render import render
from drops_core.canonical.virtual_cameras import BBox, foreground_bbox, inward_cameras, stereo_right


@dataclass
class VirtualViews:
    cams: list[Camera]           # left cameras
    baseline: float              # metres
    box: BBox                    # foreground box (no margin)
    colors: np.ndarray           # [V, H, W, 3]
    masks: np.ndarray            # [V, H, W] bool
    depths: np.ndarray           # [V, H, W] metres
    info: dict


def camera_z_range(box: BBox, cam: Camera) -> tuple[float, float]:
    """(near, far) camera z of the box corners, near clamped to a positive value."""
    z = box.corners() @ cam.w2c[2, :3] + cam.w2c[2, 3]
    return max(float(z.min()), 1e-3 * box.diagonal), float(z.max())


def build_virtual_views(gs, num_views=6, placement="faces", resolution=128, baseline=0.1, provider="render",
                        fg_threshold=0.5, margin=0.05, distance=1.0, alpha_threshold=0.5, bbox_quantile=0.0,
                        render_depth="median", sgbm_block=5, checkpoint=None, background=None,
                        device="cpu", log: logging.Logger | None = None) -> VirtualViews:
    """``gs``: the pre-scan GaussianSet; lengths (``baseline``, ``margin``, ``distance``) are fractions of the
    foreground box diagonal; ``background`` [3] for the stereo images (default white)."""
    log = log or logging.getLogger("drops")
    if provider not in stereo.PROVIDERS:
        raise ValueError(f"unknown depth provider {provider!r}; expected one of {stereo.PROVIDERS}")
    fg = gs.fg.numpy() > fg_threshold
    box = foreground_bbox(gs.means.numpy(), gs.fg.numpy(), fg_threshold, bbox_quantile)
    cam_box = box.expanded(margin)
    fg_means = gs.means.numpy()[fg]
    cams = inward_cameras(box, num_views, placement, resolution, distance, fg_means, margin)
    B = float(baseline) * box.diagonal
    g = gs.subset(torch.from_numpy(fg))
    bg = np.asarray(background if background is not None else (1.0, 1.0, 1.0), np.float32)
    with torch.no_grad():
        col, _, alpha = render(g.means, g.quats, g.scales, g.opacities, g.colors, cams)
    col, alpha = col.numpy(), alpha[..., 0].numpy()                            # [V,H,W,3], [V,H,W]
    masks = alpha > alpha_threshold
    unprem = col / np.maximum(alpha, 1e-6)[..., None]
    colors = np.where(masks[..., None], np.clip(unprem, 0, 1), bg).astype(np.float32)
    left_imgs = np.clip(col + (1 - alpha)[..., None] * bg, 0, 1)
    depths = np.zeros(masks.shape, np.float32)
    info = {"provider": provider, "baseline_m": B, "valid_fraction": []}
    if provider == "foundationstereo":
        stereo.check_foundationstereo(checkpoint)          # fail before any rendering
    for j, cam in enumerate(cams):
        zr = camera_z_range(cam_box, cam)
        if provider == "render":
            with torch.no_grad():
                d = stereo.render_depth(g.means, g.quats, g.scales, g.opacities, cam, zr, render_depth)
            info["valid_fraction"].append(1.0)
        else:
            right = stereo_right(cam, B)
            with torch.no_grad():
                rc, _, ra = render(g.means, g.quats, g.scales, g.opacities, g.colors, [right])
            right_img = np.clip(rc[0].numpy() + (1 - ra[0].numpy()) * bg, 0, 1)
            if provider == "sgbm":
                d, di = stereo.sgbm_depth(left_imgs[j], right_img, cam.fx, B, zr, masks[j], sgbm_block)
                info["valid_fraction"].append(di["valid_fraction"])
            else:
                d = stereo.foundationstereo_depth(left_imgs[j], right_img, cam.fx, B, checkpoint, masks[j], device)
                info["valid_fraction"].append(float((d[masks[j]] > 0).mean()) if masks[j].any() else 0.0)
        d = np.where(masks[j] & (d > 0) & np.isfinite(d), d, 0.0).astype(np.float32)
        depths[j] = d
        masks[j] &= d > 0
    info["fg_pixels"] = int(masks.sum())
    log.info("virtual_stereo: %d views (%s), provider %s, baseline %.4f m, %d foreground pixels",
             len(cams), placement, provider, B, info["fg_pixels"])
    return VirtualViews(cams, B, box, colors, masks, depths, info)
