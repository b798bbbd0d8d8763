"""Stage ``tracks``: foreground query points, on frame 0 and every ``query_every`` frames, tracked through every video
frame (forward and backward).

Providers (drops_core.preprocess.tracking.TRACKERS): ``opencv`` (chained DIS flow; with the depth artifact's metric
depth (``use_depth``, skipped when the depth provider is ``none``) each point carries a 3D position that moves with
the local rigid motion of the flow inside its surface (away from silhouettes and depth edges), occluded points with
that of their tracked neighbours, and its visibility is that position's depth test — see
:func:`~drops_core.preprocess.tracking.track_points_depth`, options in the ``depth_tracker`` param group; otherwise
forward–backward occlusion marking and 2D re-finding by long-range flow; CPU), ``cotracker`` / ``alltracker``
(learned trackers from ``checkpoint``), ``oracle`` (GT tracks projected into the video cameras — ablations only,
recorded ``oracle=True``). Queries: ``num_queries`` pixels spread over frame 0's mask (from the masks artifact) by
farthest-point sampling; at each later query frame (every ``query_every``) the mask pixels that no visible track
covers get queries at the same density (drops_core.preprocess.tracking.clip); each query is tracked to both ends of
the clip (``query_frame`` in the artifact).
Artifact: tracks.parquet and queries.parquet (drops_core.formats.tracks, drops_core.formats.queries) — pixels,
OpenCV pixel centres.
"""

from __future__ import annotations

import numpy as np

from drops_core.formats.depth import read_depth
from drops_core.formats.masks import read_masks
from drops_core.formats.tracks import write_tracks
from drops_core.params.tracks import Params
from drops_core.preprocess.tracking import TRACKERS, TrackingInput

PROVIDERS = TRACKERS


def run(ctx):
    cfg: Params = ctx.config
    num_frames = ctx.scene.num_frames
    video = [ctx.scene.video_frame(t) for t in range(num_frames)]
    masks = read_masks(ctx.input("masks"), split="video")
    inp = TrackingInput(
        ctx.scene,
        [masks.get(("video", v.frame, v.view)) for v in video],
        lambda: read_depth(ctx.input("depth")),
        ctx.device,
        ctx.log,
        ctx.progress,
    )
    result = PROVIDERS.get(cfg.provider)(inp, cfg)
    tracks = result.tracks
    write_tracks(ctx.out, tracks)
    ctx.record(
        provider=cfg.provider,
        mode=result.mode,
        oracle=result.oracle,
        num_queries=int(len(tracks.queries)),
        queries_per_frame={str(int(q)): int((tracks.query_frame == q).sum()) for q in np.unique(tracks.query_frame)},
        frames=num_frames,
        visible_fraction=float(tracks.visible.mean()),
    )
