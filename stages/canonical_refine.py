"""Stage ``canonical_refine``: the canonical grid model (paper Sec. 3.1 "Canonical Refinement" and Appendix
"Deduplication Masks").

Needs ``virtual_stereo`` (views, colour, mask, depth, features), ``prescan_3dgs`` (gaussians.parquet for the
baseline PSNR, holdout.json: indices into the sorted pre-scan list) and ``cameras`` (pre-scan poses, the frame the
3DGS was fitted in). Images and GT masks/depth come from the scene's ``prescan`` split, sorted by (frame, view);
held-out views are never optimised on. The geometry figures use the scene's GT depth (when it has any) with the
scene cameras. Writes the canonical artifact (drops_core.formats.grids:
views.parquet, grid_XX.exr, features_XX.exr, dedup_XX.exr), ``metrics.json``, ``canonical.ply`` (dedup set 0
applied; published to outputs/<scene>/) and ``grids.png``. The steps are in drops_core.canonical.steps (the fit)
and drops_core.canonical.report (metrics.json).

De-duplication: the masks are built from the initial (stereo) depth before refinement; with ``refine_dedup``
(default) each refinement iteration renders only the Gaussians of one randomly drawn set, the way the DMP fit uses
the grids; the artifact's masks are recomputed from the refined depth. metrics.json ``psnr_masked``:
``grids_before`` / ``grids_after`` render dedup set 0 (the model as exported), ``*_all`` every grid Gaussian;
``psnr_full`` the same over whole images (background included).

Colours (drops_core.canonical.colors): with ``ls_iterations`` > 0 the colours are first set to their least-squares
optimum on the training views (conjugate gradients, geometry fixed, each view rendered with one dedup set), then the
photometric refinement runs; with ``ls_final_iterations`` > 0 they are solved again for the final masks (the
refined depth changes which Gaussians each set keeps). ``ls_weights``: ``mask`` (pre-scan mask pixels only: the
silhouette overhang of the grid Gaussians is not a colour error) or ``all``. ``psnr_masked.grids_after_oracle``:
the exported model with colours least-squares fitted on the *held-out* views themselves: no colour refinement can
beat it with this geometry (a ceiling, not a result).
"""

from __future__ import annotations

import json

import torch

from drops_core.canonical.dedup import view_tau
from drops_core.canonical.grids import to_gaussian_set
from drops_core.canonical.prescan_views import load_prescan_views, scene_surface_points
from drops_core.canonical.preview import contact_sheet
from drops_core.canonical.report import (
    CanonicalReport,
    dedup_figures,
    gaussian_set_renderer,
    geometry_figures,
    model_renderer,
    refined_splat_figures,
    silhouette_figures,
)
from drops_core.canonical.steps import StereoViews, fit_canonical_grids, oracle_model
from drops_core.formats.bbox import read_bbox
from drops_core.formats.cameras import read_cameras
from drops_core.formats.grids import save_canonical
from drops_core.formats.holdout import read_holdout
from drops_core.formats.views import load_virtual_views
from drops_core.gaussians import GaussianSet
from drops_core.io import write_png
from drops_core.params.canonical_refine import Params


def run(ctx):
    cfg: Params = ctx.config
    torch.set_num_threads(cfg.torch_threads or torch.get_num_threads())  # 1: no spin-wait on shared cores
    torch.manual_seed(0)
    vs = ctx.input("virtual_stereo")
    cams, baseline, colors, masks, depths, feats = load_virtual_views(vs)
    diag = read_bbox(vs).box.diagonal
    if feats is None:
        ctx.log.info("canonical_refine: no DINO features (virtual_stereo has none): feature weights w_ij = 1")
    pre, prescan, held = _prescan_views(ctx)
    report = CanonicalReport(prescan)
    prescan_3dgs = GaussianSet.load(ctx.input("prescan_3dgs") / "gaussians.parquet")
    report.add_psnr("prescan_3dgs", gaussian_set_renderer(prescan_3dgs, prescan.background))

    # -- refinement, de-duplication masks, colours ----------------------------------------------------------------
    fit = fit_canonical_grids(
        StereoViews(cams, colors, masks, depths, feats), prescan, cfg, report, progress=ctx.progress, log=ctx.log
    )
    grids, dedup = fit.grids, fit.grids.dedup_masks
    report.metrics.update(silhouette_figures(prescan_3dgs, fit.model, dedup[0], prescan))
    if fit.model.learn_scale or fit.model.learn_opacity:
        report.metrics["refined_scale_factor"] = refined_splat_figures(fit.model)
    if held and cfg.oracle_iterations > 0:
        report.add_psnr(
            "grids_after_oracle", model_renderer(oracle_model(fit, cams, prescan, cfg), prescan.background, dedup[0])
        )
    report.metrics["dedup_depth_tau_rel"] = [view_tau(c, cfg.dedup_depth_tau, cfg.dedup_depth_tau_px) for c in cams]

    # -- geometry / dedup figures ----------------------------------------------------------------------------------
    surface = scene_surface_points(pre)
    report.metrics.update(geometry_figures(fit.initial, grids, surface, diag))
    report.metrics["dedup"] = dedup_figures(grids, masks, fit.depth, cams, surface, diag)
    report.metrics["diagonal"] = diag
    _write_artifact(ctx, fit, cams, baseline, report)


def _prescan_views(ctx):
    """The scene's pre-scan views, split into training / held-out views (prescan_3dgs's holdout.json): (the views,
    their PrescanViews, the held-out indices)."""
    pre = ctx.scene.split("prescan")
    held = [i for i in read_holdout(ctx.input("prescan_3dgs"), len(pre)) if 0 <= i < len(pre)]
    train = [i for i in range(len(pre)) if i not in set(held)] or list(range(len(pre)))
    prescan = load_prescan_views(pre, read_cameras(ctx.input("cameras")), ctx.scene.background, train, held)
    return pre, prescan, held


def _write_artifact(ctx, fit, cams, baseline: float, report) -> None:
    """The canonical artifact, canonical.ply (dedup set 0), grids.png and metrics.json; one log line and the
    manifest record."""
    grids, dedup = fit.grids, fit.grids.dedup_masks
    save_canonical(ctx.out, grids, cams, baseline)
    to_gaussian_set(grids, dedup[0]).save_ply(ctx.out / "canonical.ply")
    write_png(ctx.out / "grids.png", contact_sheet(fit.colors, grids.mask.numpy(), fit.depth))
    (ctx.out / "metrics.json").write_text(json.dumps(report.metrics, indent=2) + "\n")
    pm = report.metrics["psnr_masked"]
    ctx.log.info(
        "canonical_refine: held-out masked PSNR (dedup set 0) 3DGS %.2f, grids before %.2f, after %.2f dB; "
        "dedup max overlap %.3f",
        pm["prescan_3dgs"],
        pm["grids_before"],
        pm["grids_after"],
        report.metrics["dedup"]["max_overlap"],
    )
    ctx.record(
        provider=ctx.input_info("virtual_stereo").get("provider", "?"),
        gaussians=int(grids.mask.sum()),
        psnr_after=pm["grids_after"],
        psnr_before=pm["grids_before"],
        dedup_sets=int(dedup.shape[0]),
        cameras_from="cameras stage",
    )
