"""Stage ``depth``: metric depth for every video frame.

Providers: ``scene`` (the scene's depth maps), ``stereo`` (SGBM on the video's stereo pairs: rows view 0 = left and
view 1 = right of the same frame), ``foundationstereo`` (the learned matcher from ``checkpoint`` on those pairs),
``none`` (no depth: the depth and reprojection losses are disabled downstream), ``auto`` (scene if every frame has
depth, else stereo if the scene has pairs, else none with a warning).
Artifact: depth.parquet (frame, file or null, valid_fraction) + depth/<frame>.exr ([H, W] float32 z metres, 0 invalid).
"""

from __future__ import annotations

import numpy as np
import pyarrow as pa

from drops_core.errors import InputError
from drops_core.io import write_exr, write_table
from drops_core.preprocess.depth import stereo_depth

SCHEMA = pa.schema([("frame", pa.int32()), ("file", pa.string()), ("valid_fraction", pa.float32())])


def _pairs(scene):
    rows = {}
    for v in scene.split("video"):
        rows.setdefault(v.frame, {})[v.view] = v
    return {t: (r[0], r[1]) for t, r in rows.items() if 0 in r and 1 in r}


def run(ctx):
    p = ctx.params["provider"]
    T = ctx.scene.num_frames
    video = [ctx.scene.video_frame(t) for t in range(T)]
    pairs = _pairs(ctx.scene)
    if p == "auto":
        if all(v.depth is not None for v in video):
            p = "scene"
        elif len(pairs) == T:
            p = "stereo"
        else:
            p = "none"
            ctx.log.warning("depth: the scene has neither video depth maps nor stereo pairs -> provider 'none': the "
                            "depth and reprojection losses are DISABLED downstream")
    cols = {"frame": [], "file": [], "valid_fraction": []}
    if p == "none":
        if ctx.params["provider"] == "none":
            ctx.log.warning("depth: provider 'none': the depth and reprojection losses are DISABLED downstream")
        for t in range(T):
            cols["frame"].append(t); cols["file"].append(None); cols["valid_fraction"].append(0.0)
    else:
        if p == "scene" and any(v.depth is None for v in video):
            raise InputError("depth provider 'scene': the scene lacks depth for some video frames "
                             f"({sum(v.depth is None for v in video)} of {T}); use provider auto/stereo/none")
        if p in ("stereo", "foundationstereo") and len(pairs) < T:
            raise InputError(f"depth provider '{p}' needs a stereo pair (video rows view 0 and view 1) for every "
                             f"frame; the scene has {len(pairs)} of {T}")
        fn = None
        if p == "foundationstereo":
            from drops_core.preprocess.adapters import foundationstereo_disparity, require_checkpoint

            require_checkpoint("foundationstereo", ctx.params.get("checkpoint"))
            fn = lambda l, r: foundationstereo_disparity(l, r, ctx.params["checkpoint"], ctx.device)  # noqa: E731
        elif p not in ("scene", "stereo"):
            raise InputError(f"unknown depth provider '{p}' (known: auto, scene, stereo, foundationstereo, none)")
        for t in ctx.progress(range(T), total=T, desc="depth"):
            if p == "scene":
                d = video[t].load_depth()
            else:
                l, r = pairs[t]
                d = stereo_depth(l.load_image(), r.load_image(), l.camera, r.camera,
                                 max_disparity=ctx.params["max_disparity"], disparity_fn=fn)
            rel = f"depth/{t:04d}.exr"
            write_exr(ctx.out / rel, np.asarray(d, np.float32))
            cols["frame"].append(t); cols["file"].append(rel); cols["valid_fraction"].append(float((d > 0).mean()))
    write_table(ctx.out / "depth.parquet", cols, SCHEMA)
    ctx.record(provider=p, depth_losses="disabled" if p == "none" else "enabled",
               valid_fraction_mean=float(np.mean(cols["valid_fraction"])))
