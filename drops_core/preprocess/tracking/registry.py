"""The ``tracks`` stage's provider registry (:data:`TRACKERS`), what a provider is given (:class:`TrackingInput`)
and what it returns (:class:`ProviderResult`: the :class:`~drops_core.formats.tracks.Tracks2D` and how they were
made)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from drops_core.errors import InputError
from drops_core.formats.tracks import Tracks2D
from drops_core.params.tracks import Params as TracksParams
from drops_core.preprocess.tracking.queries import sample_queries
from drops_core.registry import Registry

TRACKERS = Registry("tracks")


@dataclass
class TrackingInput:
    """What a tracks provider may use: the scene, the masks artifact's video masks (one per frame, None where
    absent), the depth artifact (read on demand: {frame: [H, W] metres}), the torch device, log and progress."""

    scene: object
    masks: list
    read_depth: Callable[[], dict]
    device: str
    log: object
    progress: Callable | None = None


@dataclass
class ProviderResult:
    """A provider's tracks; ``mode``: the opencv tracker used ("depth" | "2d", else None); ``oracle``: the tracks
    are ground truth."""

    tracks: Tracks2D
    mode: str | None = None
    oracle: bool = False


def frame0_queries_and_frames(inp: TrackingInput, cfg: TracksParams):
    """Queries sampled on frame 0's mask ([K, 2] float32), and the video frames (T [H, W, 3] uint8)."""
    if inp.masks[0] is None:
        raise InputError("tracks: the masks artifact has no frame-0 video mask to sample queries on")
    queries = sample_queries(inp.masks[0], cfg.num_queries, seed=cfg.seed)
    frames = [inp.scene.video_frame(t).load_image() for t in range(inp.scene.num_frames)]
    return queries, frames
