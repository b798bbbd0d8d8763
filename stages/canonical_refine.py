"""Stage ``canonical_refine``: the canonical grid model (paper Sec. 3.1 "Canonical Refinement" and Appendix
"Deduplication Masks").

Needs ``virtual_stereo`` (views, colour, mask, depth, features), ``prescan_3dgs`` (gaussians.parquet for the
baseline PSNR, holdout.json: indices into the sorted pre-scan list) and ``cameras`` (pre-scan poses, the frame the
3DGS was fitted in). Images and GT masks/depth come from the scene's ``prescan`` split, sorted by (frame, view);
held-out views are never optimised on. The geometry figures use the scene's GT depth (when it has any) with the
scene cameras. Writes the canonical artifact (drops_core.canonical.grids:
views.parquet, grid_XX.exr, features_XX.exr, dedup_XX.exr), ``metrics.json``, ``canonical.ply`` (dedup set 0
applied; published to outputs/<scene>/) and ``grids.png``.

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
import time

import numpy as np
import torch

from drops_core.cameras import backproject_depth
from drops_core.canonical.colors import solve_colors
from drops_core.canonical.dedup import dedup_masks, view_tau
from drops_core.canonical.grids import grids_from_depth, load_virtual_views, save_canonical, to_gaussian_set
from drops_core.canonical.metrics import dedup_overlap, geometry_stats, masked_psnr, overhang
from drops_core.canonical.preview import contact_sheet
from drops_core.canonical.refine import GridModel, RefineConfig, refine, render_alpha, render_model
from drops_core.canonical.render import render
from drops_core.gaussians import GaussianSet
from drops_core.io import write_png
from drops_core.formats.cameras import read_cameras


def read_holdout(folder, num_prescan: int) -> list[int]:
    """Held-out indices into the sorted pre-scan list: holdout.json (a list, or a dict with one list value);
    every 10th view when the file is absent."""
    p = folder / "holdout.json"
    if not p.is_file():
        return list(range(0, num_prescan, 10))
    h = json.loads(p.read_text())
    if isinstance(h, dict):
        h = next(v for k, v in h.items() if isinstance(v, list) and k in ("holdout", "indices", "views", "heldout"))
    return sorted(int(i) for i in h)


def run(ctx):
    p = ctx.params
    torch.set_num_threads(int(p.get("torch_threads", 1)) or torch.get_num_threads())  # 1: no spin-wait on shared cores
    torch.manual_seed(0)
    vs = ctx.input("virtual_stereo")
    cams, baseline, colors, masks, depths, feats = load_virtual_views(vs)
    diag = float(json.loads((vs / "bbox.json").read_text())["diagonal"])
    if feats is None:
        ctx.log.info("canonical_refine: no DINO features (virtual_stereo has none): feature weights w_ij = 1")

    # -- pre-scan views: training / held-out -----------------------------------------------------------------------
    pre = ctx.scene.split("prescan")
    held = [i for i in read_holdout(ctx.input("prescan_3dgs"), len(pre)) if 0 <= i < len(pre)]
    train = [i for i in range(len(pre)) if i not in set(held)] or list(range(len(pre)))
    bg = np.asarray(ctx.scene.background if ctx.scene.background is not None else (0.0, 0.0, 0.0), np.float32)
    images, gt_masks = [], []
    for v in pre:
        img = v.load_image_float()
        m = v.load_mask()
        if ctx.scene.background is None and m is not None:       # no plain backdrop: compare on black
            img = np.where(m[..., None], img, bg)
        images.append(img)
        gt_masks.append(m if m is not None else np.ones(img.shape[:2], bool))
    images, gt_masks = np.stack(images), np.stack(gt_masks)
    cams_up = read_cameras(ctx.input("cameras"))                  # the frame the pre-scan 3DGS was fitted in
    pcams = [cams_up.get((v.split, v.frame, v.view), v.camera) for v in pre]

    metrics = {"held_out_views": held, "num_train_views": len(train), "psnr_masked": {}, "psnr_full": {}}

    def psnr_of(render_fn, name=None):
        """Held-out masked PSNR (also stored as ``psnr_masked[name]``, with the full-image one in ``psnr_full``)."""
        pm_, pf_ = [], []
        for i in held:
            with torch.no_grad():
                pred = render_fn([pcams[i]])[0].numpy()
            pm_.append(masked_psnr(pred, images[i], gt_masks[i]))
            pf_.append(masked_psnr(pred, images[i], np.ones(gt_masks[i].shape, bool)))
        m_, f_ = (float(np.mean(pm_)), float(np.mean(pf_))) if held else (float("nan"), float("nan"))
        if name is not None:
            metrics["psnr_masked"][name], metrics["psnr_full"][name] = m_, f_
        return m_

    gs = GaussianSet.load(ctx.input("prescan_3dgs") / "gaussians.parquet")
    bgt = torch.from_numpy(bg)
    psnr_of(lambda c: render(gs.means, gs.quats, gs.scales, gs.opacities, gs.colors, c, background=bgt)[0],
            "prescan_3dgs")

    # -- de-duplication masks of the initial (stereo) depth: refinement renders the model as it is used --------
    tau = float(p["dedup_depth_tau"])
    tau_px = None if p.get("dedup_depth_tau_px") is None else float(p["dedup_depth_tau_px"])

    def dedup_of(depth, scales=None):
        g = grids_from_depth(depth, masks, colors, cams, scales=scales)
        return dedup_masks(g.positions, g.scales, g.mask, torch.as_tensor(depth), cams,
                           float(p["dedup_transmittance"]), tau, depth_tau_px=tau_px,
                           depth_test=p.get("dedup_depth_test", "band"))

    dd_init = dedup_of(depths)

    # -- refinement ------------------------------------------------------------------------------------------------
    lr_scale, lr_opacity = float(p.get("lr_scale", 0.0)), float(p.get("lr_opacity", 0.0))
    model = GridModel(depths, colors, masks, cams, learn_scale=lr_scale > 0, learn_opacity=lr_opacity > 0,
                      scale_range=tuple(p.get("scale_range", (0.5, 1.5))), opacity_border=p.get("opacity_border"))
    pm = metrics["psnr_masked"]
    psnr_of(lambda c: render_model(model, c, bg, dd_init[0]), "grids_before")           # as exported: dedup set 0
    psnr_of(lambda c: render_model(model, c, bg), "grids_before_all")
    use_dd = p.get("refine_dedup", True)
    train_cams = [pcams[i] for i in train]
    ls_w = p.get("ls_weights", "mask")
    if ls_w not in ("mask", "all"):
        raise ValueError(f"canonical_refine.ls_weights must be 'mask' or 'all', got {ls_w!r}")
    ls_weights = gt_masks[train] if ls_w == "mask" else None
    t0 = time.time()
    if int(p.get("ls_iterations", 0)) > 0:
        metrics["ls_init"] = solve_colors(model, train_cams, images[train], bg, dd_init if use_dd else None,
                                          ls_weights, int(p["ls_iterations"]), log=ctx.log)
        psnr_of(lambda c: render_model(model, c, bg, dd_init[0]), "grids_ls_init")
    cfg = RefineConfig(iterations=int(p["iterations"]), batch_views=int(p["batch_views"]),
                       lr_depth=float(p["lr_depth"]), lr_color=float(p["lr_color"]),
                       ssim_weight=float(p["ssim_weight"]), tv_weight=float(p["tv_weight"]),
                       lr_final_factor=float(p.get("lr_final_factor", 0.05)), lr_scale=lr_scale,
                       lr_opacity=lr_opacity)
    hist = refine(model, train_cams, images[train], bg, cfg, progress=ctx.progress, log=ctx.log,
                  dedup=dd_init if use_dd else None)
    metrics["loss_first_last"] = [hist[0], hist[-1]] if hist else []

    with torch.no_grad():
        depth_ref, color_ref = model.depth().numpy(), model.colors().numpy()
        refined = {"scales": model.scales() if model.learn_scale else None,
                   "opacities": model.opacities() if model.learn_opacity else None}
    grids = grids_from_depth(depth_ref, model.mask.numpy(), color_ref, cams, feats, **refined)

    # -- de-duplication masks of the refined depth (the artifact's masks match its grids) ---------------------------
    dd = dedup_of(depth_ref, refined["scales"])          # the splat sizes the model renders with
    if int(p.get("ls_final_iterations", 0)) > 0:
        metrics["ls_final"] = solve_colors(model, train_cams, images[train], bg, dd if use_dd else None,
                                           ls_weights, int(p["ls_final_iterations"]), log=ctx.log)
        with torch.no_grad():
            color_ref = model.colors().numpy()
        grids = grids_from_depth(depth_ref, model.mask.numpy(), color_ref, cams, feats, **refined)
    metrics["refine_seconds"] = time.time() - t0                    # colour solves + photometric refinement
    grids.dedup_masks = dd
    psnr_of(lambda c: render_model(model, c, bg, dd[0]), "grids_after")                 # as exported
    psnr_of(lambda c: render_model(model, c, bg), "grids_after_all")
    with torch.no_grad():
        metrics["overhang"] = {
            "prescan_3dgs": float(np.mean([overhang(render(gs.means, gs.quats, gs.scales, gs.opacities, gs.colors,
                                                           [pcams[i]])[2][0, ..., 0].numpy(), gt_masks[i])
                                           for i in held])) if held else float("nan"),
            "grids_after": float(np.mean([overhang(render_alpha(model, [pcams[i]], dd[0])[0].numpy(), gt_masks[i])
                                          for i in held])) if held else float("nan")}
        metrics["mask_alpha"] = float(np.mean([render_alpha(model, [pcams[i]], dd[0])[0].numpy()[gt_masks[i]].mean()
                                               for i in held])) if held else float("nan")
        if model.learn_scale or model.learn_opacity:
            keep = model.mask
            metrics["refined_scale_factor"] = {
                "median": float((model.scales()[keep] / (model.depth()[keep] / model.focal[:, None, None]
                                 .expand_as(keep)[keep])).median()),
                "opacity_median": float(model.opacities()[keep].median()),
                "opacity_below_0.5": float((model.opacities()[keep] < 0.5).float().mean())}
    if held and int(p.get("oracle_iterations", 10)) > 0:     # ceiling: colours fitted on the held-out views
        oracle = GridModel(depth_ref, color_ref, model.mask.numpy(), cams, model.learn_scale, model.learn_opacity,
                           tuple(p.get("scale_range", (0.5, 1.5))), model.log_scale.detach(),
                           model.opacities().detach())
        solve_colors(oracle, [pcams[i] for i in held], images[held], bg, dd[:1],
                     gt_masks[held] if ls_w == "mask" else None, int(p.get("oracle_iterations", 10)))
        psnr_of(lambda c: render_model(oracle, c, bg, dd[0]), "grids_after_oracle")
    metrics["dedup_depth_tau_rel"] = [view_tau(c, tau, tau_px) for c in cams]

    # -- geometry / dedup figures ----------------------------------------------------------------------------------
    f = np.array([c.fx for c in cams])
    view_id = np.broadcast_to(np.arange(len(cams))[:, None, None], masks.shape)
    footprint = depth_ref / f[:, None, None]
    gt_pts = [backproject_depth(v.load_depth(), v.camera.K, v.camera.w2c, v.load_mask())[0]
              for v in pre if v.depth is not None]
    init = grids_from_depth(depths, masks, colors, cams)
    if gt_pts:
        gt = np.concatenate(gt_pts)
        metrics["geometry_before"] = geometry_stats(init.flat_positions().numpy(), gt, diag)
        metrics["geometry_after"] = geometry_stats(grids.flat_positions().numpy(), gt, diag)
    per_set = []
    for s in range(dd.shape[0]):
        keep = (dd[s] & grids.mask).numpy()
        e = {"start": s, "kept": int(keep.sum()),
             "overlap": dedup_overlap(grids.positions.numpy()[keep], view_id[keep], footprint[keep])}
        if gt_pts:
            e["coverage"] = geometry_stats(grids.positions.numpy()[keep], gt, diag)["coverage"]
        per_set.append(e)
    metrics["dedup"] = {"sets": per_set, "all_gaussians": int(grids.mask.sum()),
                        "overlap_without_dedup": dedup_overlap(grids.positions.numpy()[masks], view_id[masks],
                                                               footprint[masks]),
                        "max_overlap": max(e["overlap"] for e in per_set),
                        "min_coverage": min((e.get("coverage", np.nan) for e in per_set), default=None)}
    metrics["diagonal"] = diag

    # -- write -----------------------------------------------------------------------------------------------------
    save_canonical(ctx.out, grids, cams, baseline)
    to_gaussian_set(grids, dd[0]).save_ply(ctx.out / "canonical.ply")
    write_png(ctx.out / "grids.png", contact_sheet(color_ref, grids.mask.numpy(), depth_ref))
    (ctx.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    ctx.log.info("canonical_refine: held-out masked PSNR (dedup set 0) 3DGS %.2f, grids before %.2f, after %.2f dB; "
                 "dedup max overlap %.3f", pm["prescan_3dgs"], pm["grids_before"], pm["grids_after"],
                 metrics["dedup"]["max_overlap"])
    ctx.record(provider=ctx.input_info("virtual_stereo").get("provider", "?"), gaussians=int(grids.mask.sum()),
               psnr_after=pm["grids_after"], psnr_before=pm["grids_before"], dedup_sets=int(dd.shape[0]),
               cameras_from="cameras stage")
