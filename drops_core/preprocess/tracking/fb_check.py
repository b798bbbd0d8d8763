"""The long-range forward–backward check of tracks: every visible position at a frame t is tracked again, from t
back (or forward) to its query's frame; a track that does not come back to its query drifted on the way, and its
cell at t is no longer trusted."""

from __future__ import annotations

import numpy as np

from drops_core.formats.tracks import Tracks2D
from drops_core.preprocess.tracking.clip import TrackFrom


def round_trip_errors(tracks: Tracks2D, track_from: TrackFrom) -> np.ndarray:
    """[T, K] px: how far each visible cell (t, k), t ≠ its query frame, lands from its query when re-tracked from
    t to the query frame with ``track_from`` (all cells of frame t in one run, over the frames between t and their
    query frames); NaN for cells not visible and at the query frame."""
    num_frames, num_queries = tracks.visible.shape
    err = np.full((num_frames, num_queries), np.nan)
    for t in range(num_frames):
        sel = np.nonzero(tracks.visible[t] & (tracks.query_frame != t))[0]
        if not len(sel):
            continue
        qf = tracks.query_frame[sel].astype(np.int64)
        span = (int(min(qf.min(), t)), int(max(qf.max(), t)))
        back = track_from(t, tracks.xy[t, sel], span)  # [T, len(sel)] tracks from frame t
        err[t, sel] = np.linalg.norm(back.xy[qf, np.arange(len(sel))] - tracks.queries[sel], axis=1)
    return err


def drop_inconsistent(tracks: Tracks2D, errors: np.ndarray, max_px: float) -> Tracks2D:
    """``tracks`` with the cells whose round-trip error (:func:`round_trip_errors`) exceeds ``max_px`` not visible,
    confidence 0."""
    bad = np.nan_to_num(errors, nan=0.0) > max_px
    return Tracks2D(
        tracks.xy,
        tracks.visible & ~bad,
        np.where(bad, 0.0, tracks.confidence).astype(np.float32),
        tracks.queries,
        tracks.ids,
        tracks.query_frame,
    )


def checked(tracks: Tracks2D, track_from: TrackFrom, max_px: float) -> Tracks2D:
    """:func:`drop_inconsistent` of :func:`round_trip_errors` (``max_px`` ≤ 0: ``tracks`` as they are)."""
    if max_px <= 0:
        return tracks
    return drop_inconsistent(tracks, round_trip_errors(tracks, track_from), max_px)
