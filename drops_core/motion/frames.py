"""The supervision of the motion fit, one :class:`FrameData` per video frame, built from the stage's inputs by
:func:`build_frames` (scene pixel convention, OpenCV cameras, metres)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from torch import Tensor


@dataclass
class FrameData:
    """Supervision for frame t (scene pixel convention, OpenCV cameras, metres)."""

    t: int
    image: Tensor  # [H, W, 3] in [0, 1]
    K: Tensor  # [3, 3] camera t
    w2c: Tensor  # [4, 4] camera t
    mask: Tensor | None = None  # [H, W] bool GT foreground
    depth: Tensor | None = None  # [H, W] metres, 0 = invalid
    depth_edges: Tensor | None = None  # [H, W] bool: depth discontinuities, left out of the depth loss
    video_K: Tensor | None = None  # [T, 3, 3] the video camera of every frame (the queries' reference cameras)
    video_w2c: Tensor | None = None  # [T, 4, 4]; None (either) -> no track terms
    query_xy: Tensor | None = None  # [K, 2] query pixels, each at its own query frame
    query_frame: Tensor | None = None  # [K] long: the frame each query is defined on (None: all at frame 0)
    query_frames: tuple[int, ...] = (0,)  # the distinct query frames, ascending
    track_xy: Tensor | None = None  # [K, 2] tracked pixels at frame t
    visible: Tensor | None = None  # [K] bool
    confidence: Tensor | None = None  # [K] in [0, 1]
    background: Tensor | None = None  # [3] render background (None = black)


def depth_edges(depth: np.ndarray, fx: float, footprints: float) -> np.ndarray:
    """[H, W] bool: the valid pixels of ``depth`` ([H, W], 0 = invalid) at a depth discontinuity.

    A pixel is at a discontinuity when a valid 8-neighbour differs from it by more than ``footprints`` pixel
    footprints (footprint = depth / fx, the pixel's size on the surface). There a point-sampled depth and an
    alpha-blended render of the same surfaces disagree by the gap between them, whatever the motion.
    """
    d = np.asarray(depth, np.float64)
    pad = np.pad(d, 1)
    jump = np.zeros_like(d)
    H, W = d.shape
    for dy in (-1, 0, 1):
        for dx in (-1, 0, 1):
            nb = pad[1 + dy : 1 + dy + H, 1 + dx : 1 + dx + W]
            jump = np.maximum(jump, np.where(nb > 0, np.abs(nb - d), 0.0))
    return (d > 0) & (jump > footprints * d / fx)


def build_frames(
    images,
    masks,
    depths,
    cameras,
    tracks=None,
    background=None,
    device="cpu",
    depth_edge_footprints: float | None = None,
) -> list[FrameData]:
    """Supervision for every video frame.

    images: list of [H, W, 3] float in [0, 1]; masks: list of [H, W] (float/bool) or None; depths: {t: [H, W]}
    (metres, 0 = invalid; empty = no depth); cameras: list of Camera (frame t); tracks: Tracks2D or None (each query
    at its own ``query_frame``); background: [3] or None. Where a mask is given the target image is composited over
    the background so the photometric loss sees only the object (the background is not modelled).
    ``depth_edge_footprints``: mark the depth discontinuities (:func:`depth_edges`, ``FrameData.depth_edges``), which
    the depth loss leaves out; None marks none.
    """
    bg = torch.tensor(background if background is not None else (0.0, 0.0, 0.0), dtype=torch.float32)
    video_K = torch.tensor(np.stack([c.K for c in cameras]), dtype=torch.float32)  # [T, 3, 3]
    video_w2c = torch.tensor(np.stack([c.w2c for c in cameras]), dtype=torch.float32)  # [T, 4, 4]
    query_frame = None if tracks is None else torch.as_tensor(np.asarray(tracks.query_frame), dtype=torch.long)
    frames = []
    for t, (img, cam) in enumerate(zip(images, cameras)):
        image = torch.as_tensor(np.asarray(img), dtype=torch.float32)
        given_mask = masks[t] if masks is not None else None
        mask = None if given_mask is None else torch.as_tensor(np.asarray(given_mask) > 0.5)
        if mask is not None:
            image = torch.where(mask[..., None], image, bg)
        depth = depths.get(t) if depths else None
        frame = FrameData(
            t=t,
            image=image,
            K=torch.tensor(cam.K, dtype=torch.float32),
            w2c=torch.tensor(cam.w2c, dtype=torch.float32),
            mask=mask,
            depth=None if depth is None else torch.as_tensor(depth, dtype=torch.float32),
            background=bg,
        )
        if depth is not None and depth_edge_footprints is not None:
            frame.depth_edges = torch.as_tensor(depth_edges(depth, float(cam.K[0, 0]), float(depth_edge_footprints)))
        if tracks is not None:
            frame.video_K, frame.video_w2c = video_K, video_w2c
            frame.query_xy = torch.as_tensor(tracks.queries, dtype=torch.float32)
            frame.query_frame = query_frame
            frame.query_frames = tuple(sorted({int(q) for q in query_frame.tolist()}))
            frame.track_xy = torch.as_tensor(tracks.xy[t], dtype=torch.float32)
            frame.visible = torch.as_tensor(tracks.visible[t])
            frame.confidence = torch.as_tensor(tracks.confidence[t], dtype=torch.float32)
        frames.append(_to(frame, device))
    return frames


def _to(fd: FrameData, device) -> FrameData:
    for k, v in vars(fd).items():
        if isinstance(v, torch.Tensor):
            setattr(fd, k, v.to(device))
    return fd
