"""The depth-aware tracker (:func:`track_points_depth`): every point carries a 3D position that moves with the local
rigid motion of the flow inside its surface; visibility is a depth test. Takes the tracks stage's flow fields and
its ``depth_tracker`` group."""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drops_core.formats.tracks import Tracks2D
from drops_core.params.tracks import DepthTracker
from drops_core.params.tracks import Params as TracksParams
from drops_core.preprocess import flow as flow_ops
from drops_core.preprocess.tracking.common import (
    inside,
    mask_distance,
    mask_ok,
    ncc,
    photo_ok,
    progress_steps,
    start_tracks,
)
from drops_core.preprocess.tracking.depth_geometry import (
    apply_rigid,
    depth_bilinear,
    edge_distance,
    initial_depth,
    kabsch,
    lift,
    neighbour_motion,
    project,
    sample_motion,
    visible_probability,
)


@dataclass
class _DepthVideo:
    """The per-frame inputs of the depth-aware tracker."""

    frames: list  # T [H, W, 3] uint8
    grays: list  # T [H, W] float32 grey levels
    depths: list  # T [H, W] float32 metres, 0 = invalid (non-finite and negative values zeroed)
    masks: list  # T [H, W] bool object masks, or None
    edges: list  # T [H, W] distance (px) to the silhouette or a depth edge (:func:`edge_distance`)
    intrinsics: list  # T (fx, fy, cx, cy)
    pixels: np.ndarray  # [H, W, 2] the pixel centres (x, y)
    window: np.ndarray  # [n, 2] pixel offsets of the motion-sample window
    window_radius: np.ndarray  # [n] their lengths

    @property
    def size(self) -> tuple[int, int]:
        return self.pixels.shape[1], self.pixels.shape[0]


@dataclass
class _DepthTracks:
    """The depth-aware tracker's state: the tracks so far and every point's 3D position."""

    res: Tracks2D
    positions: np.ndarray  # [K, 3] current 3D positions (camera frame of the last frame tracked)
    history: np.ndarray  # [T, K, 3] positions per frame (used from the frames where points were visible)
    last_seen: np.ndarray  # [K] frame where each point was last visible
    trust: np.ndarray  # [K] confidence factor set when a point is picked up again after an occlusion
    order: np.ndarray  # [K, K-1] the other points by 3D distance at frame 0, nearest first


@dataclass
class _MotionSamples:
    """Dense 3D correspondences of one step t → t+1: ``ok`` [H, W] usable pixels of frame t, ``src`` [H, W, 3]
    the pixels lifted with depth t, ``dst`` [H, W, 3] their flow targets lifted with depth t+1."""

    ok: np.ndarray
    src: np.ndarray
    dst: np.ndarray


def track_points_depth(
    frames, queries, depths, intrinsics, cfg: TracksParams, masks=None, progress=None, flow=None
) -> Tracks2D:
    """:func:`track_points` with metric depth maps (T [H, W] z metres, 0 = invalid) and pinhole ``intrinsics``
    ((fx, fy, cx, cy), or one tuple per frame). Every point carries a 3D position in the current camera's frame.
    The options are the flow fields of ``cfg`` and its ``depth_tracker`` group (below); ``flow``: the flow
    estimator (default a new one from ``cfg``).

    Per step t → t+1 (dense DIS flow both ways):

    * motion samples: pixels of frame t on the object, at least ``interior_px`` from its silhouette and from depth
      discontinuities, whose flow is forward–backward consistent and lands on valid depth; each gives a 3D
      correspondence (pixel lifted with depth t → flow target lifted with depth t+1). Flow is least reliable on
      the outline (it follows the silhouette, which slides over a turning surface), so points there move with
      the surface inside instead;
    * a point with ≥ ``min_samples`` samples on its surface within ``window`` px moves by their rigid fit (Kabsch);
      this includes points hidden just behind their own surface, which thus move with it;
    * a visible point without enough samples follows its own flow vector (``own_flow``) when that is consistent
      (forward–backward, photometrically, with its neighbours' motion in the image and in depth: a flow vector that
      lands on a surface much nearer or farther than the point is expected at was dragged by an occluder or slid
      off an outline);
    * every other (occluded) point takes the rigid motion, from the frame a where it was last visible to t+1,
      of its ``long_neighbours`` nearest points (3D distance at frame 0, so neighbourhoods follow the surface)
      that were visible at a and are tracked at t+1;
    * visibility: the point projects inside the image, onto (or within ``mask_margin`` of) the object mask, and
      passes the depth test (its depth within ``depth_tol`` footprints of the depth map's, with probability
      ≥ 0.5 over ``position_sigma`` px of position uncertainty); visible points at least ``snap_px`` from edges
      then take the depth map's depth, so depth errors do not accumulate.

    Confidence: the depth test's probability, halved for points placed by their neighbours' motion, and — once a
    point has been picked up again after an occlusion (``reacquire_trust``) — times the normalised
    cross-correlation (clipped to [0, 1]) of its 5×5 patch then with the one where it was last seen: its position
    drifted while hidden, and a point that comes back a few pixels off stays off, so downstream losses weighted by
    confidence should not trust it as much."""
    flow = flow if flow is not None else flow_ops.FlowEstimator(cfg.flow_method, iterations=cfg.flow_iterations)
    res = start_tracks(queries, len(frames))
    q = res.queries
    if len(q) == 0 or len(frames) < 2:
        return res
    video = _depth_video(frames, depths, intrinsics, masks, cfg.depth_tracker)
    state = _start_depth_tracks(res, q, video)
    for t in progress_steps(len(frames), progress):
        _depth_step(video, state, t, flow, cfg)
    res.confidence = res.confidence.astype(np.float32)
    return res


