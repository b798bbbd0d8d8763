"""Tiny synthetic pre-scan scenes for the prescan tests: a coloured foreground blob on a floor disc, rendered as
ground truth by our own rasteriser (fine for unit tests of the trainer), and an analytic sphere for the hull."""

from __future__ import annotations

import numpy as np
import torch

from drops_core.cameras import Camera, look_at
from drops_core.gaussians import GaussianSet
from drops_core.prescan.views import PrescanView
from drops_core.render import rasterize


def orbit_cameras(
    n: int, size: int, distance: float = 3.0, elevations=(20.0,), fov_deg: float = 45.0, target=(0.0, 0.0, 0.0)
) -> list[Camera]:
    f = 0.5 * size / np.tan(np.deg2rad(fov_deg) / 2)
    cams = []
    for el in elevations:
        for k in range(n):
            az = 2 * np.pi * k / n + np.deg2rad(el)
            e = np.deg2rad(el)
            eye = np.asarray(target) + distance * np.array([np.cos(e) * np.cos(az), np.cos(e) * np.sin(az), np.sin(e)])
            cams.append(Camera(f, f, (size - 1) / 2, (size - 1) / 2, look_at(eye, target), size, size))
    return cams


def blob_on_floor(seed: int = 0, n_fg: int = 60, n_bg: int = 120) -> tuple[GaussianSet, torch.Tensor]:
    """Ground-truth Gaussians (fg blob around the origin, fg = 1; floor disc at z = −0.4, fg = 0) and the fg
    labels [N] bool."""
    g = torch.Generator().manual_seed(seed)
    fg_means = torch.randn(n_fg, 3, generator=g) * torch.tensor([0.25, 0.25, 0.2])
    fg_cols = torch.rand(n_fg, 3, generator=g) * 0.6 + torch.tensor([0.4, 0.0, 0.0])
    r = torch.rand(n_bg, generator=g).sqrt() * 1.4
    a = torch.rand(n_bg, generator=g) * 2 * np.pi
    bg_means = torch.stack([r * a.cos(), r * a.sin(), torch.full_like(r, -0.4)], 1)
    bg_cols = torch.rand(n_bg, 3, generator=g) * 0.5 + torch.tensor([0.0, 0.3, 0.5])
    means = torch.cat([fg_means, bg_means])
    n = len(means)
    scales = torch.cat([torch.full((n_fg, 3), 0.08), torch.tensor([0.15, 0.15, 0.01]).expand(n_bg, 3)])
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1
    is_fg = torch.cat([torch.ones(n_fg, dtype=torch.bool), torch.zeros(n_bg, dtype=torch.bool)])
    gs = GaussianSet(means, quats, scales, torch.full((n,), 0.9), torch.cat([fg_cols, bg_cols]), is_fg.float())
    return gs, is_fg


def render_gt_views(gt: GaussianSet, cams: list[Camera], background=(0.0, 0.0, 0.0)) -> list[PrescanView]:
    """Render images, masks (rendered fg > 0.5) and depth (0 where alpha < 0.5) of ``gt``."""
    views = []
    feats = torch.cat([gt.colors, gt.fg[:, None]], 1)
    bg = torch.tensor([*background, 0.0])
    for i, c in enumerate(cams):
        out = rasterize(
            gt.means,
            gt.quats,
            gt.scales,
            gt.opacities,
            feats,
            torch.tensor(c.K, dtype=torch.float32),
            torch.tensor(c.w2c, dtype=torch.float32),
            c.width,
            c.height,
            background=bg,
        )
        img = out.features[0, ..., :3].clamp(0, 1).numpy()
        mask = (out.features[0, ..., 3] > 0.5).float().numpy()
        depth = torch.where(out.alpha[0, ..., 0] > 0.5, out.depth[0, ..., 0], 0).numpy()
        views.append(
            PrescanView(c, img.astype(np.float32), mask.astype(np.float32), depth.astype(np.float32), ("prescan", 0, i))
        )
    return views


def sphere_views(cams: list[Camera], centre, radius: float) -> list[PrescanView]:
    """Analytic masks and depth of a sphere (grey image, colour = 0.5) in each camera."""
    from drops_core.cameras import pixel_rays

    views = []
    for i, c in enumerate(cams):
        rays_c = pixel_rays(c.K, c.width, c.height)  # [H, W, 3] z = 1
        R = c.c2w[:3, :3]
        d = rays_c @ R.T
        o = c.center
        oc = o - np.asarray(centre)
        a = (d * d).sum(-1)
        b = 2 * (d @ oc)
        cc = oc @ oc - radius * radius
        disc = b * b - 4 * a * cc
        hit = disc > 0
        t = np.where(hit, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), 0.0)  # t = camera z (rays have z = 1)
        img = np.full((c.height, c.width, 3), 0.5, np.float32)
        views.append(
            PrescanView(c, img, hit.astype(np.float32), np.where(hit, t, 0).astype(np.float32), ("prescan", 0, i))
        )
    return views
