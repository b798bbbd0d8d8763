"""The ``opencv`` provider: chained DIS flow, depth-aware when the depth artifact has every frame; queries through
the clip (:mod:`~drops_core.preprocess.tracking.clip`)."""

from __future__ import annotations

from dataclasses import dataclass

from drops_core.formats.tracks import Tracks2D
from drops_core.params.tracks import Params as TracksParams
from drops_core.preprocess import flow as flow_ops
from drops_core.preprocess.tracking.clip import MaskQueries, both_ways, track_through_clip
from drops_core.preprocess.tracking.common import CachedFlow
from drops_core.preprocess.tracking.depth_aware import track_points_depth
from drops_core.preprocess.tracking.fb_check import checked
from drops_core.preprocess.tracking.flow2d import track_points
from drops_core.preprocess.tracking.registry import TRACKERS, ProviderResult, TrackingInput, video_frames


@dataclass
class OpenCVClip:
    """The clip an opencv tracker runs on, in any frame order: frames, masks (None: not used), depths and
    intrinsics (None: the 2D tracker), one flow cache for every run."""

    frames: list  # T [H, W, 3] uint8
    masks: list | None  # T [H, W] or None
    depths: list | None  # T [H, W] metres, or None
    intrinsics: list | None  # T (fx, fy, cx, cy), or None
    cfg: TracksParams
    flow: CachedFlow
    progress: object = None  # wraps the first run's steps (the frame-0 queries forward)

    @property
    def mode(self) -> str:
        return "2d" if self.depths is None else "depth"

    def run(self, order: list[int], queries) -> Tracks2D:
        """Tracks of ``queries`` (pixels at frame order[0]) over the frames ``order``."""
        pick = lambda seq: None if seq is None else [seq[t] for t in order]  # noqa: E731
        progress, self.progress = self.progress, None
        frames, masks = pick(self.frames), pick(self.masks)
        if self.depths is None:
            return track_points(frames, queries, self.cfg, masks=masks, progress=progress, flow=self.flow)
        return track_points_depth(
            frames, queries, pick(self.depths), pick(self.intrinsics), self.cfg, masks, progress, self.flow
        )

    def track_from(self, q: int, queries, span: tuple[int, int]) -> Tracks2D:
        return both_ways(self.run, len(self.frames), q, queries, span)


def opencv_clip(inp: TrackingInput, cfg: TracksParams, frames: list) -> OpenCVClip:
    """:func:`track_points_depth` when the depth artifact has every frame (and ``use_depth``), else
    :func:`track_points`; the masks artifact's masks gate visibility when ``use_masks``."""
    depth = inp.read_depth() if cfg.use_depth else {}
    masks = inp.masks if cfg.use_masks else None
    num_frames = len(frames)
    flow = CachedFlow(flow_ops.FlowEstimator(cfg.flow_method, iterations=cfg.flow_iterations))
    if depth and all(t in depth for t in range(num_frames)):
        cams = [inp.scene.video_frame(t).camera for t in range(num_frames)]
        intrinsics = [(c.fx, c.fy, c.cx, c.cy) for c in cams]
        depths = [depth[t] for t in range(num_frames)]
        return OpenCVClip(frames, masks, depths, intrinsics, cfg, flow, inp.progress)
    return OpenCVClip(frames, masks, None, None, cfg, flow, inp.progress)


@TRACKERS.register("opencv")
def opencv_tracks(inp: TrackingInput, cfg: TracksParams) -> ProviderResult:
    """Chained DIS flow (:func:`opencv_clip`) from frame 0's queries and every ``query_every`` frames' (on the
    masks artifact's masks), checked forward–backward (``fb_check_px``)."""
    frames = video_frames(inp)
    clip = opencv_clip(inp, cfg, frames)
    sampler = MaskQueries(inp.masks, cfg.num_queries, cfg.seed)
    tracks = track_through_clip(clip.track_from, sampler, len(frames), cfg.query_every)
    tracks = checked(tracks, clip.track_from, cfg.fb_check_px)
    return ProviderResult(tracks, mode=clip.mode)
