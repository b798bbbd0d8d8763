"""Stage ``prescan_3dgs``: a 3D Gaussian Splatting fit of the pre-scan views with a distilled per-Gaussian
foreground probability m_i (paper Sec. 3.1; library: drops_core/prescan/).

Needs ``cameras`` (poses) and ``masks`` (pre-scan masks); images and pre-scan depth come from the scene rows.
Every ``holdout_every``-th view of the sorted pre-scan list (indices 0, 10, 20, …) is evaluation only.
Artifact: ``gaussians.parquet`` (GaussianSet), ``prescan_3dgs.ply`` (standard 3DGS layout), ``metrics.json``
(held-out masked PSNR, train PSNR, N, fg fraction, …), ``holdout.json`` ({every, indices, keys}),
``history.parquet`` (loss curve) and ``preview.png`` (held-out GT | render | rendered fg).

``provider: ply`` with ``path``: no fit; a user's trained 3DGS PLY (INRIA layout, any SH degree; the DC colour is
kept) is the model, its foreground probability projected from the pre-scan masks
(:mod:`drops_core.prescan.from_ply`), evaluated on the same held-out views.
"""

from __future__ import annotations

import json
import time

import numpy as np

from drops_core.errors import InputError
from drops_core.io import write_png, write_table
from drops_core.prescan.densify import DensifyConfig
from drops_core.prescan.evaluate import evaluate, preview_sheet
from drops_core.prescan.init import initialise
from drops_core.prescan.trainer import TrainConfig, fit
from drops_core.prescan.views import PrescanView, camera_extent, split_holdout
from drops_core.formats.cameras import read_cameras
from drops_core.formats.masks import read_masks


def load_views(ctx) -> list[PrescanView]:
    """Pre-scan views sorted by (frame, view): cameras and masks from the upstream artifacts, image and depth from
    the scene. Rows the cameras stage did not register are skipped (with a warning)."""
    cams = read_cameras(ctx.input("cameras"))
    masks = read_masks(ctx.input("masks"), "prescan")
    views, skipped = [], []
    for v in sorted(ctx.scene.split("prescan"), key=lambda v: (v.frame, v.view)):
        key = ("prescan", v.frame, v.view)
        if key not in cams:
            skipped.append(key)
            continue
        if key not in masks:
            raise InputError(f"prescan_3dgs: the masks artifact has no mask for pre-scan row {key}; re-run masks "
                             f"with splits including 'prescan'")
        views.append(PrescanView(cams[key], v.load_image_float(), masks[key].astype(np.float32), v.load_depth(), key))
    if skipped:
        ctx.log.warning("prescan_3dgs: %d pre-scan rows have no camera (not registered), skipped", len(skipped))
    if len(views) < 2:
        raise InputError(f"prescan_3dgs needs at least 2 pre-scan views with cameras and masks, got {len(views)}")
    return views


def configs(p: dict) -> TrainConfig:
    d = DensifyConfig(grad_threshold=float(p["grad_threshold"]), percent_dense=float(p["percent_dense"]),
                      min_opacity=float(p["min_opacity"]), max_world_scale=float(p["max_world_scale"]),
                      max_screen_fraction=float(p["max_screen_fraction"]), max_gaussians=int(p["max_gaussians"]))
    keys = ("iterations", "batch_size", "densify_from", "densify_until", "densify_every", "opacity_reset_every",
            "seed", "torch_threads")
    fl = ("lr_means", "lr_means_final", "lr_scales", "lr_quats", "lr_opacity", "lr_colors", "lr_fg",
          "ssim_weight", "fg_weight")
    return TrainConfig(**{k: int(p[k]) for k in keys}, **{k: float(p[k]) for k in fl}, densify=d,
                       backend=str(p.get("backend", "auto")))


def run_ply(ctx, views, train, held, held_idx, bg) -> None:
    """``provider: ply``: the user's PLY (times the scene's recorded scale), fg from the masks, evaluated."""
    from drops_core.prescan.from_ply import gaussians_from_ply

    p, t0 = ctx.params, time.time()
    if not p.get("path"):
        raise InputError("prescan_3dgs.provider=ply needs the PLY: --set prescan_3dgs.path=/path/point_cloud.ply")
    scale = float((ctx.scene.meta.get("generator") or {}).get("scale") or 1.0)
    g, degree = gaussians_from_ply(p["path"], [v.camera for v in views], [v.mask for v in views], scale)
    note = None
    if degree > 0:
        note = f"SH degree {degree} in the PLY: the DC colour is used, bands 1..{degree} are dropped"
        ctx.log.warning("prescan_3dgs: %s (drops' Gaussians are view-independent)", note)
    ev_held, ev_train = (evaluate(g, vs, bg, str(p.get("backend", "auto")), ctx.device) for vs in (held, train))
    fg = g.fg > 0.5
    metrics = {"provider": "ply", "path": str(p["path"]), "sh_degree_source": degree, "note": note,
               "scale": scale, "heldout_masked_psnr": ev_held["masked_psnr"], "heldout_psnr": ev_held["psnr"],
               "heldout_fg_iou": ev_held["fg_iou"], "train_masked_psnr": ev_train["masked_psnr"],
               "train_psnr": ev_train["psnr"], "train_fg_iou": ev_train["fg_iou"], "num_gaussians": len(g),
               "num_fg": int(fg.sum()), "fg_fraction": float(fg.float().mean()), "num_train_views": len(train),
               "num_heldout_views": len(held), "runtime_s": time.time() - t0, "sh_degree": 0,
               "heldout_per_view": ev_held["per_view"]}
    pv, pr = (held, ev_held["renders"]) if ev_held["renders"] is not None else (train, ev_train["renders"])
    _write(ctx, g, metrics, held, held_idx, [], pv, pr)
    ctx.log.info("prescan_3dgs: PLY %s, %d Gaussians (%.0f%% fg), held-out masked PSNR %.2f dB", p["path"], len(g),
                 100 * metrics["fg_fraction"], metrics["heldout_masked_psnr"])
    ctx.record(provider="ply", heldout_masked_psnr=round(metrics["heldout_masked_psnr"], 3), gaussians=len(g),
               fg_fraction=round(metrics["fg_fraction"], 4), sh_degree=degree)


