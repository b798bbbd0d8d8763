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
    # with depth maps and intrinsics (see :func:`track_points`): local rigid 3D motion of the nearest tracked
    # neighbours predicts every point; visibility is that prediction's depth test
    rigid_neighbours: int = 8
    depth_tol: float = 3.0  # depth test tolerance, in pixel footprints (z / fx) at the point's depth
    agree_px: float = 2.0  # a flow step counts only within this many pixels of the rigid prediction
    flow_iterations: int = 2  # DIS residual re-estimation passes per step (see FlowEstimator)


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
    flow = F.FlowEstimator(o.method, iterations=o.flow_iterations)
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


# ---------------------------------------------------------------------------------------------------------------
# depth-aware tracking: local rigid 3D motion + depth test (points in each frame's camera coordinates, metres)

def _depth_at(depth, pts):
    """Nearest-pixel depth [N] at points [N, 2] (0 outside the image or where invalid)."""
    h, w = depth.shape
    c = np.round(pts).astype(np.int64)
    ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
    out = np.zeros(len(pts), np.float32)
    out[ok] = depth[c[ok, 1], c[ok, 0]]
    return np.where(np.isfinite(out), out, 0.0)


def _lift(pts, z, K):
    fx, fy, cx, cy = K
    return np.stack([(pts[:, 0] - cx) / fx * z, (pts[:, 1] - cy) / fy * z, z], axis=1).astype(np.float64)


def _proj(X, K):
    fx, fy, cx, cy = K
    z = np.where(X[:, 2] > 1e-9, X[:, 2], 1e-9)
    return np.stack([fx * X[:, 0] / z + cx, fy * X[:, 1] / z + cy], axis=1).astype(np.float32)


def _rigid_predict(X, src, dst, anchor, order, n):
    """Move every point X [K, 3] by the rigid motion (Kabsch) of its ``n`` first anchors in ``order`` ([K, K]
    neighbour ranking) from ``src`` to ``dst`` ([K, 3]); translation only with fewer than 3 anchors, identity
    with none."""
    Kn = len(X)
    ok = anchor[order]  # [K, K] anchors in neighbour order
    rank = np.cumsum(ok, axis=1)
    sel = ok & (rank <= n)
    cnt = sel.sum(1)
    # gather the n neighbour indices per point (pad with the point itself, weight 0)
    idx = np.where(sel, order, -1)
    idx = -np.sort(-idx, axis=1)[:, :n] if n <= Kn else idx
    w = (idx >= 0).astype(np.float64)
    idx = np.where(idx >= 0, idx, 0)
    S, D = src[idx], dst[idx]  # [K, n, 3]
    ws = np.maximum(w.sum(1, keepdims=True), 1e-9)
    cs = (w[..., None] * S).sum(1) / ws
    cd = (w[..., None] * D).sum(1) / ws
    H = np.einsum("kn,kni,knj->kij", w, S - cs[:, None], D - cd[:, None])
    U, _, Vt = np.linalg.svd(H)
    dsg = np.sign(np.linalg.det(np.einsum("kij,kjl->kil", U, Vt)))
    E = np.tile(np.eye(3), (Kn, 1, 1))
    E[:, 2, 2] = np.where(dsg == 0, 1.0, dsg)
    R = np.einsum("kji,kjl,klm->kim", Vt, E, np.transpose(U, (0, 2, 1)))  # V E U^T
    rigid = cnt >= 3
    out = X.copy()
    out[rigid] = np.einsum("kij,kj->ki", R[rigid], X[rigid] - cs[rigid]) + cd[rigid]
    tr = (cnt > 0) & ~rigid
    out[tr] = X[tr] + (cd[tr] - cs[tr])
    return out


