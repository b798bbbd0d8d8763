"""The learned providers ``cotracker`` and ``alltracker`` (models from ``checkpoint``, run by
drops_core.preprocess.adapters); queries through the clip as the opencv provider's, each query frame passed to the
model (CoTracker takes (t, x, y) queries and tracks backward itself; AllTracker runs from the query frame on the
video and on the reversed video)."""

from __future__ import annotations

import numpy as np

from drops_core.formats.tracks import Tracks2D
from drops_core.params.tracks import Params as TracksParams
from drops_core.preprocess.tracking.clip import MaskQueries, track_through_clip
from drops_core.preprocess.tracking.fb_check import checked
from drops_core.preprocess.tracking.registry import TRACKERS, ProviderResult, TrackingInput, video_frames


def _learned(inp: TrackingInput, cfg: TracksParams, adapter) -> ProviderResult:
    frames = video_frames(inp)

    def track_from(q: int, queries, span) -> Tracks2D:  # the model tracks the whole clip whatever the span
        xy, vis, conf = adapter(frames, queries, cfg.checkpoint, inp.device, query_frame=q)
        k = len(queries)
        return Tracks2D(xy, vis, conf, queries, np.arange(k, dtype=np.int64), np.full(k, q, np.int32))

    sampler = MaskQueries(inp.masks, cfg.num_queries, cfg.seed)
    tracks = track_through_clip(track_from, sampler, len(frames), cfg.query_every)
    return ProviderResult(checked(tracks, track_from, cfg.fb_check_px))


@TRACKERS.register("cotracker")
def cotracker_tracks(inp: TrackingInput, cfg: TracksParams) -> ProviderResult:
    """CoTracker from ``checkpoint`` (drops_core.preprocess.adapters)."""
    from drops_core.preprocess import adapters

    return _learned(inp, cfg, adapters.cotracker_tracks)


@TRACKERS.register("alltracker")
def alltracker_tracks(inp: TrackingInput, cfg: TracksParams) -> ProviderResult:
    """AllTracker from ``checkpoint`` (drops_core.preprocess.adapters)."""
    from drops_core.preprocess import adapters

    return _learned(inp, cfg, adapters.alltracker_tracks)
