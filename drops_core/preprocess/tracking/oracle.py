"""The ``oracle`` provider: the scene's ground-truth tracks projected into the video cameras (ablations only)."""

from __future__ import annotations

import numpy as np

from drops_core.errors import InputError
from drops_core.formats.tracks import Tracks2D
from drops_core.params.tracks import Params as TracksParams
from drops_core.preprocess.tracking.registry import TRACKERS, ProviderResult, TrackingInput


@TRACKERS.register("oracle")
def oracle_tracks(inp: TrackingInput, cfg: TracksParams) -> ProviderResult:
    """The scene's GT tracks visible at frame 0 projected into the video cameras (ablations only); the queries are
    their frame-0 projections, the confidence their visibility."""
    from drops_core.preprocess.metrics import project_gt_tracks

    inp.log.warning("tracks: provider 'oracle' uses GROUND-TRUTH tracks (ablations only)")
    scene = inp.scene
    gt = scene.load_gt_tracks()
    if gt is None:
        raise InputError(f"tracks provider 'oracle' needs {scene.root}/gt_tracks.parquet, which is absent")
    xyz, vis, _ = gt
    cams = [scene.video_frame(t).camera for t in range(scene.num_frames)]
    uv = project_gt_tracks(xyz, cams)
    if vis is None:
        vis = np.isfinite(uv).all(-1)
    sel = vis[0] & np.isfinite(uv[0]).all(-1)
    xy = np.nan_to_num(uv[:, sel]).astype(np.float32)
    vis = vis[:, sel]
    tracks = Tracks2D(xy, vis, vis.astype(np.float32), xy[0].copy(), np.arange(xy.shape[1], dtype=np.int64))
    return ProviderResult(tracks, oracle=True)
