"""The learned providers ``cotracker`` and ``alltracker`` (models from ``checkpoint``, run by
drops_core.preprocess.adapters)."""

from __future__ import annotations

import numpy as np

from drops_core.formats.tracks import Tracks2D
from drops_core.params.tracks import Params as TracksParams
from drops_core.preprocess.tracking.registry import TRACKERS, ProviderResult, TrackingInput, frame0_queries_and_frames


def _learned(inp: TrackingInput, cfg: TracksParams, adapter) -> ProviderResult:
    queries, frames = frame0_queries_and_frames(inp, cfg)
    xy, vis, conf = adapter(frames, queries, cfg.checkpoint, inp.device)
    return ProviderResult(Tracks2D(xy, vis, conf, queries, np.arange(len(queries), dtype=np.int64)))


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