def _depth_video(frames, depths, intrinsics, masks, opts: DepthTracker) -> _DepthVideo:
    """The per-frame inputs: intrinsics per frame, depths cleaned, masks as bool, edge distances, grey levels."""
    num_frames = len(frames)
    h, w = frames[0].shape[:2]
    per_frame = (
        [tuple(map(float, intrinsics))] * num_frames
        if np.ndim(intrinsics[0]) == 0
        else [tuple(map(float, k)) for k in intrinsics]
    )
    clean = [np.nan_to_num(np.asarray(d, np.float32), nan=0.0, posinf=0.0, neginf=0.0) for d in depths]
    clean = [np.where(d > 0, d, 0.0).astype(np.float32) for d in clean]
    bool_masks = [None if masks is None or masks[t] is None else np.asarray(masks[t]) > 0.5 for t in range(num_frames)]
    r = int(opts.window)
    window = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1)), -1).reshape(-1, 2)  # [n, 2]
    yy, xx = np.mgrid[:h, :w]
    return _DepthVideo(
        frames=frames,
        grays=[flow_ops.to_gray(f).astype(np.float32) for f in frames],
        depths=clean,
        masks=bool_masks,
        edges=[edge_distance(clean[t], bool_masks[t], per_frame[t], opts.edge_fp) for t in range(num_frames)],
        intrinsics=per_frame,
        pixels=np.stack([xx, yy], -1).astype(np.float32),
        window=window,
        window_radius=np.linalg.norm(window, axis=1),
    )


def _start_depth_tracks(res: Tracks2D, q, video: _DepthVideo) -> _DepthTracks:
    """The queries lifted to 3D with frame 0's depth, and their frame-0 3D neighbour ranking."""
    num_frames, num_points = res.visible.shape
    positions = lift(q, initial_depth(video.depths[0], q), video.intrinsics[0])  # [K, 3]
    history = np.zeros((num_frames, num_points, 3))
    history[0] = positions
    order = np.argsort(np.linalg.norm(positions[:, None] - positions[None], axis=2), axis=1)[:, 1:]
    return _DepthTracks(
        res, positions, history, last_seen=np.zeros(num_points, np.int64), trust=np.ones(num_points), order=order
    )


