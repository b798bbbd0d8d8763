"""Stage dmp_fit: fit the motion model (Deep Motion Prior, or the mlp / direct ablations) to the video.

Reads the canonical grids (canonical_refine), the video cameras, masks, depth and 2D tracks
(drops_core.motion.setup). Unless it resumes, the model is first warm-started from the lifted 2D tracks
(``warm_start``, drops_core.motion.warm_start), then fitted (drops_core.motion.fit). Writes the model weights, the
fitted DynamicModel (``canonical_gaussians.parquet`` + ``trajectories.parquet``, exported with the fixed
de-duplication set ``export_dedup_set``), the loss log (``losses.parquet``), ``loss_curves.png`` and ``fit.json``
(timings, providers, warm start, final losses and the health figures of drops_core.motion.health). Checkpoints go
to the run's scratch folder, so an interrupted fit resumes where it stopped. Params: drops_core/params/dmp_fit.py
(``drops params dmp_fit``); the motion variant ``motion`` is one of ``PROVIDERS``
(drops_core.motion.factory.MOTION_MODELS).
"""

from __future__ import annotations

import json
import time

import numpy as np
import torch

from drops_core.io import write_table
from drops_core.motion.factory import MOTION_MODELS
from drops_core.motion.fit import CHECKPOINT, export_dynamic, fit, loss_columns
from drops_core.motion.health import fit_health
from drops_core.motion.setup import FitSetup, keep_warm_start_record, load_fit_inputs, prepare_fit
from drops_core.params.dmp_fit import Params
from drops_core.viz.curves import plot_loss_curves

PROVIDERS = MOTION_MODELS  # the motion variants (param ``motion``)
INPUTS = ("canonical_refine", "cameras", "masks", "depth", "tracks")


def setup(ctx) -> FitSetup:
    """The fit of the stage's inputs, warm-started unless it resumes from a checkpoint (which holds its warm
    start)."""
    inputs = load_fit_inputs(ctx.scene, {n: ctx.input(n) for n in INPUTS}, {n: ctx.input_info(n) for n in INPUTS})
    resumes = ctx.scratch is not None and (ctx.scratch / CHECKPOINT).is_file()
    fit_setup = prepare_fit(inputs, ctx.config, ctx.torch_device(), warm_start=not resumes, progress=ctx.progress)
    fit_setup.info = keep_warm_start_record(fit_setup.info, ctx.scratch, resumes)
    return fit_setup


def run(ctx):
    cfg: Params = ctx.config
    fit_setup = setup(ctx)
    trainer, grids = fit_setup.trainer, fit_setup.grids
    ctx.log.info(
        "dmp_fit: %s motion over %d Gaussians (%d views %dx%d), %d frames, %d iterations",
        cfg.motion,
        grids.num_gaussians,
        grids.num_views,
        grids.height,
        grids.width,
        len(fit_setup.frames),
        cfg.iterations,
    )
    t0 = time.time()
    history = fit(
        trainer,
        fit_setup.frames,
        cfg.iterations,
        fit_setup.render_fn,
        checkpoint_dir=ctx.scratch,
        checkpoint_every=cfg.checkpoint_every,
        progress=ctx.progress,
    )
    seconds = time.time() - t0
    dyn = export_dynamic(trainer, grids, dedup_set=cfg.export_dedup_set, splats=grids)  # the canonical splats
    dyn.save(ctx.out)
    torch.save(trainer.model.state_dict(), ctx.out / "motion_model.pt")
    cols = loss_columns(history)
    write_table(ctx.out / "losses.parquet", cols)
    plot_loss_curves(cols, ctx.out / "loss_curves.png", title=f"{ctx.scene.name}: {cfg.motion} motion fit")
    health = fit_health(dyn, cols, trainer.objective.weights)
    if health["diverged"]:
        ctx.log.warning(
            "dmp_fit: the fit looks DIVERGED: frame-0 pose %.3f m off the canonical model (one grid "
            "footprint: %.3f m), total loss %.4g -> %.4g",
            health["frame0_shift_median"],
            health["grid_footprint_median"],
            health["loss_first"],
            health["loss_last"],
        )
    keys = [k for k in cols if k not in ("iteration", "frame")]
    summary = {
        "motion": cfg.motion,
        "iterations": cfg.iterations,
        "num_gaussians": grids.num_gaussians,
        "exported_gaussians": len(dyn.canonical),
        "frames": len(fit_setup.frames),
        "fit_seconds": seconds,
        "seconds_per_iteration": seconds / max(1, len(history)),
        **fit_setup.info,
        "final_losses": {k: float(np.nanmean(cols[k][-50:])) for k in keys},
        **health,
    }
    (ctx.out / "fit.json").write_text(json.dumps(summary, indent=2))
    ctx.record(
        provider=cfg.motion, oracle=fit_setup.info["oracle_tracks"], seconds=seconds, gaussians=len(dyn.canonical)
    )
