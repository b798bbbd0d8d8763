"""Stage ``depth``: metric depth for every video frame.

Providers (drops_core.preprocess.depth.DEPTH): ``scene`` (the scene's depth maps), ``stereo`` (SGBM on the video's
stereo pairs: rows view 0 = left and view 1 = right of the same frame), ``foundationstereo`` (the learned matcher
from ``checkpoint`` on those pairs), ``none`` (no depth: the depth and reprojection losses are disabled downstream),
``auto`` (scene if every frame has depth, else stereo if the scene has pairs, else none with a warning).
Artifact: depth.parquet + depth/<frame>.exr (drops_core.formats.depth).
"""

from __future__ import annotations

import numpy as np

from drops_core.formats.depth import write_depth
from drops_core.params.depth import Params
from drops_core.preprocess.depth import DEPTH, stereo_pairs

PROVIDERS = DEPTH


def run(ctx):
    cfg: Params = ctx.config
    num_frames = ctx.scene.num_frames
    video = [ctx.scene.video_frame(t) for t in range(num_frames)]
    used, depth_of = PROVIDERS.get(cfg.provider)(video, stereo_pairs(ctx.scene), cfg, ctx.device, ctx.log)
    if depth_of is None:
        maps = ((t, None) for t in range(num_frames))
    else:
        maps = ((t, depth_of(t)) for t in ctx.progress(range(num_frames), total=num_frames, desc="depth"))
    valid = write_depth(ctx.out, maps)
    ctx.record(
        provider=used,
        depth_losses="disabled" if used == "none" else "enabled",
        valid_fraction_mean=float(np.mean(valid)),
    )
