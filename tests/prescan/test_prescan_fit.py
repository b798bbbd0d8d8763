"""A short pre-scan fit on a tiny synthetic scene rendered by our own rasteriser."""

from __future__ import annotations

import numpy as np
import torch

from drops_core.pipeline.config import stage_config
from drops_core.prescan.evaluate import evaluate, psnr
from drops_core.prescan.init import initialise
from drops_core.prescan.trainer import fit
from tests.helpers.prescan_synthetic import blob_on_floor, orbit_cameras, render_gt_views


def test_fit_improves_psnr_and_separates_foreground():
    gt, is_fg = blob_on_floor()
    views = render_gt_views(gt, orbit_cameras(8, 32, elevations=(25.0, 50.0)))
    init, mode = initialise(
        views, "auto", 300, np.random.default_rng(0), plain_background=False, hull_resolution=64, hull_min_fraction=0.95
    )
    assert mode == "depth"
    before = evaluate(init, views, (0, 0, 0), "auto", "cpu")
    cfg = stage_config(
        "prescan_3dgs",
        iterations=250,
        densify_from=50,
        densify_until=200,
        densify_every=50,
        opacity_reset_every=0,
        max_gaussians=1500,
        torch_threads=1,
    )
    g, history = fit(views, init, cfg, (0, 0, 0))
    after = evaluate(g, views, (0, 0, 0), "auto", "cpu")
    assert len(history) > 0 and history[-1]["it"] == 250
    assert after["psnr"] > before["psnr"] + 8 and after["psnr"] > 25
    assert after["masked_psnr"] > before["masked_psnr"] + 5
    assert len(g) > len(init)  # densification added Gaussians
    # the rendered fg channel matches the masks, and per-Gaussian fg follows the blob / floor split
    assert after["fg_iou"] > 0.9
    # (Gaussians clearly nearer a GT blob Gaussian than a GT floor Gaussian, or the reverse)
    d_fg = torch.cdist(g.means, gt.means[is_fg]).min(1).values
    d_bg = torch.cdist(g.means, gt.means[~is_fg]).min(1).values
    visible = g.opacities > 0.2
    blob = visible & (d_fg < 0.5 * d_bg)
    floor = visible & (d_bg < 0.5 * d_fg)
    assert int(blob.sum()) > 20 and int(floor.sum()) > 20
    assert float((g.fg[blob] > 0.5).float().mean()) > 0.9
    assert float((g.fg[floor] < 0.5).float().mean()) > 0.9


def test_masked_psnr():
    a = np.zeros((4, 4, 3))
    b = a.copy()
    b[:2] = 0.1
    m = np.zeros((4, 4), bool)
    m[2:] = True
    assert psnr(a, b, m) > 100  # identical inside the mask
    assert abs(psnr(a, b) - 23.0103) < 1e-3  # MSE 0.005 over the whole image
    assert np.isnan(psnr(a, b, np.zeros((4, 4), bool)))
