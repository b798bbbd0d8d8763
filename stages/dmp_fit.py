"""Stage dmp_fit: fit the motion model (Deep Motion Prior, or the mlp / direct ablations) to the video.

Reads the canonical grids (canonical_refine), the video cameras, masks, depth and 2D tracks. Unless it resumes, the
model is first warm-started from the lifted 2D tracks (``warm_start``, drops_core.motion.warm_start), then fitted.
Writes the model weights, the fitted DynamicModel (``canonical_gaussians.parquet`` + ``trajectories.parquet``,
exported with the fixed de-duplication set ``export_dedup_set``), the loss log (``losses.parquet``),
``loss_curves.png`` and ``fit.json`` (timings, providers, warm start, final losses and the health figures of
``_health``). Checkpoints go to the run's scratch folder, so an interrupted fit resumes where it stopped.
Params: drops_core/params/dmp_fit.py (``drops params dmp_fit``); the motion variant ``motion`` is one of
``PROVIDERS`` (drops_core.motion.factory.MOTION_MODELS).
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import torch

from drops_core.canonical.grids import nominal_splats
from drops_core.errors import DropsError
from drops_core.formats.cameras import read_cameras
from drops_core.formats.depth import read_depth
from drops_core.formats.grids import load_canonical
from drops_core.formats.masks import read_masks
from drops_core.formats.tracks import read_tracks
from drops_core.io import write_table
from drops_core.motion.factory import MOTION_MODELS, build_motion_model
from drops_core.motion.fit import CHECKPOINT, build_frames, export_dynamic, fit
from drops_core.motion.trainer import MotionTrainer
from drops_core.motion.warm_start import distill, warm_start_motion
from drops_core.params.dmp_fit import Params
from drops_core.render import rasterize
from drops_core.viz.curves import plot_loss_curves

PROVIDERS = MOTION_MODELS  # the motion variants (param ``motion``)


@dataclass
class FitSetup:
    """What the fit loop needs, built from the stage's inputs (also used by bench/motion_convergence.py)."""

    trainer: MotionTrainer
    frames: list
    grids: object
    render_fn: Callable
    info: dict  # depth / tracks providers, for fit.json


def load_frames(ctx, cfg: Params, device) -> tuple[list, dict]:
    """The supervision of every video frame (FrameData list) and the upstream providers."""
    scene = ctx.scene
    T = scene.num_frames
    cams = read_cameras(ctx.input("cameras"))
    video = [scene.video_frame(t) for t in range(T)]
    cameras = [cams[("video", t, v.view)] for t, v in enumerate(video)]
    masks = read_masks(ctx.input("masks"), "video")
    mask_list = [masks.get(("video", t, v.view)) for t, v in enumerate(video)]
    depth = read_depth(ctx.input("depth"))
    depth_provider = ctx.input_info("depth").get("provider", "unknown")
    if not depth:
        ctx.log.warning(
            "dmp_fit: no video depth (depth provider %r): the depth and reprojected-depth losses are DISABLED",
            depth_provider,
        )
    tracks_info = ctx.input_info("tracks")
    tracks = read_tracks(ctx.input("tracks"), T)
    if tracks_info.get("oracle"):
        ctx.log.warning("dmp_fit: using ORACLE 2D tracks (projected ground truth) - for ablations only")
    images = [v.load_image_float() for v in video]
    edges = cfg.depth_edge_footprints
    frames = build_frames(
        images,
        mask_list,
        depth,
        cameras,
        tracks,
        background=scene.background,
        device=device,
        depth_edge_footprints=None if edges is None else float(edges),
    )
    info = {
        "depth_provider": depth_provider,
        "tracks_provider": tracks_info.get("provider"),
        "oracle_tracks": bool(tracks_info.get("oracle")),
    }
    return frames, info


