"""The ``tracks`` stage's provider registry (:data:`TRACKERS`), what a provider is given (:class:`TrackingInput`)
and what it returns (:class:`ProviderResult`: the :class:`~drops_core.formats.tracks.Tracks2D` and how they were
made)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

from drops_core.errors import InputError
from drops_core.formats.tracks import Tracks2D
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


def video_frames(inp: TrackingInput) -> list:
    """The video frames (T [H, W, 3] uint8); raises when the masks artifact has no frame-0 mask to query on."""
    if inp.masks[0] is None:
        raise InputError("tracks: the masks artifact has no frame-0 video mask to sample queries on")
    return [inp.scene.video_frame(t).load_image() for t in range(inp.scene.num_frames)]
