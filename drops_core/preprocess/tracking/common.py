"""What both opencv trackers share: empty tracks to fill, the progress-wrapped steps, and the checks they apply to a
flow step (patch agreement, inside the image, on the mask, forward–backward consistency)."""

from __future__ import annotations

import cv2
import numpy as np

from drops_core.formats.tracks import Tracks2D
from drops_core.params.tracks import Params as TracksParams
from drops_core.preprocess import flow as flow_ops


def start_tracks(queries, num_frames: int) -> Tracks2D:
    """Empty tracks of ``num_frames`` frames whose frame 0 holds the queries (visible, confidence 1); ``queries``
    [K, 2] float32, ids 0 … K−1."""
    num_points = len(queries)
    q = np.asarray(queries, np.float32).reshape(num_points, 2)
    xy = np.zeros((num_frames, num_points, 2), np.float32)
    vis = np.zeros((num_frames, num_points), bool)
    conf = np.zeros((num_frames, num_points), np.float32)
    xy[0], vis[0], conf[0] = q, True, 1.0
    return Tracks2D(xy, vis, conf, q, np.arange(num_points, dtype=np.int64))


def progress_steps(num_frames: int, progress):
    """The steps t → t + 1, wrapped in ``progress`` (e.g. ``ctx.progress``) when given."""
    steps = range(num_frames - 1)
    return progress(steps, total=num_frames - 1, desc="tracks") if progress else steps


# --- checks both trackers apply to a flow step --------------------------------------------------------------------
PATCH = np.stack(np.meshgrid(np.arange(-2, 3), np.arange(-2, 3)), -1).reshape(-1, 2).astype(np.float32)  # [25, 2]


def patches(gray, pts):
    """[N, 25] grey values of the 5×5 patches around points [N, 2] (bilinear)."""
    p = (pts[:, None, :] + PATCH[None]).reshape(-1, 2)
    return flow_ops.sample(gray.astype(np.float32), p).reshape(len(pts), -1)


def photo_ok(g0, p0, g1, p1, tol):
    """Patches around p0 in g0 and p1 in g1 agree (mean absolute difference ≤ tol grey levels)."""
    if len(p0) == 0:
        return np.zeros(0, bool)
    return np.abs(patches(g0, p0) - patches(g1, p1)).mean(axis=1) <= tol


def ncc(g0, p0, g1, p1):
    """[N] normalised cross-correlation of the 5×5 patches around p0 in g0 and p1 in g1 (−1…1; 0 for flat)."""
    a, b = patches(g0, p0), patches(g1, p1)
    a = a - a.mean(1, keepdims=True)
    b = b - b.mean(1, keepdims=True)
    den = np.sqrt((a * a).sum(1) * (b * b).sum(1))
    return np.where(den > 1e-6, (a * b).sum(1) / np.maximum(den, 1e-6), 0.0)


def inside(pts, w, h):
    return (pts[:, 0] >= -0.5) & (pts[:, 0] <= w - 0.5) & (pts[:, 1] >= -0.5) & (pts[:, 1] <= h - 0.5)


def mask_ok(mask_dist, pts, margin):
    """mask_dist: [H, W] distance (px) to the object mask (0 inside)."""
    if mask_dist is None:
        return np.ones(len(pts), bool)
    return flow_ops.sample(mask_dist, pts) <= margin


def mask_distance(mask):
    if mask is None:
        return None
    out = (np.asarray(mask) <= 0.5).astype(np.uint8)
    return cv2.distanceTransform(out, cv2.DIST_L2, 3).astype(np.float32)


def flow_ok(err, disp, moved, size, mask_dist, cfg: TracksParams):
    """Flow vectors that pass the forward–backward test (round-trip ``err``, displacement ``disp``) and land
    inside the image (``size`` = (w, h)) and on, or within ``mask_margin`` of, the object mask (``mask_dist``)."""
    return (
        flow_ops.fb_consistent(err, disp, cfg.fb_abs, cfg.fb_rel)
        & inside(moved, *size)
        & mask_ok(mask_dist, moved, cfg.mask_margin)
    )


class CachedFlow:
    """A flow estimator that computes each (a, b) image pair once when there is no warm start (``init``): runs
    from several query frames, forward and backward (the reversed video), share the frame-to-frame flows. Images
    are told apart by identity (the same frame arrays in every run); the cache holds them."""

    def __init__(self, estimator: flow_ops.FlowEstimator):
        self.estimator = estimator
        self._memo: dict[tuple[int, int], tuple] = {}

    def __call__(self, a: np.ndarray, b: np.ndarray, init: np.ndarray | None = None) -> np.ndarray:
        if init is not None:
            return self.estimator(a, b, init=init)
        key = (id(a), id(b))
        if key not in self._memo:
            self._memo[key] = (a, b, self.estimator(a, b))
        return self._memo[key][2]