def build_trainer(cfg: Params, grids, num_frames: int, image_size: tuple[int, int], device) -> MotionTrainer:
    """The motion model ``cfg.motion`` (with its ``cfg.model`` options) and its trainer."""
    model = build_motion_model(cfg.motion, grids, num_frames, cfg.model).to(device)
    if cfg.checkpoint_every % cfg.reference_refresh:
        raise DropsError(
            f"dmp_fit.checkpoint_every ({cfg.checkpoint_every}) must be a multiple of "
            f"dmp_fit.reference_refresh ({cfg.reference_refresh}) so a resumed fit is exact"
        )
    return MotionTrainer(model, grids, cfg, image_size)


def setup_fit(ctx) -> FitSetup:
    """Inputs, model and trainer of the fit (params ``ctx.config``), warm-started unless it resumes from a
    checkpoint."""
    cfg: Params = ctx.config
    device = ctx.torch_device()
    torch.manual_seed(cfg.seed)
    grids, views = load_canonical(ctx.input("canonical_refine"))
    fit_grids = (nominal_splats(grids, views) if cfg.fit_splats == "nominal" else grids).to(device)
    grids = grids.to(device)
    frames, info = load_frames(ctx, cfg, device)
    trainer = build_trainer(cfg, fit_grids, ctx.scene.num_frames, tuple(frames[0].image.shape[:2]), device)
    info["warm_start"] = cfg.warm_start or False
    if cfg.warm_start and not (ctx.scratch is not None and (ctx.scratch / CHECKPOINT).is_file()):
        info.update(_warm_start(ctx, cfg, trainer, frames))  # a resumed fit has it in its checkpoint
    backend = cfg.backend

    def render_fn(means, quats, scales, opacities, colors, K, w2c, W, H, background=None):
        return rasterize(means, quats, scales, opacities, colors, K, w2c, W, H, background=background, backend=backend)

    return FitSetup(trainer, frames, grids, render_fn, info)


def run(ctx):
    cfg: Params = ctx.config
    setup = setup_fit(ctx)
    trainer, grids = setup.trainer, setup.grids
    ctx.log.info(
        "dmp_fit: %s motion over %d Gaussians (%d views %dx%d), %d frames, %d iterations",
        cfg.motion,
        grids.num_gaussians,
        grids.num_views,
        grids.height,
        grids.width,
        len(setup.frames),
        cfg.iterations,
    )
    t0 = time.time()
    history = fit(
        trainer,
        setup.frames,
        cfg.iterations,
        setup.render_fn,
        checkpoint_dir=ctx.scratch,
        checkpoint_every=cfg.checkpoint_every,
        progress=ctx.progress,
    )
    seconds = time.time() - t0
    dyn = export_dynamic(trainer, grids, dedup_set=cfg.export_dedup_set, splats=grids)  # the canonical splats
    dyn.save(ctx.out)
    torch.save(trainer.model.state_dict(), ctx.out / "motion_model.pt")
    cols = _write_losses(ctx, cfg, history)
    n_iter_here = max(1, len(history))
    keys = [k for k in cols if k not in ("iteration", "frame")]
    summary = {
        "motion": cfg.motion,
        "iterations": cfg.iterations,
        "num_gaussians": grids.num_gaussians,
        "exported_gaussians": len(dyn.canonical),
        "frames": len(setup.frames),
        "fit_seconds": seconds,
        "seconds_per_iteration": seconds / n_iter_here,
        **setup.info,
        "final_losses": {k: float(np.nanmean(cols[k][-50:])) for k in keys},
        **_health(ctx, dyn, cols, trainer.weights),
    }
    (ctx.out / "fit.json").write_text(json.dumps(summary, indent=2))
    ctx.record(provider=cfg.motion, oracle=setup.info["oracle_tracks"], seconds=seconds, gaussians=len(dyn.canonical))