def _depth_step(video: _DepthVideo, state: _DepthTracks, t: int, flow, cfg: TracksParams) -> None:
    """One step t → t+1 of the depth-aware tracker (see :func:`track_points_depth`); updates ``state``."""
    opts = cfg.depth_tracker
    f_fw = flow(video.frames[t], video.frames[t + 1])
    f_bw = flow(video.frames[t + 1], video.frames[t])
    mask_dist = mask_distance(video.masks[t + 1])
    samples = _motion_samples(video, t, f_fw, f_bw, cfg)
    moved = state.positions.copy()
    placed = _local_rigid_motion(video, state, t, samples, moved, opts)  # new position from a measurement
    if opts.own_flow:
        _own_flow(video, state, t, f_fw, f_bw, moved, placed, cfg)
    _move_with_neighbours(state, t, samples, moved, placed, opts)
    bad = ~np.isfinite(moved).all(1)
    moved[bad] = state.positions[bad]
    cam = video.intrinsics[t + 1]
    cur = state.res.xy[t]
    u = project(moved, cam)
    u = np.where(np.isfinite(u), u, cur)
    prob = visible_probability(video.depths[t + 1], moved, u, cam, opts.depth_tol, opts.position_sigma)
    ok = inside(u, *video.size) & (moved[:, 2] > 0) & (prob >= 0.5) & mask_ok(mask_dist, u, cfg.mask_margin)
    if opts.reacquire_trust:
        _reacquire(video, state, t, u, ok)
    _snap_to_depth(video, t, moved, u, ok, opts.snap_px)
    state.positions = moved
    state.history[t + 1] = moved
    state.last_seen = np.where(ok, t + 1, state.last_seen)
    state.res.xy[t + 1], state.res.visible[t + 1] = u, ok
    state.res.confidence[t + 1] = np.where(ok, prob * np.where(placed, 1.0, 0.5) * state.trust, 0.0)


