"""Queries through the clip: frame 0 is queried, and again every ``query_every`` frames on the mask pixels that no
track visible there already covers; every query is tracked forward and backward (the reversed video) to both ends
of the clip.

*Covers*: a pixel is covered at frame q when a track visible at q lies within the **query spacing** of it — the
median distance from a frame-0 query to its nearest other frame-0 query (for farthest-point samples about the
radius within which every mask pixel of frame 0 has a query). *Budget*: ``num_queries`` is frame 0's; a later
query frame gets the same density, (its uncovered mask pixels) · (frame-0 queries / frame-0 mask pixels)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from drops_core.formats.tracks import Tracks2D, concat_tracks
from drops_core.preprocess.tracking.queries import sample_queries

# (query frame q, queries [K, 2] at q, span (first, last) of frames to track) → Tracks2D of all T frames
TrackFrom = Callable[[int, np.ndarray, tuple[int, int]], Tracks2D]


def query_frames(num_frames: int, every: int) -> list[int]:
    """The query frames: 0, every, 2·every, … below ``num_frames`` (only 0 when ``every`` ≤ 0)."""
    return list(range(0, num_frames, every)) if every > 0 else [0]


def query_spacing(queries: np.ndarray) -> float:
    """The median distance (px) from each of ``queries`` [K, 2] to its nearest other one (inf for fewer than 2)."""
    from scipy.spatial import cKDTree

    if len(queries) < 2:
        return float("inf")
    d, _ = cKDTree(queries).query(queries, k=2)
    return float(np.median(d[:, 1]))


def uncovered(points: np.ndarray, tracks: Tracks2D, q: int, spacing: float) -> np.ndarray:
    """[N] bool: which of ``points`` [N, 2] (pixels at frame q) are farther than ``spacing`` from every track
    visible at q."""
    from scipy.spatial import cKDTree

    seen = tracks.xy[q][tracks.visible[q]]  # [M, 2]
    if len(seen) == 0 or len(points) == 0:
        return np.ones(len(points), bool)
    d, _ = cKDTree(seen).query(points, k=1)
    return d > spacing


@dataclass
class MaskQueries:
    """Queries on the masks: frame 0's by :func:`sample_queries`, a later frame's spread the same way over its
    uncovered mask pixels at frame 0's density (seed ``seed + q``)."""

    masks: list  # T [H, W] masks (None where absent)
    num_queries: int
    seed: int
    spacing: float = float("inf")
    density: float = 0.0  # frame-0 queries per frame-0 mask pixel

    def first(self) -> np.ndarray:
        queries = sample_queries(self.masks[0], self.num_queries, seed=self.seed)
        self.spacing = query_spacing(queries)
        self.density = len(queries) / max(int((np.asarray(self.masks[0]) > 0.5).sum()), 1)
        return queries

    def later(self, q: int, tracks: Tracks2D) -> np.ndarray:
        """[k, 2] new queries at frame q on its mask pixels no visible track covers."""
        if self.masks[q] is None:
            return np.zeros((0, 2), np.float32)
        ys, xs = np.nonzero(np.asarray(self.masks[q]) > 0.5)
        free = uncovered(np.stack([xs, ys], 1).astype(np.float32), tracks, q, self.spacing)
        region = np.zeros(np.shape(self.masks[q]), bool)
        region[ys[free], xs[free]] = True
        k = int(round(free.sum() * self.density))
        return sample_queries(region, k, seed=self.seed + q) if k > 0 else np.zeros((0, 2), np.float32)


def track_through_clip(track_from: TrackFrom, sampler, num_frames: int, every: int) -> Tracks2D:
    """Tracks of ``sampler.first()`` from frame 0, then of ``sampler.later(q, tracks so far)`` from every later
    query frame q (:func:`query_frames`), each over the whole clip; queries in that order, ids 0 … K−1."""
    parts = [track_from(0, sampler.first(), (0, num_frames - 1))]
    for q in query_frames(num_frames, every)[1:]:
        new = sampler.later(q, concat_tracks(parts))
        if len(new):
            parts.append(track_from(q, new, (0, num_frames - 1)))
    return concat_tracks(parts)


def both_ways(run: Callable[[list[int], np.ndarray], Tracks2D], num_frames: int, q: int, queries, span) -> Tracks2D:
    """Tracks of ``queries`` (at frame q) over frames span = (first, last) ∋ q: ``run(order, queries)`` (tracks over
    the frames ``order``, queries at order[0]) forward q … last and backward q … first (the reversed video);
    frames outside the span stay at 0, not visible. ``query_frame`` q."""
    first, last = span
    fwd = run(list(range(q, last + 1)), queries)
    k = fwd.visible.shape[1]
    xy = np.zeros((num_frames, k, 2), np.float32)
    vis = np.zeros((num_frames, k), bool)
    conf = np.zeros((num_frames, k), np.float32)
    xy[q : last + 1], vis[q : last + 1], conf[q : last + 1] = fwd.xy, fwd.visible, fwd.confidence
    if first < q:
        bwd = run(list(range(q, first - 1, -1)), queries)
        xy[first : q + 1], vis[first : q + 1], conf[first : q + 1] = (
            bwd.xy[::-1],
            bwd.visible[::-1],
            bwd.confidence[::-1],
        )
    return Tracks2D(xy, vis, conf, fwd.queries, fwd.ids, np.full(k, q, np.int32))