def grid_spacing(points: np.ndarray) -> float:
    """Median distance from each of ``points`` [N, 3] to its nearest other point (0 for fewer than two)."""
    if len(points) < 2:
        return 0.0
    from scipy.spatial import cKDTree

    return float(np.median(cKDTree(points).query(points, k=2, workers=1)[0][:, 1]))


def _health(ctx, dyn, cols: dict, weights: dict) -> dict:
    """Signs of a fit gone wrong, for fit.json (and a warning): the frame-0 pose should stay on the canonical model
    it was built from (median displacement vs the median grid footprint: the median distance from a canonical
    Gaussian to its nearest neighbour, which a refined splat scale does not change), and the total loss should end
    below where it started (means over the first and last 10 % of the steps). The total is taken at the configured
    weights, not the annealed ones, so a schedule that lowers a weight does not make it fall."""
    shift = float((dyn.means[0] - dyn.canonical.means).norm(dim=-1).median()) if len(dyn.canonical) else 0.0
    footprint = grid_spacing(dyn.canonical.means.detach().cpu().numpy())
    n_steps = len(cols.get("iteration", ()))
    total = np.zeros(n_steps)
    for term, weight in weights.items():  # a term logged only on some steps (the anchor) counts 0 elsewhere
        if term in cols:
            total += weight * np.nan_to_num(np.asarray(cols[term], np.float64))
    n = max(1, len(total) // 10)
    first, last = (float(np.nanmean(total[:n])), float(np.nanmean(total[-n:]))) if len(total) else (0.0, 0.0)
    health = {
        "frame0_shift_median": shift,
        "grid_footprint_median": footprint,
        "loss_first": first,
        "loss_last": last,
        "diverged": bool(shift > footprint or last > first),
    }
    if health["diverged"]:
        ctx.log.warning(
            "dmp_fit: the fit looks DIVERGED: frame-0 pose %.3f m off the canonical model (one grid "
            "footprint: %.3f m), total loss %.4g -> %.4g",
            shift,
            footprint,
            first,
            last,
        )
    return health


def _write_losses(ctx, cfg: Params, history: list[dict]) -> dict:
    """losses.parquet and loss_curves.png from the loss log; returns the columns."""
    keys = sorted({k for h in history for k in h} - {"iteration", "frame"})
    cols = {
        "iteration": np.array([h["iteration"] for h in history], np.int32),
        "frame": np.array([h["frame"] for h in history], np.int32),
    }
    for k in keys:
        cols[k] = np.array([h.get(k, np.nan) for h in history], np.float32)
    write_table(ctx.out / "losses.parquet", cols)
    plot_loss_curves(cols, ctx.out / "loss_curves.png", title=f"{ctx.scene.name}: {cfg.motion} motion fit")
    return cols


def _warm_start(ctx, cfg: Params, trainer, frames) -> dict:
    """Fit the motion model to the rigid motion of the lifted 2D tracks before the photometric fit (see
    drops_core.motion.warm_start); returns what fit.json records about it."""
    t0 = time.time()
    motion = warm_start_motion(trainer.model, frames, trainer.length_scale, cfg)
    if motion is None:
        ctx.log.warning("dmp_fit: warm start skipped: it needs 2D tracks and video depth for every frame")
        return {"warm_start": False, "warm_start_skipped": "no tracks or no depth"}
    history = distill(
        trainer.model,
        motion,
        cfg.warm_iterations,
        cfg.warm_lr,
        trainer.length_scale,
        seed=cfg.seed,
        progress=ctx.progress,
    )
    seconds = time.time() - t0
    ctx.log.info(
        "dmp_fit: warm start from lifted tracks in %.1f s (%d regression steps%s)",
        seconds,
        len(history),
        f", loss {history[0]:.4f} -> {history[-1]:.4f}" if history else ", set exactly",
    )
    return {
        "warm_start": cfg.warm_start,
        "warm_start_seconds": seconds,
        "warm_start_steps": len(history),
        "warm_start_loss": [history[0], history[-1]] if history else None,
    }