def _motion_samples(video: _DepthVideo, t: int, f_fw, f_bw, cfg: TracksParams) -> _MotionSamples:
    """The dense motion samples of frame t: interior pixels (``interior_px`` from edges, on valid depth) whose
    flow is forward–backward consistent, photometrically consistent over 5×5 neighbourhoods (rejects flow dragged
    by an occluder) and lands on valid depth at least a pixel from the edges of frame t+1."""
    w, h = video.size
    pix = video.pixels
    d0, d1 = video.depths[t], video.depths[t + 1]
    tgt = pix + f_fw
    back = tgt + flow_ops.sample(f_bw, tgt.reshape(-1, 2)).reshape(h, w, 2)
    fb_ok = flow_ops.fb_consistent(
        np.linalg.norm(back - pix, axis=-1), np.linalg.norm(f_fw, axis=-1), cfg.fb_abs, cfg.fb_rel
    )
    z1 = depth_bilinear(d1, tgt.reshape(-1, 2)).reshape(h, w)
    e1 = flow_ops.sample(video.edges[t + 1], tgt.reshape(-1, 2)).reshape(h, w)
    g_back = cv2.remap(video.grays[t + 1], tgt[..., 0], tgt[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    photo = cv2.blur(np.abs(video.grays[t] - g_back), (5, 5)) <= cfg.photo_tol
    ok = (video.edges[t] >= cfg.depth_tracker.interior_px) & fb_ok & photo & (z1 > 0) & (e1 >= 1.0) & (d0 > 0)
    return _MotionSamples(ok, lift(pix, d0, video.intrinsics[t]), lift(tgt, z1, video.intrinsics[t + 1]))


def _local_rigid_motion(
    video: _DepthVideo, state: _DepthTracks, t: int, samples: _MotionSamples, moved, opts: DepthTracker
):
    """Points with at least ``min_samples`` motion samples on their surface (depth within ``surface_fp`` +
    ``surface_slope`` · offset footprints of theirs) in their window move by the samples' rigid fit: written into
    ``moved``. Returns [K] bool, the points so moved."""
    w, h = video.size
    depth = video.depths[t]
    positions = state.positions
    centre = np.round(state.res.xy[t]).astype(np.int64)
    window = centre[:, None] + video.window[None]  # [K, n, 2]
    in_image = (window[..., 0] >= 0) & (window[..., 0] < w) & (window[..., 1] >= 0) & (window[..., 1] < h)
    window = np.clip(window, 0, [w - 1, h - 1])
    px, py = window[..., 0], window[..., 1]
    footprint = np.maximum(positions[:, 2], 1e-6) / video.intrinsics[t][0]
    same = np.abs(depth[py, px] - positions[:, 2:3]) <= footprint[:, None] * (
        opts.surface_fp + opts.surface_slope * video.window_radius[None]
    )
    weights = (in_image & samples.ok[py, px] & same).astype(np.float64)
    R, cs, cd = kabsch(samples.src[py, px], samples.dst[py, px], weights)
    local = ((weights > 0).sum(1) >= opts.min_samples) & (positions[:, 2] > 0)
    moved[local] = apply_rigid(R[local], cs[local], cd[local], positions[local])
    return local


def _own_flow(video: _DepthVideo, state: _DepthTracks, t: int, f_fw, f_bw, moved, placed, cfg: TracksParams):
    """Points visible at t and not yet placed follow their own flow vector where it is consistent (forward–backward,
    in the image, on valid depth, photometrically), within ``agree_px`` of their neighbours' motion, and lands on
    a surface at the depth it is expected at (its neighbours' motion, else its own last depth; within
    ``agree_fp`` footprints): a flow vector dragged onto an occluder would otherwise glue the point to the
    occluder. Updates ``moved`` and ``placed`` in place."""
    opts = cfg.depth_tracker
    d0, d1, cam = video.depths[t], video.depths[t + 1], video.intrinsics[t + 1]
    cur, was = state.res.xy[t], state.res.visible[t]
    own = np.nonzero(was & ~placed)[0]
    if not len(own):
        return
    target, err, disp = flow_ops.forward_backward_error(cur[own], f_fw, f_bw)
    z_target = depth_bilinear(d1, target)
    z_start = depth_bilinear(d0, cur[own])
    consistent = (
        flow_ops.fb_consistent(err, disp, cfg.fb_abs, cfg.fb_rel) & (z_target > 0) & inside(target, *video.size)
    )
    consistent[consistent] &= photo_ok(
        video.grays[t], cur[own[consistent]], video.grays[t + 1], target[consistent], cfg.photo_tol
    )
    own_points = lift(target, z_target + np.where(z_start > 0, state.positions[own, 2] - z_start, 0.0), cam)
    nbr_points, has = neighbour_motion(
        own, placed & was, moved, state.history, state.res.visible, state.last_seen, state.order, opts.long_neighbours
    )
    ref_z = np.where(has, nbr_points[:, 2], state.positions[own, 2])
    image_agrees = np.linalg.norm(project(own_points, cam) - project(nbr_points, cam), axis=1) <= opts.agree_px
    agree = (consistent & (~has | image_agrees)) & (
        np.abs(own_points[:, 2] - ref_z) <= opts.agree_fp * np.maximum(ref_z, 1e-6) / cam[0]
    )
    moved[own[agree]] = own_points[agree]
    placed[own[agree]] = True


def _move_with_neighbours(state: _DepthTracks, t: int, samples: _MotionSamples, moved, placed, opts: DepthTracker):
    """The points not placed by a measurement (occluded, or unmeasured) take the rigid motion of their neighbours
    since they were last visible; those without any tracked neighbour (e.g. the whole queried side turned away)
    move with the nearest visible surface (3D) of this step. Updates ``moved`` in place."""
    rest = np.nonzero(~placed)[0]
    if not len(rest):
        return
    was = state.res.visible[t]
    nbr_points, has = neighbour_motion(
        rest, placed & was, moved, state.history, state.res.visible, state.last_seen, state.order, opts.long_neighbours
    )
    moved[rest[has]] = nbr_points[has]
    lone = rest[~has]
    if len(lone) and samples.ok.any():
        ys, xs = np.nonzero(samples.ok)
        moved[lone] = sample_motion(
            state.positions[lone], samples.src[ys, xs], samples.dst[ys, xs], opts.long_neighbours * 2
        )


def _reacquire(video: _DepthVideo, state: _DepthTracks, t: int, u, ok) -> None:
    """A point coming back from an occlusion drifted while hidden, and one that passes the depth test a few pixels
    off stays off for the rest of the video: its confidence factor (``trust``) from now on is how much its 5×5
    patch at ``u`` still looks like the one where it was last seen (normalised cross-correlation, clipped to
    [0, 1])."""
    back = np.nonzero(ok & ~state.res.visible[t])[0]
    if not len(back):
        return
    for a in np.unique(state.last_seen[back]):  # a: the frame where these points were last seen
        i = back[state.last_seen[back] == a]
        state.trust[i] = np.clip(ncc(video.grays[a], state.res.xy[a, i], video.grays[t + 1], u[i]), 0.0, 1.0)


def _snap_to_depth(video: _DepthVideo, t: int, moved, u, ok, snap_px: float) -> None:
    """Visible points at least ``snap_px`` from edges take the observed depth of frame t+1 along their viewing
    ray (``moved`` updated in place)."""
    snap = np.nonzero(ok & (flow_ops.sample(video.edges[t + 1], u) >= snap_px))[0]
    if len(snap):
        cam = video.intrinsics[t + 1]
        zb = depth_bilinear(video.depths[t + 1], u[snap])
        moved[snap] = lift(u[snap], np.where(zb > 0, zb, moved[snap, 2]), cam)
