"""The ``opencv`` provider: chained DIS flow, depth-aware when the depth artifact has every frame."""

from __future__ import annotations

from drops_core.params.tracks import Params as TracksParams
from drops_core.preprocess.tracking.depth_aware import track_points_depth
from drops_core.preprocess.tracking.flow2d import track_points
from drops_core.preprocess.tracking.registry import TRACKERS, ProviderResult, TrackingInput, frame0_queries_and_frames


@TRACKERS.register("opencv")
def opencv_tracks(inp: TrackingInput, cfg: TracksParams) -> ProviderResult:
    """Chained DIS flow: :func:`track_points_depth` when the depth artifact has every frame (and ``use_depth``),
    else :func:`track_points`; the masks artifact's masks gate visibility when ``use_masks``."""
    queries, frames = frame0_queries_and_frames(inp, cfg)
    depth = inp.read_depth() if cfg.use_depth else {}
    masks = inp.masks if cfg.use_masks else None
    num_frames = len(frames)
    if depth and all(t in depth for t in range(num_frames)):
        cams = [inp.scene.video_frame(t).camera for t in range(num_frames)]
        intrinsics = [(c.fx, c.fy, c.cx, c.cy) for c in cams]
        tracks = track_points_depth(
            frames, queries, [depth[t] for t in range(num_frames)], intrinsics, cfg, masks=masks, progress=inp.progress
        )
        return ProviderResult(tracks, mode="depth")
    return ProviderResult(track_points(frames, queries, cfg, masks=masks, progress=inp.progress), mode="2d")
