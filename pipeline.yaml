# drops pipeline: one block per stage. Each stage's code is the module named by `module` (find it in stages/);
# its code version is the digest of that module and every drops_core module it imports (found automatically),
# plus optional `code` globs for other files it reads at run time; `needs` are upstream stages; `outs` must exist in
# the artifact after a run; `publish` files are copied to outputs/<scene name>/ after every run.
# `params` holds only the params a user tunes. Every param, its default and its meaning is in the stage's Params
# dataclass, drops_core/params/<stage>.py (the only place a default is written): `drops params <stage>` prints
# them; profiles below and `--set stage.param=value` override any of them.
# A stage re-runs when its code, its resolved params, an upstream artifact or the scene's files change.
version: 1

profiles:
  cpu:          # default: small and fast on 2 CPU cores
    device: cpu
    params: {}
  paper:        # the paper's Appendix hyperparameters, on CUDA (gsplat rasteriser)
    device: auto
    params:
      prescan_3dgs: {iterations: 30000, init_points: 100000, max_gaussians: 0, densify_from: 500,
                     densify_until: 15000, densify_every: 100, opacity_reset_every: 3000, torch_threads: 0}
      virtual_stereo: {num_views: 8, placement: corners, resolution: 512, provider: foundationstereo, torch_threads: 0}
      canonical_refine: {iterations: 5000, batch_views: 4, tv_weight: 0.1, dedup_depth_tau: 0.01, dedup_depth_tau_px: null,
                         torch_threads: 0}
      # the Appendix schedule: constant lr and loss weights, no anchor, every depth pixel; the warm start stays on
      # (an initialisation; the paper-literal fit is one --set away: --set dmp_fit.warm_start=false)
      dmp_fit: {iterations: 50000, checkpoint_every: 1000, lr_final_factor: 1.0, anneal: {track: 1.0, reproj: 1.0},
                depth_edge_footprints: null, weights: {anchor: 0.0}}

stages:
  cameras:
    module: stages.cameras
    description: intrinsics and poses of the pre-scan and video images (scene, or pycolmap SfM)
    needs: []
    params: {provider: auto, upsample: 1, threads: 2, scale: null}
    outs: [cameras.parquet]
    publish: []
  masks:
    module: stages.masks
    description: foreground masks, pre-scan and video (scene, flow propagation + GrabCut, or SAM2)
    needs: []
    params: {provider: auto, first_box: null, sam2_checkpoint: null}
    outs: [masks.parquet]
    publish: []
  depth:
    module: stages.depth
    description: metric video depth (scene, SGBM stereo, FoundationStereo, or none)
    needs: []
    params: {provider: auto, max_disparity: 64, checkpoint: null}
    outs: [depth.parquet]
    publish: []
  tracks:
    module: stages.tracks
    description: 2D tracks of foreground queries (frame 0, then every query_every frames) through the whole video (opencv flow, learned, or oracle)
    needs: [masks, depth]
    params: {provider: opencv, num_queries: 1024, checkpoint: null}
    outs: [tracks.parquet, queries.parquet]
    publish: []
  prescan_3dgs:
    module: stages.prescan_3dgs
    description: 3DGS fit of the pre-scan views with a distilled per-Gaussian foreground probability (Sec. 3.1)
    needs: [cameras, masks]
    params: {provider: 3dgs, path: null,  # provider ply: a trained 3DGS PLY at path instead of a fit
             init: auto, init_points: 8000, iterations: 2000, max_gaussians: 40000}
    outs: [gaussians.parquet, metrics.json, holdout.json, prescan_3dgs.ply, preview.png]
    publish: [prescan_3dgs.ply]
  virtual_stereo:
    module: stages.virtual_stereo
    description: inward virtual stereo views of the FG Gaussians' box, rendered colour/mask + depth (Sec. 3.1)
    needs: [prescan_3dgs]
    params: {num_views: 6, placement: faces, resolution: 128, provider: render, checkpoint: null}
    outs: [views.parquet, bbox.json, views.png]
    publish: []
  canonical_refine:
    module: stages.canonical_refine
    description: surface-aligned grid Gaussians refined on the pre-scan views, de-duplication masks (Sec. 3.1)
    needs: [virtual_stereo, prescan_3dgs, cameras]
    params: {iterations: 300, batch_views: 2, lr_depth: 0.00003, lr_color: 0.002,
             # lr_scale / lr_opacity > 0: per-Gaussian scale and opacity refined too (sharper canonical model, but a
             # worse motion fit on the demo: method notes, issue 20); 0 = the paper's fixed values
             lr_scale: 0.0, lr_opacity: 0.0}
    outs: [views.parquet, metrics.json, canonical.ply, grids.png, dedup_00.exr]
    publish: [canonical.ply]
  dmp_fit:
    module: stages.dmp_fit
    description: Deep Motion Prior (or mlp / direct ablation) fitted to the video (Sec. 3.2-3.3, Appendix)
    needs: [canonical_refine, cameras, masks, depth, tracks]
    params:   # every other param has its default in drops_core/params/dmp_fit.py (drops params dmp_fit)
      motion: dmp              # dmp | mlp | direct (the paper's ablations)
      iterations: 500
      lr: 0.002
      lr_final_factor: 0.1     # the learning rate decays to lr * this over the fit (cosine); 1 = constant
      warm_start: tracks       # first fit the model to the rigid motion of the lifted 2D tracks: tracks | false
      checkpoint_every: 50     # a multiple of reference_refresh
    outs: [canonical_gaussians.parquet, trajectories.parquet, motion_model.pt, losses.parquet, loss_curves.png,
           fit.json]
    publish: [trajectories.parquet, loss_curves.png]
  evaluate:
    module: stages.evaluate
    description: novel-view PSNR/SSIM (GT-masked + full), LPIPS/CLIP from local checkpoints, 3D tracking EPE/δ
    needs: [dmp_fit]
    params: {split: test, lpips_checkpoint: null, clip_checkpoint: null}
    outs: [metrics.json, per_view.parquet, per_frame_tracking.parquet]
    publish: [metrics.json, per_view.parquet, per_frame_tracking.parquet]
  export:
    module: stages.export
    description: canonical.ply, trajectories, orbit + 3D-track videos, animated mesh (glb, usdc), report.html
    needs: [dmp_fit, evaluate]
    params: {per_frame_ply: auto, orbit_frames: null, fps: null, num_tracks: 200}  # auto: up to per_frame_ply_max_mb
    outs: [canonical.ply, trajectories.parquet, orbit.mp4, tracks.png, tracks.mp4, metrics.json, report.html,
           cameras.parquet, scene_info.json]
    publish: [canonical.ply, trajectories.parquet, frames, orbit.mp4, tracks.png, tracks.mp4, metrics.json,
              report.html, per_frame.png, tracks_tapvid3d.npz,
              cameras.parquet, scene_info.json, gt_tracks.parquet, viewer.html,  # the 4D viewer's inputs
              animated.glb, animated.usdc]  # the animated mesh (README "Animated mesh")
