"""The fit of stage ``canonical_refine`` as named steps (stages/canonical_refine.py runs them; the method is in
drops_core.canonical.refine, .colors and .dedup).

1. The grids of the stereo depth and their de-duplication masks (:func:`dedup_sets`).
2. Optionally (``ls_iterations``) least-squares colours on the training views, then the photometric refinement
   (:func:`refine_on_training_views`; with ``refine_dedup`` both render one de-duplication set per view batch).
3. The grids of the refined depth, their de-duplication masks (the artifact's masks match its grids) and
   optionally (``ls_final_iterations``) least-squares colours for them (:func:`refined_grids`).

Held-out PSNRs are recorded in the report on the way (:func:`fit_canonical_grids`). :func:`oracle_model` is the
exported model with colours fitted on the held-out views themselves: a ceiling, not a result.
"""

from __future__ import annotations

import dataclasses
import time
from dataclasses import dataclass

import numpy as np
import torch

from drops_core.cameras import Camera
from drops_core.canonical.colors import solve_colors
from drops_core.canonical.dedup import dedup_masks
from drops_core.canonical.grids import grids_from_depth
from drops_core.canonical.prescan_views import PrescanViews
from drops_core.canonical.refine import GridModel, refine
from drops_core.canonical.report import CanonicalReport, model_renderer
from drops_core.canonical_grids import CanonicalGrids
from drops_core.params.canonical_refine import Params

LS_WEIGHTS = ("mask", "all")


@dataclass
class StereoViews:
    """The virtual stereo views the grids start from: cameras, colours [V, H, W, 3], masks [V, H, W] bool, depths
    [V, H, W] (camera z, metres, 0 = none) and DINO features [V, H, W, F] (None: feature weights 1)."""

    cameras: list[Camera]
    colors: np.ndarray
    masks: np.ndarray
    depths: np.ndarray
    features: np.ndarray | None


@dataclass
class CanonicalFit:
    """The refined ``model``; the ``initial`` grids (stereo depth) and the refined ``grids`` (final colours, the
    de-duplication sets of the refined depth); the refined ``depth`` [V, H, W] and ``colors`` [V, H, W, 3]."""

    model: GridModel
    initial: CanonicalGrids
    grids: CanonicalGrids
    depth: np.ndarray
    colors: np.ndarray


def color_weights(masks: np.ndarray, ls_weights: str) -> np.ndarray | None:
    """Per-pixel weights of the colour solves: the GT ``masks`` (``mask``) or None = every pixel (``all``)."""
    if ls_weights not in LS_WEIGHTS:
        raise ValueError(f"canonical_refine.ls_weights must be 'mask' or 'all', got {ls_weights!r}")
    return masks if ls_weights == "mask" else None


def dedup_sets(grids: CanonicalGrids, depth: np.ndarray, cams: list[Camera], cfg: Params) -> torch.Tensor:
    """[S, V, H, W] bool de-duplication masks of ``grids`` (``depth`` [V, H, W] their camera z)."""
    return dedup_masks(
        grids.positions,
        grids.scales,
        grids.mask,
        torch.as_tensor(depth),
        cams,
        cfg.dedup_transmittance,
        cfg.dedup_depth_tau,
        depth_tau_px=cfg.dedup_depth_tau_px,
        depth_test=cfg.dedup_depth_test,
    )


def grid_model(views: StereoViews, cfg: Params) -> GridModel:
    """The differentiable grids of the stereo depth, with free scale / opacity where their learning rate is > 0."""
    return GridModel(
        views.depths,
        views.colors,
        views.masks,
        views.cameras,
        learn_scale=cfg.lr_scale > 0,
        learn_opacity=cfg.lr_opacity > 0,
        scale_range=tuple(cfg.scale_range),
        opacity_border=cfg.opacity_border,
    )


def solve_training_colors(
    model: GridModel, prescan: PrescanViews, keep_sets, weights, iterations: int, log=None
) -> dict:
    """Least-squares colours of ``model`` on the training views (:func:`~drops_core.canonical.colors.solve_colors`)."""
    return solve_colors(
        model,
        prescan.train_cameras,
        prescan.images[prescan.train],
        prescan.background,
        keep_sets,
        weights,
        iterations=iterations,
        log=log,
    )


