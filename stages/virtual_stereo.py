"""Stage ``virtual_stereo``: virtual stereo views of the pre-scan foreground Gaussians (paper Sec. 3.1).

Needs ``prescan_3dgs`` (gaussians.parquet). Writes (formats: drops_core.formats.views and .bbox) ``views.parquet``
(left cameras), per view ``view_{j:02d}.exr`` (R,G,B colour, A mask {0,1}, Z depth metres, 0 = none),
``features_{j:02d}.exr`` (only with a DINO checkpoint), ``bbox.json`` (the foreground box: min, max, centre,
diagonal, plus the margin-expanded box the cameras frame) and ``views.png`` (colour / mask / depth per view).
Lengths in params (baseline, margin, distance) are fractions of the box diagonal. The depth providers are
``PROVIDERS`` (drops_core.canonical.stereo.DEPTH).
"""

from __future__ import annotations

import torch

from drops_core.canonical.features import dino_features
from drops_core.canonical.preview import contact_sheet
from drops_core.canonical.stereo import DEPTH
from drops_core.canonical.views import build_virtual_views
from drops_core.formats.bbox import write_bbox
from drops_core.formats.views import write_view_images, write_views
from drops_core.gaussians import GaussianSet
from drops_core.io import write_png
from drops_core.params.virtual_stereo import Params

PROVIDERS = DEPTH


def run(ctx):
    cfg: Params = ctx.config
    torch.set_num_threads(cfg.torch_threads or torch.get_num_threads())  # 1: no spin-wait on shared cores
    gs = GaussianSet.load(ctx.input("prescan_3dgs") / "gaussians.parquet")
    vv = build_virtual_views(gs, cfg, background=ctx.scene.background, device=ctx.device, log=ctx.log)
    feats = dino_features(
        vv.colors, vv.masks, cfg.dino_checkpoint, cfg.dino_hub_dir, cfg.feature_dim, device=ctx.device, log=ctx.log
    )
    write_views(ctx.out / "views.parquet", vv.cams, vv.baseline)
    write_view_images(ctx.out, vv.colors, vv.masks, vv.depths, feats)
    write_bbox(ctx.out / "bbox.json", vv.box, vv.box.expanded(cfg.margin))
    write_png(ctx.out / "views.png", contact_sheet(vv.colors, vv.masks, vv.depths))
    ctx.record(
        provider=cfg.provider,
        num_views=len(vv.cams),
        placement=cfg.placement,
        baseline_m=vv.baseline,
        fg_pixels=vv.info["fg_pixels"],
        features=feats is not None,
        valid_fraction=[round(v, 4) for v in vv.info["valid_fraction"]],
        diagonal=vv.box.diagonal,
    )
