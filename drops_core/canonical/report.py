"""metrics.json of stage ``canonical_refine``: held-out PSNR of each model it builds, silhouette, splat, geometry and
de-duplication figures (the measures themselves are in drops_core.canonical.metrics).

``psnr_masked`` / ``psnr_full``: the mean over the held-out pre-scan views of the PSNR over the GT mask / the whole
image (NaN without held-out views), one entry per model (:meth:`CanonicalReport.add_psnr`).
"""

from __future__ import annotations

import numpy as np
import torch

from drops_core.canonical.metrics import PSNR_ARITHMETIC, dedup_overlap, geometry_stats, overhang
from drops_core.canonical.prescan_views import PrescanViews
from drops_core.canonical.refine import GridModel, render_alpha, render_model
from drops_core.canonical.render import render
from drops_core.canonical_grids import CanonicalGrids
from drops_core.metrics.image import masked_psnr


def model_renderer(model: GridModel, background, keep: torch.Tensor | None = None):
    """cameras → [C, H, W, 3]: ``model`` rendered (only the Gaussians of ``keep`` [V, H, W] when given)."""
    return lambda cams: render_model(model, cams, background, keep)


def gaussian_set_renderer(gaussians, background: np.ndarray):
    """cameras → [C, H, W, 3]: a GaussianSet (the pre-scan 3DGS) rendered on ``background`` [3]."""
    bg = torch.from_numpy(background)
    return lambda cams: render(
        gaussians.means, gaussians.quats, gaussians.scales, gaussians.opacities, gaussians.colors, cams, background=bg
    )[0]


def held_out_psnr(render_views, prescan: PrescanViews) -> tuple[float, float]:
    """(masked, full-image) PSNR of ``render_views`` (cameras → images) averaged over the held-out views."""
    masked, full = [], []
    for i in prescan.held:
        with torch.no_grad():
            pred = render_views([prescan.cameras[i]])[0].numpy()
        masked.append(masked_psnr(pred, prescan.images[i], prescan.masks[i], **PSNR_ARITHMETIC))
        full.append(masked_psnr(pred, prescan.images[i], np.ones(prescan.masks[i].shape, bool), **PSNR_ARITHMETIC))
    if not prescan.held:
        return float("nan"), float("nan")
    return float(np.mean(masked)), float(np.mean(full))


class CanonicalReport:
    """The metrics.json dict, filled in the order the stage computes its figures (``metrics``)."""

    def __init__(self, prescan: PrescanViews):
        self.prescan = prescan
        self.metrics = {
            "held_out_views": prescan.held,
            "num_train_views": len(prescan.train),
            "psnr_masked": {},
            "psnr_full": {},
        }

    def add_psnr(self, name: str, render_views) -> float:
        """Store the held-out PSNR of ``render_views`` as ``psnr_masked[name]`` / ``psnr_full[name]``; returns
        the masked one."""
        masked, full = held_out_psnr(render_views, self.prescan)
        self.metrics["psnr_masked"][name], self.metrics["psnr_full"][name] = masked, full
        return masked


@torch.no_grad()
def silhouette_figures(prescan_3dgs, model: GridModel, keep: torch.Tensor, prescan: PrescanViews) -> dict:
    """``overhang`` (alpha > 0.5 outside the GT mask, per mask area) of the pre-scan 3DGS and of ``model`` with the
    de-duplication set ``keep``, and ``mask_alpha`` (the model's mean alpha on the GT mask), over the held-out views
    (NaN without any)."""
    held, masks = prescan.held, prescan.masks
    if not held:
        return {"overhang": {"prescan_3dgs": float("nan"), "grids_after": float("nan")}, "mask_alpha": float("nan")}
    gs = prescan_3dgs
    prescan_alpha = [
        render(gs.means, gs.quats, gs.scales, gs.opacities, gs.colors, [prescan.cameras[i]])[2][0, ..., 0].numpy()
        for i in held
    ]
    grid_alpha = [render_alpha(model, [prescan.cameras[i]], keep)[0].numpy() for i in held]
    overhang_3dgs = [overhang(prescan_alpha[k], masks[i]) for k, i in enumerate(held)]
    overhang_grids = [overhang(grid_alpha[k], masks[i]) for k, i in enumerate(held)]
    return {
        "overhang": {"prescan_3dgs": float(np.mean(overhang_3dgs)), "grids_after": float(np.mean(overhang_grids))},
        "mask_alpha": float(np.mean([grid_alpha[k][masks[i]].mean() for k, i in enumerate(held)])),
    }


@torch.no_grad()
def refined_splat_figures(model: GridModel) -> dict:
    """The refined splats over the mask: median scale as a multiple of the pixel footprint D / f, median opacity and
    the fraction of opacities below 0.5."""
    keep = model.mask
    footprint = model.depth()[keep] / model.focal[:, None, None].expand_as(keep)[keep]
    return {
        "median": float((model.scales()[keep] / footprint).median()),
        "opacity_median": float(model.opacities()[keep].median()),
        "opacity_below_0.5": float((model.opacities()[keep] < 0.5).float().mean()),
    }


def geometry_figures(
    initial: CanonicalGrids, refined: CanonicalGrids, surface: np.ndarray | None, diagonal: float
) -> dict:
    """``geometry_before`` / ``geometry_after``: the grid centres of the stereo and the refined depth against the
    GT surface samples (empty without any)."""
    if surface is None:
        return {}
    return {
        "geometry_before": geometry_stats(initial.flat_positions().numpy(), surface, diagonal),
        "geometry_after": geometry_stats(refined.flat_positions().numpy(), surface, diagonal),
    }


def dedup_figures(grids: CanonicalGrids, view_masks: np.ndarray, depth: np.ndarray, cams, surface, diagonal) -> dict:
    """Per de-duplication set of ``grids``: Gaussians kept, their overlap across views (within a pixel footprint
    depth / f) and, with GT ``surface`` samples, their coverage; the overlap of all ``view_masks`` pixels without
    de-duplication; the worst overlap and coverage over the sets."""
    f = np.array([c.fx for c in cams])
    view_id = np.broadcast_to(np.arange(len(cams))[:, None, None], view_masks.shape)
    footprint = depth / f[:, None, None]
    positions = grids.positions.numpy()
    per_set = []
    for s in range(grids.dedup_masks.shape[0]):
        keep = (grids.dedup_masks[s] & grids.mask).numpy()
        entry = {
            "start": s,
            "kept": int(keep.sum()),
            "overlap": dedup_overlap(positions[keep], view_id[keep], footprint[keep]),
        }
        if surface is not None:
            entry["coverage"] = geometry_stats(positions[keep], surface, diagonal)["coverage"]
        per_set.append(entry)
    return {
        "sets": per_set,
        "all_gaussians": int(grids.mask.sum()),
        "overlap_without_dedup": dedup_overlap(positions[view_masks], view_id[view_masks], footprint[view_masks]),
        "max_overlap": max(e["overlap"] for e in per_set),
        "min_coverage": min((e.get("coverage", np.nan) for e in per_set), default=None),
    }
