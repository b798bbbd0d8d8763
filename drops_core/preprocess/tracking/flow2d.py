"""The 2D-only tracker (:func:`track_points`): chained dense optical flow with forward–backward occlusion marking,
occluded points carried by their visible neighbours, and re-finding by long-range flow. Takes the tracks stage's
flow fields (``flow_method`` … ``photo_tol``) and ``refind`` / ``neighbours``."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from drops_core.formats.tracks import Tracks2D
from drops_core.params.tracks import Params as TracksParams
from drops_core.preprocess import flow as flow_ops
from drops_core.preprocess.tracking.common import flow_ok, mask_distance, photo_ok, progress_steps, start_tracks


@dataclass
class _FlowVideo:
    """The 2D tracker's inputs: the frames, their grey levels, the flow estimator, the image size (w, h) and the
    tracks Params."""

    frames: list
    grays: list
    flow: flow_ops.FlowEstimator
    size: tuple[int, int]
    cfg: TracksParams


def track_points(frames, queries: np.ndarray, cfg: TracksParams, masks=None, progress=None, flow=None) -> Tracks2D:
    """Track ``queries`` ([K, 2] pixels at frame 0) through ``frames`` (list of T [H, W, 3] uint8 images).

    Frame-to-frame flow is chained; a step whose forward–backward round trip fails, or that lands outside the
    image or (if ``masks``, T [H, W]) the object's mask, or whose 5×5 patches disagree (``photo_tol``), marks the
    point occluded. Occluded points follow the median motion of their ``neighbours`` nearest visible points and
    (``refind``) are re-found when the long-range flow from their last visible frame is consistent again.
    ``progress`` wraps an iterable (e.g. ``ctx.progress``); ``flow``: the flow estimator (e.g. a shared
    :class:`~drops_core.preprocess.tracking.common.CachedFlow`; default a new one from ``cfg``)."""
    flow = flow if flow is not None else flow_ops.FlowEstimator(cfg.flow_method, iterations=cfg.flow_iterations)
    h, w = frames[0].shape[:2]
    video = _FlowVideo(frames, [flow_ops.to_gray(f) for f in frames], flow, (w, h), cfg)
    res = start_tracks(queries, len(frames))
    q = res.queries
    last_frame = np.zeros(len(q), np.int64)  # frame where each point was last visible
    last_xy = q.copy()
    order = _image_neighbours(q, cfg.neighbours)
    flows_to_now: dict[int, np.ndarray] = {}  # last-visible frame a → flow a→t, warm start for long-range flow
    for t in progress_steps(len(frames), progress):
        f_fw = flow(frames[t], frames[t + 1])
        f_bw = flow(frames[t + 1], frames[t])
        mask_dist = mask_distance(None if masks is None else masks[t + 1])
        nxt, ok, conf = _chain_step(video, res, t, f_fw, f_bw, mask_dist, order)
        flows_from = {t: f_fw}
        if cfg.refind and (~res.visible[t]).any():
            lost = ~res.visible[t]
            for a in np.unique(last_frame[lost]):
                idx = np.nonzero(lost & (last_frame == a))[0]
                warm = flow_ops.compose(flows_to_now[a], f_fw) if a in flows_to_now else None
                flows_from[int(a)] = _refind(video, a, t, last_xy[idx], warm, mask_dist, (idx, nxt, ok, conf))
        res.xy[t + 1], res.visible[t + 1], res.confidence[t + 1] = nxt, ok, conf
        last_frame = np.where(ok, t + 1, last_frame)
        last_xy = np.where(ok[:, None], nxt, last_xy)
        in_use = set(last_frame[~ok].tolist())
        flows_to_now = {a: f for a, f in flows_from.items() if a in in_use}
    res.confidence = res.confidence.astype(np.float32)
    return res


def _image_neighbours(q, neighbours: int):
    """[K, K−1] the other queries by distance at frame 0 (nearest first); None without neighbours to follow."""
    if len(q) > 1 and neighbours > 0:
        d = np.linalg.norm(q[:, None] - q[None], axis=2)  # [K, K] (K ≤ a few thousand)
        return np.argsort(d, axis=1)[:, 1:]  # self excluded
    return None


def _chain_step(video: _FlowVideo, res: Tracks2D, t: int, f_fw, f_bw, mask_dist, order):
    """One step t → t+1 of the 2D tracker: points visible at t whose flow passes :func:`flow_ok` and the patch
    test move along it; the others (occluded now or before) move with the median motion of their nearest visible
    neighbours. Returns (positions [K, 2], visible [K], confidence [K]: exp(−round-trip error / fb_abs))."""
    cfg = video.cfg
    cur, was = res.xy[t], res.visible[t]
    moved, err, disp = flow_ops.forward_backward_error(cur, f_fw, f_bw)
    ok = was & flow_ok(err, disp, moved, video.size, mask_dist, cfg)
    ok[ok] &= photo_ok(video.grays[t], cur[ok], video.grays[t + 1], moved[ok], cfg.photo_tol)
    nxt = moved.copy()
    lost = ~ok
    if lost.any() and order is not None and ok.any():
        step = moved - cur
        for i in np.nonzero(lost)[0]:
            cand = order[i][ok[order[i]]][: cfg.neighbours]
            if len(cand):
                nxt[i] = cur[i] + np.median(step[cand], axis=0)
    conf = np.where(ok, np.exp(-err / max(cfg.fb_abs, 1e-6)), 0.0)
    return nxt, ok, conf


def _refind(video: _FlowVideo, a, t: int, seen_xy, warm, mask_dist, step):
    """Re-find points last visible at frame ``a`` (there at ``seen_xy``) at t+1 by long-range flow a → t+1,
    warm-started with ``warm`` (the composed flow a→t→t+1, or None). ``step`` = (their indices, and this step's
    positions, visibility and confidence, updated in place where the flow passes :func:`flow_ok` and the patch
    test). Returns the flow a → t+1."""
    idx, nxt, ok, conf = step
    cfg = video.cfg
    f_a = video.flow(video.frames[a], video.frames[t + 1], init=warm)
    f_b = video.flow(video.frames[t + 1], video.frames[a])
    moved, err, disp = flow_ops.forward_backward_error(seen_xy, f_a, f_b)
    good = flow_ok(err, disp, moved, video.size, mask_dist, cfg)
    good[good] &= photo_ok(video.grays[a], seen_xy[good], video.grays[t + 1], moved[good], cfg.photo_tol)
    ok[idx[good]] = True
    nxt[idx[good]] = moved[good]
    conf[idx[good]] = np.exp(-err[good] / max(cfg.fb_abs, 1e-6))
    return f_a
