"""Stage ``masks``: foreground masks for the pre-scan and video images.

Video providers (drops_core.preprocess.masks.MASKS): ``scene`` (the scene's masks), ``flow`` (frame 0's scene mask —
or ``first_box`` — propagated by optical flow and GrabCut), ``sam2`` (SAM2 video predictor from
``sam2_checkpoint``, prompted with frame 0's mask), ``auto`` (scene masks where present, else ``flow``). Pre-scan:
the scene's masks, else plain-background keying (not with provider ``scene``).
Artifact: masks.parquet + masks/<split>_<frame>_<view>.exr (drops_core.formats.masks).
"""

from __future__ import annotations

from drops_core.formats.masks import write_masks
from drops_core.params.masks import Params
from drops_core.preprocess.masks import MASKS, prescan_masks

PROVIDERS = MASKS


def run(ctx):
    cfg: Params = ctx.config
    scene = ctx.scene
    video = [scene.video_frame(t) for t in range(scene.num_frames)]
    rows, used, video_conf = [], {}, []
    for split, views in (("prescan", scene.split("prescan")), ("video", video)):
        if split not in cfg.splits or not views:
            continue
        if split == "prescan":
            masks, conf, used[split] = prescan_masks(
                views, scene.background, cfg.provider == "scene", ctx.log, ctx.progress
            )
        else:
            masks, conf, used[split] = PROVIDERS.get(cfg.provider)(views, cfg, ctx.device, ctx.log, ctx.progress)
            video_conf = [float(c) for c in conf]
        rows += [(split, v.frame, v.view, m, c) for v, m, c in zip(views, masks, conf)]
    write_masks(ctx.out, rows)
    ctx.record(
        provider=used.get("video", used.get("prescan")),
        prescan_provider=used.get("prescan"),
        video_provider=used.get("video"),
        rows=len(rows),
        video_confidence_min=float(min(video_conf)) if video_conf else None,
    )
