"""Stage ``masks``: foreground masks for the pre-scan and video images.

Providers: ``scene`` (the scene's masks), ``flow`` (video: frame 0's scene mask — or ``first_box`` — propagated by
optical flow and GrabCut; pre-scan: scene masks, else plain-background keying), ``sam2`` (SAM2 video predictor from
``sam2_checkpoint``, prompted with frame 0's mask), ``auto`` (scene masks where present, else ``flow``).
Artifact: masks.parquet (split, frame, view, file, confidence) + masks/<split>_<frame>_<view>.exr ([H, W] float32).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from drops_core.errors import InputError
from drops_core.io import write_exr, write_table
from drops_core.preprocess import masks as M

SCHEMA = pa.schema([("split", pa.string()), ("frame", pa.int32()), ("view", pa.int32()), ("file", pa.string()),
                    ("confidence", pa.float32())])


def _first_mask(ctx, v0):
    box = ctx.params.get("first_box")
    if box is not None:
        return M.mask_from_box(v0.load_image(), box).astype(np.float32), "box"
    if v0.mask is None:
        raise InputError(f"masks provider '{ctx.params['provider']}' needs frame 0's video mask (scene row "
                         f"video/{v0.frame}/{v0.view} has none) or a box: --set masks.first_box=[x0,y0,x1,y1]")
    return v0.load_mask().astype(np.float32), "scene"


def _video(ctx, views):
    p = ctx.params["provider"]
    have = all(v.mask is not None for v in views)
    if p == "scene" or (p == "auto" and have):
        if not have:
            raise InputError("masks provider 'scene': the scene lacks video masks; use provider auto/flow/sam2")
        return [v.load_mask().astype(np.float32) for v in views], np.ones(len(views), np.float32), "scene"
    if p == "auto":
        ctx.log.warning("masks: the scene has no masks for every video frame; propagating frame 0's mask by "
                        "optical flow (provider flow)")
    frames = [v.load_image() for v in views]
    first, src = _first_mask(ctx, views[0])
    if p == "sam2":
        from drops_core.preprocess.adapters import sam2_video_masks

        out = sam2_video_masks(frames, first, ctx.params.get("sam2_checkpoint"), ctx.params.get("sam2_config"),
                               ctx.device)
        return list(out), np.ones(len(views), np.float32), "sam2"
    out, conf = M.propagate_masks(frames, first, method=ctx.params["flow_method"], refine=ctx.params["refine"],
                                  progress=ctx.progress)
    return list(out), conf, f"flow (first mask from {src})"


def _prescan(ctx, views):
    if all(v.mask is not None for v in views):
        return [v.load_mask().astype(np.float32) for v in views], np.ones(len(views), np.float32), "scene"
    if ctx.params["provider"] == "scene":
        raise InputError("masks provider 'scene': the scene lacks pre-scan masks; use provider auto/flow")
    if ctx.scene.background is None:
        raise InputError("masks: the scene has no pre-scan masks and no plain background colour to key out; add "
                         "masks to cameras.parquet or use provider sam2")
    ctx.log.warning("masks: no pre-scan masks in the scene; keying out the plain background %s",
                    ctx.scene.background)
    out = [v.load_mask().astype(np.float32) if v.mask is not None
           else M.mask_from_background(v.load_image(), ctx.scene.background).astype(np.float32)
           for v in ctx.progress(views, desc="masks prescan")]
    return out, np.ones(len(views), np.float32), "background key"


def run(ctx):
    cols = {f.name: [] for f in SCHEMA}
    used = {}
    video = [ctx.scene.video_frame(t) for t in range(ctx.scene.num_frames)]
    for split, views, fn in (("prescan", ctx.scene.split("prescan"), _prescan), ("video", video, _video)):
        if split not in ctx.params["splits"] or not views:
            continue
        masks, conf, used[split] = fn(ctx, views)
        for v, m, c in zip(views, masks, conf):
            rel = f"masks/{split}_{v.frame:04d}_{v.view:02d}.exr"
            write_exr(ctx.out / rel, np.clip(np.asarray(m, np.float32), 0.0, 1.0))
            for k, val in (("split", split), ("frame", v.frame), ("view", v.view), ("file", rel),
                           ("confidence", float(c))):
                cols[k].append(val)
    write_table(ctx.out / "masks.parquet", cols, SCHEMA)
    vc = [c for s, c in zip(cols["split"], cols["confidence"]) if s == "video"]
    ctx.record(provider=used.get("video", used.get("prescan")), prescan_provider=used.get("prescan"),
               video_provider=used.get("video"), rows=len(cols["file"]),
               video_confidence_min=float(min(vc)) if vc else None)
