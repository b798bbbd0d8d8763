"""2D point tracking by chaining dense optical flow, with forward–backward occlusion marking and re-finding.

Conventions: points are (x, y) pixels, OpenCV pixel centres at integer coordinates; frame 0 is the reference
frame on which the K queries are defined. Outputs are ``xy [T, K, 2]`` float32, ``visible [T, K]`` bool and
``confidence [T, K]`` float32 in [0, 1].
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from drops_core.preprocess import flow as F


def sample_queries(mask: np.ndarray, k: int, seed: int = 0, erode: int = 1) -> np.ndarray:
    """K foreground pixels of ``mask`` ([H, W] bool/float > 0.5) spread uniformly by farthest-point sampling.

    Pixels ``erode`` px from the silhouette are avoided when enough interior pixels remain (flow is least reliable
    on the boundary). Returns [min(K, #fg), 2] float32 (x, y) at integer pixel centres."""
    m = np.asarray(mask) > 0.5
    if erode > 0:
        inner = cv2.erode(m.astype(np.uint8), np.ones((2 * erode + 1,) * 2, np.uint8)) > 0
        if inner.sum() >= max(k, 0.5 * m.sum()):
            m = inner
    ys, xs = np.nonzero(m)
    pts = np.stack([xs, ys], axis=1).astype(np.float32)  # [N, 2]
    if len(pts) == 0:
        return np.zeros((0, 2), np.float32)
    if len(pts) <= k:
        return pts
    rng = np.random.default_rng(seed)
    chosen = np.empty(k, dtype=np.int64)
    chosen[0] = rng.integers(len(pts))
    d = np.linalg.norm(pts - pts[chosen[0]], axis=1)
    for i in range(1, k):
        chosen[i] = int(np.argmax(d))
        d = np.minimum(d, np.linalg.norm(pts - pts[chosen[i]], axis=1))
    return pts[np.sort(chosen)]


@dataclass
class TrackResult:
    xy: np.ndarray  # [T, K, 2] float32 pixels
    visible: np.ndarray  # [T, K] bool
    confidence: np.ndarray  # [T, K] float32 in [0, 1]


@dataclass
class TrackerOptions:
    """``fb_abs`` + ``fb_rel`` · |motion| is the forward–backward tolerance (px); ``refind`` re-finds occluded
    points by long-range flow from the frame where they were last seen; ``mask_margin`` (px): a point further than
    this outside the frame's object mask is marked occluded; ``neighbours``: occluded points move with the median
    motion of this many nearest (at frame 0) visible points."""

    method: str = "dis"
    fb_abs: float = 1.0
    fb_rel: float = 0.05
    refind: bool = True
    mask_margin: float = 1.5
    neighbours: int = 8
    photo_tol: float = 20.0  # max mean |Δ grey| (0–255) between 5×5 patches for a step / re-find to count


_PATCH = np.stack(np.meshgrid(np.arange(-2, 3), np.arange(-2, 3)), -1).reshape(-1, 2).astype(np.float32)  # [25, 2]


def _patches(gray, pts):
    """[N, 25] grey values of the 5×5 patches around points [N, 2] (bilinear)."""
    p = (pts[:, None, :] + _PATCH[None]).reshape(-1, 2)
    return F.sample(gray.astype(np.float32), p).reshape(len(pts), -1)


def _photo_ok(g0, p0, g1, p1, tol):
    """Patches around p0 in g0 and p1 in g1 agree (mean absolute difference ≤ tol grey levels)."""
    if len(p0) == 0:
        return np.zeros(0, bool)
    return np.abs(_patches(g0, p0) - _patches(g1, p1)).mean(axis=1) <= tol


def _inside(pts, w, h):
    return (pts[:, 0] >= -0.5) & (pts[:, 0] <= w - 0.5) & (pts[:, 1] >= -0.5) & (pts[:, 1] <= h - 0.5)


def _mask_ok(mask_dist, pts, margin):
    """mask_dist: [H, W] distance (px) to the object mask (0 inside)."""
    if mask_dist is None:
        return np.ones(len(pts), bool)
    return F.sample(mask_dist, pts) <= margin


def _mask_distance(mask):
    if mask is None:
        return None
    out = (np.asarray(mask) <= 0.5).astype(np.uint8)
    return cv2.distanceTransform(out, cv2.DIST_L2, 3).astype(np.float32)


def track_points(frames, queries: np.ndarray, masks=None, options: TrackerOptions | None = None,
                 progress=None) -> TrackResult:
    """Track ``queries`` ([K, 2] pixels at frame 0) through ``frames`` (list of T [H, W, 3] uint8 images).

    Frame-to-frame flow is chained; a step whose forward–backward round trip fails, or that lands outside the
    image or (if ``masks``, T [H, W]) the object's mask, marks the point occluded. Occluded points follow the median
    motion of their nearest visible neighbours and are re-found when the long-range flow from their last visible
    frame is forward–backward consistent again. ``progress`` wraps an iterable (e.g. ``ctx.progress``)."""
    o = options or TrackerOptions()
    flow = F.FlowEstimator(o.method)
    T = len(frames)
    K = len(queries)
    h, w = frames[0].shape[:2]
    q = np.asarray(queries, np.float32).reshape(K, 2)
    xy = np.zeros((T, K, 2), np.float32)
    vis = np.zeros((T, K), bool)
    conf = np.zeros((T, K), np.float32)
    xy[0], vis[0], conf[0] = q, True, 1.0
    anchor_t = np.zeros(K, np.int64)  # frame where each point was last visible
    anchor_xy = q.copy()
    nbr = None
    if K > 1 and o.neighbours > 0:
        d = np.linalg.norm(q[:, None] - q[None], axis=2)  # [K, K] (K ≤ a few thousand)
        nbr = np.argsort(d, axis=1)[:, 1:]  # nearest first, self excluded
    grays = [F.to_gray(f) for f in frames]
    cum: dict[int, np.ndarray] = {}  # anchor frame a → flow a→t [H, W, 2], warm start for long-range flow
    steps = range(T - 1)
    for t in (progress(steps, total=T - 1, desc="tracks") if progress else steps):
        f_fw = flow(frames[t], frames[t + 1])
        f_bw = flow(frames[t + 1], frames[t])
        mdist = _mask_distance(None if masks is None else masks[t + 1])
        cur, was = xy[t], vis[t]
        moved, err, disp = F.forward_backward_error(cur, f_fw, f_bw)
        ok = (was & F.fb_consistent(err, disp, o.fb_abs, o.fb_rel) & _inside(moved, w, h)
              & _mask_ok(mdist, moved, o.mask_margin))
        ok[ok] &= _photo_ok(grays[t], cur[ok], grays[t + 1], moved[ok], o.photo_tol)
        nxt = moved.copy()
        # occluded (now or before): move with the median motion of visible neighbours
        lost = ~ok
        if lost.any() and nbr is not None and ok.any():
            step = moved - cur
            for i in np.nonzero(lost)[0]:
                cand = nbr[i][ok[nbr[i]]][: o.neighbours]
                if len(cand):
                    nxt[i] = cur[i] + np.median(step[cand], axis=0)
        c = np.where(ok, np.exp(-err / max(o.fb_abs, 1e-6)), 0.0)
        # re-find points already occluded at t by long-range flow from their last visible frame a (warm-started
        # with the composed flow a→t→t+1); cum[a] holds the flow a→t
        newcum = {t: f_fw}
        if o.refind and (~was).any():
            for a in np.unique(anchor_t[~was]):
                idx = np.nonzero(~was & (anchor_t == a))[0]
                init = F.compose(cum[a], f_fw) if a in cum else None
                f_a = flow(frames[a], frames[t + 1], init=init)
                f_b = flow(frames[t + 1], frames[a])
                m2, e2, d2 = F.forward_backward_error(anchor_xy[idx], f_a, f_b)
                good = (F.fb_consistent(e2, d2, o.fb_abs, o.fb_rel) & _inside(m2, w, h)
                        & _mask_ok(mdist, m2, o.mask_margin))
                good[good] &= _photo_ok(grays[a], anchor_xy[idx[good]], grays[t + 1], m2[good], o.photo_tol)
                ok[idx[good]] = True
                nxt[idx[good]] = m2[good]
                c[idx[good]] = np.exp(-e2[good] / max(o.fb_abs, 1e-6))
                newcum[int(a)] = f_a
        xy[t + 1], vis[t + 1], conf[t + 1] = nxt, ok, c
        anchor_t = np.where(ok, t + 1, anchor_t)
        anchor_xy = np.where(ok[:, None], nxt, anchor_xy)
        in_use = set(anchor_t[~ok].tolist())
        cum = {a: f for a, f in newcum.items() if a in in_use}
    return TrackResult(xy, vis, conf.astype(np.float32))
