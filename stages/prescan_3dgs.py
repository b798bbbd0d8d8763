"""Stage ``prescan_3dgs``: a 3D Gaussian Splatting fit of the pre-scan views with a distilled per-Gaussian
foreground probability m_i (paper Sec. 3.1; library: drops_core/prescan/).

Needs ``cameras`` (poses) and ``masks`` (pre-scan masks); images and pre-scan depth come from the scene rows.
Every ``holdout_every``-th view of the sorted pre-scan list (indices 0, 10, 20, …) is evaluation only.
Artifact: ``gaussians.parquet`` (GaussianSet), ``prescan_3dgs.ply`` (standard 3DGS layout), ``metrics.json``
(held-out masked PSNR, train PSNR, N, fg fraction, the provider's facts, …), ``holdout.json``
(drops_core.formats.holdout), ``history.parquet`` (loss curve) and ``preview.png`` (held-out GT | render | rendered
fg).

The model comes from ``PROVIDERS`` (drops_core.prescan.providers): ``3dgs`` fits one; ``ply`` with ``path`` takes
a user's trained 3DGS PLY (INRIA layout, any SH degree; the DC colour is kept), its foreground probability
projected from the pre-scan masks, evaluated on the same held-out views.
"""

from __future__ import annotations

import json
import time

import numpy as np

from drops_core.errors import InputError
from drops_core.formats.cameras import read_cameras
from drops_core.formats.holdout import write_holdout
from drops_core.formats.masks import read_masks
from drops_core.io import write_png, write_table
from drops_core.params.prescan_3dgs import Params
from drops_core.prescan.evaluate import evaluate, preview_sheet
from drops_core.prescan.providers import PRESCAN, PrescanInputs, PrescanModel
from drops_core.prescan.views import PrescanView, split_holdout

PROVIDERS = PRESCAN
HISTORY_COLUMNS = ("it", "loss", "l1", "fg_bce", "n")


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
            raise InputError(
                f"prescan_3dgs: the masks artifact has no mask for pre-scan row {key}; re-run masks "
                f"with splits including 'prescan'"
            )
        views.append(PrescanView(cams[key], v.load_image_float(), masks[key].astype(np.float32), v.load_depth(), key))
    if skipped:
        ctx.log.warning("prescan_3dgs: %d pre-scan rows have no camera (not registered), skipped", len(skipped))
    if len(views) < 2:
        raise InputError(f"prescan_3dgs needs at least 2 pre-scan views with cameras and masks, got {len(views)}")
    return views


def run(ctx):
    cfg: Params = ctx.config
    t0 = time.time()
    provide = PROVIDERS.get(cfg.provider)
    views = load_views(ctx)
    train, held, held_idx = split_holdout(views, cfg.holdout_every)
    ctx.log.info("prescan_3dgs: %d train / %d held-out views, provider %s", len(train), len(held), cfg.provider)
    bg = tuple(ctx.scene.background) if ctx.scene.background is not None else (0.0, 0.0, 0.0)
    model = provide(
        cfg,
        PrescanInputs(
            views,
            train,
            bg,
            plain_background=ctx.scene.background is not None,
            scale=float((ctx.scene.meta.get("generator") or {}).get("scale") or 1.0),
            device=ctx.device,
            progress=lambda it: ctx.progress(it, total=cfg.iterations, desc="prescan_3dgs"),
            log=ctx.log,
        ),
    )
    ev_held, ev_train = (evaluate(model.gaussians, vs, bg, cfg.backend, ctx.device) for vs in (held, train))
    metrics = metrics_of(model, ev_held, ev_train, len(train), len(held), t0)
    if ev_held["renders"] is not None:
        _write(ctx, cfg, model, metrics, held, held_idx, held, ev_held["renders"])
    else:  # nothing held out: preview the first training views
        _write(ctx, cfg, model, metrics, held, held_idx, train, ev_train["renders"])
    ctx.log.info(
        "prescan_3dgs: held-out masked PSNR %.2f dB, train PSNR %.2f dB, %d Gaussians (%.0f%% fg), %.0f s",
        metrics["heldout_masked_psnr"],
        metrics["train_psnr"],
        metrics["num_gaussians"],
        100 * metrics["fg_fraction"],
        metrics["runtime_s"],
    )
    ctx.record(
        provider=cfg.provider,
        heldout_masked_psnr=round(metrics["heldout_masked_psnr"], 3),
        train_psnr=round(metrics["train_psnr"], 3),
        gaussians=metrics["num_gaussians"],
        fg_fraction=round(metrics["fg_fraction"], 4),
        **model.record,
    )


def metrics_of(model: PrescanModel, ev_held: dict, ev_train: dict, num_train: int, num_held: int, t0: float) -> dict:
    """metrics.json: held-out and train PSNR / masked PSNR / fg IoU, the Gaussian counts, the provider's facts, the
    split sizes, the run time since ``t0`` and the held-out views one by one."""
    g = model.gaussians
    fg = g.fg > 0.5
    return {
        "heldout_masked_psnr": ev_held["masked_psnr"],
        "heldout_psnr": ev_held["psnr"],
        "heldout_fg_iou": ev_held["fg_iou"],
        "train_masked_psnr": ev_train["masked_psnr"],
        "train_psnr": ev_train["psnr"],
        "train_fg_iou": ev_train["fg_iou"],
        "num_gaussians": len(g),
        "num_fg": int(fg.sum()),
        "fg_fraction": float(fg.float().mean()),
        **model.facts,
        "num_train_views": num_train,
        "num_heldout_views": num_held,
        "runtime_s": time.time() - t0,
        "sh_degree": 0,
        "heldout_per_view": ev_held["per_view"],
    }


def _write(ctx, cfg: Params, model: PrescanModel, metrics: dict, held, held_idx, preview_views, renders) -> None:
    """The artifact files: gaussians.parquet, prescan_3dgs.ply, metrics.json, holdout.json, history.parquet,
    preview.png."""
    model.gaussians.save(ctx.out / "gaussians.parquet")
    model.gaussians.save_ply(ctx.out / "prescan_3dgs.ply")
    (ctx.out / "metrics.json").write_text(json.dumps(metrics, indent=2) + "\n")
    write_holdout(ctx.out / "holdout.json", cfg.holdout_every, held_idx, [v.key for v in held])
    write_table(ctx.out / "history.parquet", {k: [h[k] for h in model.history] for k in HISTORY_COLUMNS})
    write_png(ctx.out / "preview.png", preview_sheet(preview_views, renders))
