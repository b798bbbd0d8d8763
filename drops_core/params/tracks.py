"""Params of stage ``tracks`` (stages/tracks.py): 2D tracks of foreground queries (frame 0, and every
``query_every`` frames where no track covers the mask) through the whole video.

Both opencv trackers (drops_core.preprocess.tracking) take the flow fields (``flow_method`` … ``photo_tol``); the
2D-only tracker also ``refind`` and ``neighbours``, the depth-aware one its ``depth_tracker`` group (lengths in
pixels, depths in pixel footprints z / fx)."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Annotated

from drops_core.bounds import Positive, PositiveCount, Range, Rate, Seed, Steps


@dataclass(frozen=True, kw_only=True)
class DepthTracker:
    # radius (px) of the neighbourhood whose flow, lifted to 3D, gives a point's local rigid motion
    window: Annotated[int, Range(1, 256, integer=True)] = 5
    interior_px: Rate = 2.0  # pixels closer than this to the silhouette or a depth edge are no motion samples
    edge_fp: Positive = 4.0  # a depth jump over this many footprints between neighbouring pixels is a depth edge
    surface_fp: Rate = 3.0  # a sample is on the point's surface: depth within surface_fp + surface_slope · offset (px)
    surface_slope: Rate = 3.0  # see surface_fp (footprints per pixel of offset)
    min_samples: PositiveCount = 6  # samples a point needs to move by their rigid fit
    # points without enough samples move with this many nearest (3D, frame 0) points
    long_neighbours: PositiveCount = 16
    depth_tol: Rate = 3.0  # the visibility test's depth tolerance, footprints
    position_sigma: Rate = 0.7  # the position uncertainty (px) the visibility test averages over
    snap_px: Rate = 2.0  # visible points at least this far (px) from edges take the depth map's depth
    own_flow: bool = True  # a visible point without enough samples may follow its own (consistent) flow vector
    agree_px: Rate = 2.0  # own_flow: within this many px of its neighbours' motion
    agree_fp: Rate = 6.0  # own_flow: landing within this many footprints of the depth that motion predicts
    reacquire_trust: bool = True  # confidence of points found again after an occlusion × how alike they still look


@dataclass(frozen=True, kw_only=True)
class Params:
    provider: str  # opencv (chained flow) | cotracker | alltracker | oracle (GT tracks: ablations only)
    num_queries: PositiveCount  # query pixels spread over frame 0's mask (later query frames: the same density)
    checkpoint: str | None  # providers cotracker/alltracker: the model's checkpoint file
    seed: Seed = 0  # seed of the queries' farthest-point sampling
    # query frame 0 and again every query_every frames, on the mask pixels no visible track covers (0: frame 0 only)
    query_every: Steps = 10
    # a visible cell re-tracked to its query frame that lands farther than this (px) from the query is dropped (0: off)
    fb_check_px: Rate = 1.5
    use_masks: bool = True  # provider opencv: a point off the frame's object mask is occluded
    use_depth: bool = True  # provider opencv: the depth artifact drives the depth-aware tracker (when it has depth)
    flow_method: str = "dis"  # provider opencv: dense optical flow, dis | farneback
    flow_iterations: Steps = 2  # provider opencv: DIS residual re-estimation passes per step
    fb_abs: Rate = 1.0  # forward-backward tolerance of a flow vector: fb_abs + fb_rel · |motion| (px)
    fb_rel: Rate = 0.05  # see fb_abs
    mask_margin: Rate = 1.5  # a point further than this (px) outside the frame's object mask is occluded
    # max mean |Δ grey| (0-255) between 5×5 patches for a flow step to count
    photo_tol: Annotated[float, Range(0, 255)] = 20.0
    refind: bool = True  # 2D tracker: re-find occluded points by long-range flow from where they were last seen
    # 2D tracker: occluded points move with the median motion of this many nearest visible
    neighbours: PositiveCount = 8
    depth_tracker: DepthTracker = field(default_factory=DepthTracker)  # the depth-aware tracker's options
