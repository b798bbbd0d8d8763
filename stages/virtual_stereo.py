"""Stage ``virtual_stereo``: virtual stereo views of the pre-scan foreground Gaussians (paper Sec. 3.1).

Needs ``prescan_3dgs`` (gaussians.parquet). Writes ``views.parquet`` (left cameras, drops_core.canonical.grids
VIEW_SCHEMA), per view ``view_{j:02d}.exr`` (R,G,B colour, A mask {0,1}, Z depth metres, 0 = none),
``features_{j:02d}.exr`` (only with a DINO checkpoint), ``bbox.json`` (the foreground box: min, max, centre,
diagonal, plus the margin-expanded box the cameras frame) and ``views.png`` (colour / mask / depth per view).
Lengths in params (baseline, margin, distance) are fractions of the box diagonal.
"""

from __future__ import annotations

import json

import numpy as np
import torch

from drops_core.canonical.features import dino_features
from drops_core.canonical.grids import write_views
from drops_core.canonical.preview import contact_sheet
from drops_core.canonical.views import build_virtual_views
from drops_core.gaussians import GaussianSet
from drops_core.io import write_exr, write_png
from drops_core.params.virtual_stereo import Params


def run(ctx):
    cfg: Params = ctx.config
    torch.set_num_threads(cfg.torch_threads or torch.get_num_threads())  # 1: no spin-wait on shared cores
    gs = GaussianSet.load(ctx.input("prescan_3dgs") / "gaussians.parquet")
    vv = build_virtual_views(
        gs, num_views=cfg.num_views, placement=cfg.placement, resolution=cfg.resolution, baseline=cfg.baseline,
        provider=cfg.provider, fg_threshold=cfg.fg_threshold, margin=cfg.margin, distance=cfg.distance,
        alpha_threshold=cfg.alpha_threshold, bbox_quantile=cfg.bbox_quantile, render_depth=cfg.render_depth,
        sgbm_block=cfg.sgbm_block, checkpoint=cfg.checkpoint, background=ctx.scene.background, device=ctx.device,
        log=ctx.log)
    feats = dino_features(vv.colors, vv.masks, cfg.dino_checkpoint, cfg.dino_hub_dir, cfg.feature_dim,
                          device=ctx.device, log=ctx.log)
    write_views(ctx.out / "views.parquet", vv.cams, vv.baseline)
    for j in range(len(vv.cams)):
        arr = np.concatenate([vv.colors[j], vv.masks[j][..., None], vv.depths[j][..., None]], -1)
        write_exr(ctx.out / f"view_{j:02d}.exr", arr, ("R", "G", "B", "A", "Z"))
        if feats is not None:
            write_exr(ctx.out / f"features_{j:02d}.exr", feats[j], tuple(f"f{k:03d}" for k in range(feats.shape[-1])))
    box = vv.box.as_json()
    box["camera_box"] = vv.box.expanded(cfg.margin).as_json()
    (ctx.out / "bbox.json").write_text(json.dumps(box, indent=2) + "\n")
    write_png(ctx.out / "views.png", contact_sheet(vv.colors, vv.masks, vv.depths))
    ctx.record(provider=cfg.provider, num_views=len(vv.cams), placement=cfg.placement,
               baseline_m=vv.baseline, fg_pixels=vv.info["fg_pixels"], features=feats is not None,
               valid_fraction=[round(v, 4) for v in vv.info["valid_fraction"]], diagonal=vv.box.diagonal)