def run(ctx):
    p = ctx.params
    t0 = time.time()
    provider = p.get("provider", "3dgs")
    if provider not in ("3dgs", "ply"):
        raise InputError(f"prescan_3dgs.provider {provider!r}: expected 3dgs (fit one) or ply (a trained 3DGS PLY)")
    views = load_views(ctx)
    train, held, held_idx = split_holdout(views, int(p["holdout_every"]))
    bg = tuple(ctx.scene.background) if ctx.scene.background is not None else (0.0, 0.0, 0.0)
    if provider == "ply":
        return run_ply(ctx, views, train, held, held_idx, bg)
    _, extent = camera_extent([v.camera for v in views])
    rng = np.random.default_rng(int(p["seed"]))
    init, mode = initialise(train, p["init"], int(p["init_points"]), rng,
                            plain_background=ctx.scene.background is not None,
                            hull_resolution=int(p["hull_resolution"]), hull_min_fraction=float(p["hull_min_fraction"]))
    ctx.log.info("prescan_3dgs: %d train / %d held-out views, init %s with %d Gaussians, extent %.3f m",
                 len(train), len(held), mode, len(init), extent)
    cfg = configs(p)
    g, history = fit(train, init, cfg, background=bg, extent=extent, device=ctx.device,
                     progress=lambda it: ctx.progress(it, total=cfg.iterations, desc="prescan_3dgs"))
    t_fit = time.time() - t0

    ev_held = evaluate(g, held, bg, cfg.backend, ctx.device)
    ev_train = evaluate(g, train, bg, cfg.backend, ctx.device)
    fg = g.fg > 0.5
    metrics = {
        "heldout_masked_psnr": ev_held["masked_psnr"], "heldout_psnr": ev_held["psnr"],
        "heldout_fg_iou": ev_held["fg_iou"], "train_masked_psnr": ev_train["masked_psnr"],
        "train_psnr": ev_train["psnr"], "train_fg_iou": ev_train["fg_iou"],
        "num_gaussians": len(g), "num_fg": int(fg.sum()), "fg_fraction": float(fg.float().mean()),
        "init": mode, "init_gaussians": len(init), "iterations": cfg.iterations, "extent_m": extent,
        "num_train_views": len(train), "num_heldout_views": len(held), "runtime_s": time.time() - t0,
        "fit_s": t_fit, "sh_degree": 0, "heldout_per_view": ev_held["per_view"]}
    if ev_held["renders"] is not None:
        _write(ctx, g, metrics, held, held_idx, history, held, ev_held["renders"])
    else:  # nothing held out: preview the first training views
        _write(ctx, g, metrics, held, held_idx, history, train, ev_train["renders"])
    ctx.log.info("prescan_3dgs: held-out masked PSNR %.2f dB, train PSNR %.2f dB, %d Gaussians (%.0f%% fg), %.0f s",
                 metrics["heldout_masked_psnr"], metrics["train_psnr"], len(g), 100 * metrics["fg_fraction"],
                 metrics["runtime_s"])
    ctx.record(provider="3dgs", heldout_masked_psnr=round(metrics["heldout_masked_psnr"], 3),
               train_psnr=round(metrics["train_psnr"], 3), gaussians=len(g), fg_fraction=round(metrics["fg_fraction"], 4),
               init=mode)


def _write(ctx, g, metrics: dict, held, held_idx, history: list, preview_views, renders) -> None:
    """The artifact files: gaussians.parquet, prescan_3dgs.ply, metrics.json, holdout.json, history.parquet,
    preview.png."""
    p = ctx.params
    g.save(ctx.out / "gaussians.parquet")
    g.save_ply(ctx.out / "prescan_3dgs.ply")
    (ctx.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    (ctx.out / "holdout.json").write_text(json.dumps(
        {"every": int(p["holdout_every"]), "indices": held_idx, "keys": [list(v.key) for v in held]}) + "\n")
    write_table(ctx.out / "history.parquet", {k: [h[k] for h in history] for k in ("it", "loss", "l1", "fg_bce", "n")})
    write_png(ctx.out / "preview.png", preview_sheet(preview_views, renders))