def track_points_depth(frames, queries, depths, intrinsics, masks=None, options: TrackerOptions | None = None,
                       progress=None) -> TrackResult:
    """:func:`track_points` with metric depth maps (T [H, W] z metres, 0 = invalid) and pinhole ``intrinsics``
    ((fx, fy, cx, cy), or one tuple per frame). Each point carries a 3D position in the current camera's frame.
    Per step, dense flow moves the points visible at t; those landing on valid depth with a consistent
    forward–backward round trip are the step's anchors. Every point is then predicted by the rigid motion (Kabsch)
    of its nearest anchors (ranked by 3D distance at frame 0, so neighbourhoods follow the surface, not the
    image); a point is visible when its prediction passes the depth test (projects inside the image onto valid
    depth, within ``depth_tol`` pixel footprints of the depth there) and its position is the flow's when that
    agrees with the prediction (``agree_px``), else the prediction's projection. Occluded points thus move with
    their part and are re-found when they come back in front."""
    o = options or TrackerOptions()
    flow = F.FlowEstimator(o.method, iterations=o.flow_iterations)
    T, Kq = len(frames), len(queries)
    h, w = frames[0].shape[:2]
    Ks = [tuple(map(float, intrinsics))] * T if np.ndim(intrinsics[0]) == 0 else [tuple(map(float, k))
                                                                                   for k in intrinsics]
    q = np.asarray(queries, np.float32).reshape(Kq, 2)
    xy = np.zeros((T, Kq, 2), np.float32)
    vis = np.zeros((T, Kq), bool)
    conf = np.zeros((T, Kq), np.float32)
    xy[0], vis[0], conf[0] = q, True, 1.0
    d0 = np.asarray(depths[0], np.float32)
    z0 = _depth_at(d0, q)
    if (z0 <= 0).any():  # queries on invalid depth: the nearest valid depth within a few pixels
        valid = (d0 > 0).astype(np.uint8)
        if valid.any():
            _, lab = cv2.distanceTransformWithLabels(1 - valid, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
            ys, xs = np.nonzero(valid)
            lut = np.zeros(lab.max() + 1, np.float32)
            lut[lab[ys, xs]] = d0[ys, xs]
            c = np.clip(np.round(q).astype(int), 0, [w - 1, h - 1])
            z0 = np.where(z0 > 0, z0, lut[lab[c[:, 1], c[:, 0]]])
    X = _lift(q, z0, Ks[0])  # [K, 3] current 3D positions (camera frame t)
    order = np.argsort(np.linalg.norm(X[:, None] - X[None], axis=2), axis=1)[:, 1:]  # frame-0 3D neighbours
    grays = [F.to_gray(f) for f in frames]
    steps = range(T - 1)
    for t in (progress(steps, total=T - 1, desc="tracks") if progress else steps):
        Kt1 = Ks[t + 1]
        dep = np.asarray(depths[t + 1], np.float32)
        f_fw = flow(frames[t], frames[t + 1])
        f_bw = flow(frames[t + 1], frames[t])
        mdist = _mask_distance(None if masks is None else masks[t + 1])
        cur, was = xy[t], vis[t]
        moved, err, disp = F.forward_backward_error(cur, f_fw, f_bw)
        zm = _depth_at(dep, moved)
        Xm = _lift(moved, zm, Kt1)
        good = (was & F.fb_consistent(err, disp, o.fb_abs, o.fb_rel) & _inside(moved, w, h) & (zm > 0)
                & _mask_ok(mdist, moved, o.mask_margin))
        good[good] &= _photo_ok(grays[t], cur[good], grays[t + 1], moved[good], o.photo_tol)
        P = _rigid_predict(X, X, Xm, good, order, o.rigid_neighbours)
        uP = _proj(P, Kt1)
        # anchors whose own measurement disagrees with their neighbours' motion are outliers: refit without them
        agree = good & (np.linalg.norm(moved - uP, axis=1) <= o.agree_px)
        if agree.sum() >= 3 and agree.sum() < good.sum():
            P = _rigid_predict(X, X, Xm, agree, order, o.rigid_neighbours)
            uP = _proj(P, Kt1)
            agree = good & (np.linalg.norm(moved - uP, axis=1) <= o.agree_px)
        tol = o.depth_tol * np.maximum(P[:, 2], 1e-6) / Kt1[0]
        dP = _depth_at(dep, uP)
        front = _inside(uP, w, h) & (P[:, 2] > 0) & (dP > 0) & (np.abs(dP - P[:, 2]) < tol)
        # a measured (flow) point in agreement: visible where it lies, state = measurement
        use_m = agree & (np.abs(zm - P[:, 2]) < tol)
        ok = use_m | (front & _mask_ok(mdist, uP, o.mask_margin))
        nxt = np.where(use_m[:, None], moved, uP)
        X = np.where(use_m[:, None], Xm, P)
        X[~use_m & ok] = _lift(uP[~use_m & ok], dP[~use_m & ok], Kt1)
        c = np.where(use_m, np.exp(-err / max(o.fb_abs, 1e-6)), np.where(ok, 0.5, 0.0))
        xy[t + 1], vis[t + 1], conf[t + 1] = nxt, ok, c
    return TrackResult(xy, vis, conf.astype(np.float32))