def refine_on_training_views(
    model: GridModel,
    initial_sets: torch.Tensor,
    weights,
    prescan: PrescanViews,
    cfg: Params,
    report: CanonicalReport,
    progress=None,
    log=None,
) -> None:
    """Step 2: the optional first colour solve (``ls_init``, PSNR ``grids_ls_init``) and the photometric
    refinement (``loss_first_last``), rendering the ``initial_sets`` when ``refine_dedup``."""
    keep_sets = initial_sets if cfg.refine_dedup else None
    if cfg.ls_iterations > 0:
        report.metrics["ls_init"] = solve_training_colors(model, prescan, keep_sets, weights, cfg.ls_iterations, log)
        report.add_psnr("grids_ls_init", model_renderer(model, prescan.background, initial_sets[0]))
    history = refine(
        model,
        prescan.train_cameras,
        prescan.images[prescan.train],
        prescan.background,
        cfg,
        progress=progress,
        log=log,
        dedup=keep_sets,
    )
    report.metrics["loss_first_last"] = [history[0], history[-1]] if history else []


def refined_grids(
    model: GridModel, views: StereoViews, weights, prescan: PrescanViews, cfg: Params, report: CanonicalReport, log=None
) -> tuple[CanonicalGrids, np.ndarray, np.ndarray]:
    """Step 3: (grids, depth [V, H, W], colours [V, H, W, 3]) of the refined model, with the de-duplication sets of
    the refined depth (the splat sizes the model renders with) and, with ``ls_final_iterations``, colours solved
    again for them (``ls_final``)."""
    with torch.no_grad():
        depth = model.depth().numpy()
        splats = {
            "scales": model.scales() if model.learn_scale else None,
            "opacities": model.opacities() if model.learn_opacity else None,
        }
    geometry = grids_from_depth(depth, model.mask.numpy(), None, views.cameras, views.features, **splats)
    sets = dedup_sets(geometry, depth, views.cameras, cfg)
    if cfg.ls_final_iterations > 0:
        report.metrics["ls_final"] = solve_training_colors(
            model, prescan, sets if cfg.refine_dedup else None, weights, cfg.ls_final_iterations, log
        )
    with torch.no_grad():
        colors = model.colors().numpy()
    grids = dataclasses.replace(geometry, colors=torch.as_tensor(colors).float(), dedup_masks=sets)
    return grids, depth, colors


def fit_canonical_grids(
    views: StereoViews, prescan: PrescanViews, cfg: Params, report: CanonicalReport, progress=None, log=None
) -> CanonicalFit:
    """Steps 1–3 (module docstring). Records the held-out PSNR of the model before (``grids_before``) and after
    (``grids_after``) with de-duplication set 0 (as exported) and with every Gaussian (``*_all``), and
    ``refine_seconds`` (colour solves + photometric refinement)."""
    weights = color_weights(prescan.masks[prescan.train], cfg.ls_weights)
    initial = grids_from_depth(views.depths, views.masks, views.colors, views.cameras)
    initial_sets = dedup_sets(initial, views.depths, views.cameras, cfg)
    model = grid_model(views, cfg)
    report.add_psnr("grids_before", model_renderer(model, prescan.background, initial_sets[0]))
    report.add_psnr("grids_before_all", model_renderer(model, prescan.background))
    t0 = time.time()
    refine_on_training_views(model, initial_sets, weights, prescan, cfg, report, progress, log)
    grids, depth, colors = refined_grids(model, views, weights, prescan, cfg, report, log)
    report.metrics["refine_seconds"] = time.time() - t0
    report.add_psnr("grids_after", model_renderer(model, prescan.background, grids.dedup_masks[0]))
    report.add_psnr("grids_after_all", model_renderer(model, prescan.background))
    return CanonicalFit(model, initial, grids, depth, colors)


def oracle_model(fit: CanonicalFit, cams: list[Camera], prescan: PrescanViews, cfg: Params) -> GridModel:
    """A copy of the refined model (geometry, scales, opacities) with colours least-squares fitted on the held-out
    views with de-duplication set 0 (``oracle_iterations`` CG steps): no colour refinement beats it with this
    geometry."""
    model = fit.model
    oracle = GridModel(
        fit.depth,
        fit.colors,
        model.mask.numpy(),
        cams,
        model.learn_scale,
        model.learn_opacity,
        tuple(cfg.scale_range),
        model.log_scale.detach(),
        model.opacities().detach(),
    )
    solve_colors(
        oracle,
        prescan.held_cameras,
        prescan.images[prescan.held],
        prescan.background,
        fit.grids.dedup_masks[:1],
        color_weights(prescan.masks[prescan.held], cfg.ls_weights),
        iterations=cfg.oracle_iterations,
    )
    return oracle
