"""Stage dmp_fit: fit the motion model (Deep Motion Prior, or the mlp / direct ablations) to the video.

Reads the canonical grids (canonical_refine), the video cameras, masks, depth and 2D tracks; writes the model
weights, the fitted DynamicModel (``canonical_gaussians.parquet`` + ``trajectories.parquet``, exported with the
fixed de-duplication set ``export_dedup_set``), the loss log (``losses.parquet``) and ``loss_curves.png``.
Checkpoints go to the run's scratch folder, so an interrupted fit resumes where it stopped.
"""

from __future__ import annotations

import json
import time

import numpy as np
import torch

from drops_core.canonical.grids import load_canonical
from drops_core.errors import DropsError
from drops_core.io import write_table
from drops_core.motion.factory import build_motion_model
from drops_core.motion.fit import build_frames, export_dynamic, fit
from drops_core.motion.trainer import MotionTrainer
from drops_core.render import rasterize
from drops_core.upstream import read_cameras, read_depth, read_masks, read_tracks
from drops_core.viz.curves import plot_loss_curves


def run(ctx):
    p = ctx.params
    scene = ctx.scene
    device = ctx.torch_device()
    torch.manual_seed(int(p["seed"]))
    grids, _ = load_canonical(ctx.input("canonical_refine"))
    grids = grids.to(device)
    T = scene.num_frames
    cams = read_cameras(ctx.input("cameras"))
    video = [scene.video_frame(t) for t in range(T)]
    cameras = [cams[("video", t, v.view)] for t, v in enumerate(video)]
    masks = read_masks(ctx.input("masks"), "video")
    mask_list = [masks.get(("video", t, v.view)) for t, v in enumerate(video)]
    depth = read_depth(ctx.input("depth"))
    depth_provider = ctx.input_info("depth").get("provider", "unknown")
    if not depth:
        ctx.log.warning("dmp_fit: no video depth (depth provider %r): the depth and reprojected-depth losses are "
                        "DISABLED", depth_provider)
    tracks_info = ctx.input_info("tracks")
    tracks = read_tracks(ctx.input("tracks"), T)
    if tracks_info.get("oracle"):
        ctx.log.warning("dmp_fit: using ORACLE 2D tracks (projected ground truth) - for ablations only")
    images = [v.load_image_float() for v in video]
    frames = build_frames(images, mask_list, depth, cameras, tracks, background=scene.background, device=device)

    # track errors in pixels divided by track_scale; "image" = max(H, W) of the video, as Shape-of-Motion (whose
    # track rendering the paper adopts) normalises its 2D track loss
    H, W = images[0].shape[:2]
    track_scale = float(max(H, W)) if p["track_scale"] == "image" else float(p["track_scale"])
    model_cfg = dict(p.get("model") or {}).get(p["motion"], {}) or {}
    model = build_motion_model(p["motion"], grids, T, **model_cfg).to(device)
    trainer = MotionTrainer(model, grids, weights=p["weights"], lr=float(p["lr"]), seed=int(p["seed"]),
                            opacity=float(p["opacity"]), coarse_fraction=float(p["coarse_fraction"]),
                            coarse_min_points=int(p["coarse_min_points"]),
                            coarse_k_fraction=float(p["coarse_k_fraction"]), coarse_min_k=int(p["coarse_min_k"]),
                            dense_k=int(p["dense_k"]), beta=float(p["beta"]), track_scale=track_scale,
                            reference_refresh=int(p["reference_refresh"]))
    if int(p["checkpoint_every"]) % int(p["reference_refresh"]):
        raise DropsError(f"dmp_fit.checkpoint_every ({p['checkpoint_every']}) must be a multiple of "
                         f"dmp_fit.reference_refresh ({p['reference_refresh']}) so a resumed fit is exact")
    backend = p["backend"]

    def render_fn(means, quats, scales, opacities, colors, K, w2c, W, H, background=None):
        return rasterize(means, quats, scales, opacities, colors, K, w2c, W, H, background=background,
                         backend=backend)

    ctx.log.info("dmp_fit: %s motion over %d Gaussians (%d views %dx%d), %d frames, %d iterations",
                 p["motion"], grids.num_gaussians, grids.num_views, grids.height, grids.width, T, p["iterations"])
    t0 = time.time()
    history = fit(trainer, frames, int(p["iterations"]), render_fn, checkpoint_dir=ctx.scratch,
                  checkpoint_every=int(p["checkpoint_every"]), progress=ctx.progress)
    seconds = time.time() - t0

    dyn = export_dynamic(trainer, grids, dedup_set=p["export_dedup_set"])
    dyn.save(ctx.out)
    torch.save(trainer.model.state_dict(), ctx.out / "motion_model.pt")
    keys = sorted({k for h in history for k in h} - {"iteration", "frame"})
    cols = {"iteration": np.array([h["iteration"] for h in history], np.int32),
            "frame": np.array([h["frame"] for h in history], np.int32)}
    for k in keys:
        cols[k] = np.array([h.get(k, np.nan) for h in history], np.float32)
    write_table(ctx.out / "losses.parquet", cols)
    plot_loss_curves(cols, ctx.out / "loss_curves.png", title=f"{scene.name}: {p['motion']} motion fit")
    n_iter_here = max(1, len(history))
    summary = {"motion": p["motion"], "iterations": int(p["iterations"]), "num_gaussians": grids.num_gaussians,
               "exported_gaussians": len(dyn.canonical), "frames": T, "fit_seconds": seconds,
               "seconds_per_iteration": seconds / n_iter_here, "depth_provider": depth_provider,
               "tracks_provider": tracks_info.get("provider"), "oracle_tracks": bool(tracks_info.get("oracle")),
               "final_losses": {k: float(np.nanmean(cols[k][-50:])) for k in keys}}
    (ctx.out / "fit.json").write_text(json.dumps(summary, indent=2))
    ctx.record(provider=p["motion"], oracle=bool(tracks_info.get("oracle")), seconds=seconds,
               gaussians=len(dyn.canonical))
