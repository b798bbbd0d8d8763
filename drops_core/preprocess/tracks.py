"""2D point tracking by chaining dense optical flow: :func:`track_points` (2D only: forward–backward occlusion marking
and re-finding by long-range flow) and :func:`track_points_depth` (with depth maps: every point moves in 3D with the
local rigid motion of the flow inside its surface; visibility is a depth test).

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
    """Options of both trackers.

    2D and depth-aware: ``method`` (dense flow, see :class:`~drops_core.preprocess.flow.FlowEstimator`),
    ``flow_iterations``; ``fb_abs`` + ``fb_rel`` · |motion| is the forward–backward tolerance (px) of a flow
    vector; ``mask_margin`` (px): a point further than this outside the frame's object mask is marked occluded.

    2D only (:func:`track_points`): ``refind`` re-finds occluded points by long-range flow from the frame where they
    were last seen; ``neighbours``: occluded points move with the median motion of this many nearest (at frame 0)
    visible points; ``photo_tol``: max mean |Δ grey| (0–255) between 5×5 patches for a step / re-find to count.

    Depth-aware only (:func:`track_points_depth`; lengths in pixels, depths in pixel footprints z / fx):
    ``window`` is the radius of the pixel neighbourhood whose flow, lifted to 3D, gives a point's local rigid
    motion; ``interior_px``: pixels closer than this to the object's silhouette or to a depth discontinuity
    (a jump of more than ``edge_fp`` between neighbouring pixels) are not used as motion samples (flow there
    follows the outline, not the surface); a sample belongs to the point's surface when its depth is within
    ``surface_fp`` + ``surface_slope`` · (pixel offset) of the point's; ``min_samples`` samples are needed.
    Points with too few samples move with the rigid motion of their ``long_neighbours`` nearest (3D, frame 0)
    points tracked both now and when they were last visible. ``depth_tol``: the visibility test's tolerance;
    ``position_sigma``: the assumed position uncertainty that test averages over; ``snap_px``: visible points at
    least this far from edges take the depth map's depth (removes depth drift); ``own_flow``: a visible point
    without enough samples may follow its own flow vector (consistent forward–backward and photometrically, within
    ``agree_px`` of its neighbours' motion, and landing on depth within ``agree_fp`` footprints of the depth that
    motion predicts); ``reacquire_trust``: scale the confidence of points picked up again after an occlusion by
    how much they still look alike (see :func:`track_points_depth`)."""

    method: str = "dis"
    fb_abs: float = 1.0
    fb_rel: float = 0.05
    refind: bool = True
    mask_margin: float = 1.5
    neighbours: int = 8
    photo_tol: float = 20.0
    flow_iterations: int = 2  # DIS residual re-estimation passes per step (see FlowEstimator)
    window: int = 5
    interior_px: float = 2.0
    edge_fp: float = 4.0
    surface_fp: float = 3.0
    surface_slope: float = 3.0
    min_samples: int = 6
    long_neighbours: int = 16
    depth_tol: float = 3.0
    position_sigma: float = 0.7
    snap_px: float = 2.0
    own_flow: bool = True
    agree_px: float = 2.0
    agree_fp: float = 6.0
    reacquire_trust: bool = True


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


def _ncc(g0, p0, g1, p1):
    """[N] normalised cross-correlation of the 5×5 patches around p0 in g0 and p1 in g1 (−1…1; 0 for flat)."""
    a, b = _patches(g0, p0), _patches(g1, p1)
    a = a - a.mean(1, keepdims=True)
    b = b - b.mean(1, keepdims=True)
    den = np.sqrt((a * a).sum(1) * (b * b).sum(1))
    return np.where(den > 1e-6, (a * b).sum(1) / np.maximum(den, 1e-6), 0.0)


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


def _depth_bilinear(depth, pts, rel: float = 0.02):
    """Depth [N] at sub-pixel points [N, 2]: bilinear where the 4 surrounding pixels are valid and within ``rel``
    (relative) of each other — i.e. on one surface —, else the nearest pixel's (0 = invalid)."""
    pts = np.asarray(pts, np.float32).reshape(-1, 2)
    h, w = depth.shape
    x0 = np.floor(pts[:, 0]).astype(np.int64)
    y0 = np.floor(pts[:, 1]).astype(np.int64)
    fx, fy = pts[:, 0] - x0, pts[:, 1] - y0
    xs = np.clip(np.stack([x0, x0 + 1, x0, x0 + 1], 1), 0, w - 1)
    ys = np.clip(np.stack([y0, y0, y0 + 1, y0 + 1], 1), 0, h - 1)
    d = depth[ys, xs]  # [N, 4]
    wts = np.stack([(1 - fx) * (1 - fy), fx * (1 - fy), (1 - fx) * fy, fx * fy], 1)
    ok = ((x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h) & (d > 0).all(1)
          & ((d.max(1) - d.min(1)) <= rel * d.max(1)))
    return np.where(ok, (wts * d).sum(1), _depth_at(depth, pts)).astype(np.float32)


def _lift(pts, z, K):
    fx, fy, cx, cy = K
    return np.stack([(pts[..., 0] - cx) / fx * z, (pts[..., 1] - cy) / fy * z, z], axis=-1).astype(np.float64)


def _proj(X, K):
    fx, fy, cx, cy = K
    z = np.where(X[:, 2] > 1e-9, X[:, 2], 1e-9)
    return np.stack([fx * X[:, 0] / z + cx, fy * X[:, 1] / z + cy], axis=1).astype(np.float32)


def _kabsch(S, D, W):
    """Weighted rigid fits D ≈ R (S − cs) + cd, one per row: S, D [K, n, 3], W [K, n] ≥ 0 → R [K, 3, 3],
    cs, cd [K, 3] (weighted centroids). Rows with no weight give R = I, cs = cd = 0."""
    ws = np.maximum(W.sum(1, keepdims=True), 1e-12)
    cs = (W[..., None] * S).sum(1) / ws
    cd = (W[..., None] * D).sum(1) / ws
    H = np.einsum("kn,kni,knj->kij", W, S - cs[:, None], D - cd[:, None])
    U, _, Vt = np.linalg.svd(H)
    dsg = np.sign(np.linalg.det(np.einsum("kij,kjl->kil", U, Vt)))
    E = np.tile(np.eye(3), (len(S), 1, 1))
    E[:, 2, 2] = np.where(dsg == 0, 1.0, dsg)
    R = np.einsum("kji,kjl,klm->kim", Vt, E, np.transpose(U, (0, 2, 1)))  # V E U^T
    return R, cs, cd


def _apply(R, cs, cd, X):
    return np.einsum("kij,kj->ki", R, X - cs) + cd


def _edge_distance(depth, mask, K, edge_fp):
    """[H, W] distance (px) to the nearest pixel off the object (mask, or invalid depth) or on a depth
    discontinuity (neighbouring depths differing by more than ``edge_fp`` pixel footprints)."""
    valid = depth > 0
    if mask is not None:
        valid &= np.asarray(mask) > 0.5
    edge = ~valid
    h, w = depth.shape
    for dy, dx in ((0, 1), (1, 0)):
        a, b = depth[: h - dy, : w - dx], depth[dy:, dx:]
        jump = (a > 0) & (b > 0) & (np.abs(a - b) > edge_fp * np.maximum(a, b) / K[0])
        edge[: h - dy, : w - dx] |= jump
        edge[dy:, dx:] |= jump
    return cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 3)


def _visible_probability(depth, X, u, K, tol_fp, sigma):
    """Depth test of points X [N, 3] projected at u [N, 2]: the nearest pixel's depth is within ``tol_fp`` pixel
    footprints of X's, averaged over a Gaussian (``sigma`` px) of positions around u (5×5 samples) so that the
    decision is stable for points near a silhouette or a depth edge. Returns [N] in [0, 1]."""
    tol = tol_fp * np.maximum(X[:, 2], 1e-6) / K[0]
    if sigma <= 0:
        d = _depth_at(depth, u)
        return ((d > 0) & (np.abs(d - X[:, 2]) < tol)).astype(np.float64)
    g = np.linspace(-1.5, 1.5, 5) * sigma
    offs = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    wts = np.exp(-(offs ** 2).sum(1) / (2 * sigma ** 2))
    wts /= wts.sum()
    p = np.zeros(len(X))
    for off, wt in zip(offs, wts):
        d = _depth_at(depth, (u + off).astype(np.float32))
        p += wt * ((d > 0) & (np.abs(d - X[:, 2]) < tol))
    return p


def _initial_depth(d0, q):
    """Depth of the queries on frame 0; queries on invalid depth take the nearest valid pixel's."""
    h, w = d0.shape
    z0 = _depth_bilinear(d0, q)
    if (z0 <= 0).any():
        valid = (d0 > 0).astype(np.uint8)
        if valid.any():
            _, lab = cv2.distanceTransformWithLabels(1 - valid, cv2.DIST_L2, 5, labelType=cv2.DIST_LABEL_PIXEL)
            ys, xs = np.nonzero(valid)
            lut = np.zeros(lab.max() + 1, np.float32)
            lut[lab[ys, xs]] = d0[ys, xs]
            c = np.clip(np.round(q).astype(int), 0, [w - 1, h - 1])
            z0 = np.where(z0 > 0, z0, lut[lab[c[:, 1], c[:, 0]]])
    return z0


def _sample_motion(X, src, dst, k):
    """Points X [R, 3] moved by the rigid motion (Kabsch) of their ``k`` nearest (3D) motion samples src → dst
    ([S, 3] each); translation only with fewer than 3 samples."""
    from scipy.spatial import cKDTree

    k = int(min(max(k, 1), len(src)))
    _, j = cKDTree(src).query(X, k=k)
    j = np.asarray(j).reshape(len(X), k)
    R, cs, cd = _kabsch(src[j], dst[j], np.ones(j.shape))
    out = _apply(R, cs, cd, X) if k >= 3 else X + (cd - cs)
    return out


def _neighbour_motion(idx, anchors, Xn, hist, vis, last, order, n):
    """Positions of points ``idx`` moved by the rigid motion (Kabsch), from the frame a where each was last visible
    to now, of its ``n`` nearest points (``order``: frame-0 neighbour ranking) that are ``anchors`` now (placed
    by a measurement, positions ``Xn``) and were visible at a (positions ``hist[a]``); translation only with fewer
    than 3 such neighbours. Returns ([len(idx), 3], [len(idx)] bool: had at least one)."""
    a = last[idx]
    nb = order[idx]  # [R, K-1]
    co = anchors[nb] & vis[a[:, None], nb]
    n = max(1, int(n))
    sel = co & (np.cumsum(co, 1) <= n)
    cnt = sel.sum(1)
    j = -np.sort(-np.where(sel, nb, -1), axis=1)[:, :n]
    wgt = (j >= 0).astype(np.float64)
    j = np.maximum(j, 0)
    R, cs, cd = _kabsch(hist[a[:, None], j], Xn[j], wgt)
    Xa = hist[a, idx]
    out = _apply(R, cs, cd, Xa)
    few = (cnt > 0) & (cnt < 3)
    out[few] = Xa[few] + (cd[few] - cs[few])
    return out, cnt > 0


def track_points_depth(frames, queries, depths, intrinsics, masks=None, options: TrackerOptions | None = None,
                       progress=None) -> TrackResult:
    """:func:`track_points` with metric depth maps (T [H, W] z metres, 0 = invalid) and pinhole ``intrinsics``
    ((fx, fy, cx, cy), or one tuple per frame). Every point carries a 3D position in the current camera's frame.

    Per step t → t+1 (dense DIS flow both ways):

    * motion samples: pixels of frame t on the object, at least ``interior_px`` from its silhouette and from depth
      discontinuities, whose flow is forward–backward consistent and lands on valid depth; each gives a 3D
      correspondence (pixel lifted with depth t → flow target lifted with depth t+1). Flow is least reliable on
      the outline (it follows the silhouette, which slides over a turning surface), so points there move with
      the surface inside instead;
    * a point with ≥ ``min_samples`` samples on its surface within ``window`` px moves by their rigid fit (Kabsch);
      this includes points hidden just behind their own surface, which thus move with it;
    * a visible point without enough samples follows its own flow vector when that is consistent (forward–backward,
      photometrically, with its neighbours' motion in the image and in depth: a flow vector that lands on a surface
      much nearer or farther than the point is expected at was dragged by an occluder or slid off an outline);
    * every other (occluded) point takes the rigid motion, from the frame a where it was last visible to t+1,
      of its ``long_neighbours`` nearest points (3D distance at frame 0, so neighbourhoods follow the surface)
      that were visible at a and are tracked at t+1;
    * visibility: the point projects inside the image, onto (or within ``mask_margin`` of) the object mask, and
      passes the depth test (its depth within ``depth_tol`` footprints of the depth map's, with probability
      ≥ 0.5 over ``position_sigma`` px of position uncertainty); visible points away from edges then take the
      depth map's depth, so depth errors do not accumulate.

    Confidence: the depth test's probability, halved for points placed by their neighbours' motion, and — once a
    point has been picked up again after an occlusion (``reacquire_trust``) — times the normalised
    cross-correlation (clipped to [0, 1]) of its 5×5 patch then with the one where it was last seen: its position
    drifted while hidden, and a point that comes back a few pixels off stays off, so downstream losses weighted by
    confidence should not trust it as much."""
    o = options or TrackerOptions()
    flow = F.FlowEstimator(o.method, iterations=o.flow_iterations)
    T, Kq = len(frames), len(queries)
    h, w = frames[0].shape[:2]
    Ks = ([tuple(map(float, intrinsics))] * T if np.ndim(intrinsics[0]) == 0
          else [tuple(map(float, k)) for k in intrinsics])
    q = np.asarray(queries, np.float32).reshape(Kq, 2)
    xy = np.zeros((T, Kq, 2), np.float32)
    vis = np.zeros((T, Kq), bool)
    conf = np.zeros((T, Kq), np.float32)
    xy[0], vis[0], conf[0] = q, True, 1.0
    if Kq == 0 or T < 2:
        return TrackResult(xy, vis, conf)
    deps = [np.nan_to_num(np.asarray(d, np.float32), nan=0.0, posinf=0.0, neginf=0.0) for d in depths]
    deps = [np.where(d > 0, d, 0.0).astype(np.float32) for d in deps]
    mlist = [None if masks is None or masks[t] is None else np.asarray(masks[t]) > 0.5 for t in range(T)]
    X = _lift(q, _initial_depth(deps[0], q), Ks[0])  # [K, 3] current 3D positions (camera frame t)
    hist = np.zeros((T, Kq, 3))  # 3D positions per frame (used from the frames where points were visible)
    hist[0] = X
    order = np.argsort(np.linalg.norm(X[:, None] - X[None], axis=2), axis=1)[:, 1:]  # frame-0 3D neighbours
    last = np.zeros(Kq, np.int64)  # frame where each point was last visible
    trust = np.ones(Kq)  # confidence factor set when a point is picked up again after an occlusion
    r = int(o.window)
    off = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1)), -1).reshape(-1, 2)  # [n, 2]
    offn = np.linalg.norm(off, axis=1)
    edges = [_edge_distance(deps[t], mlist[t], Ks[t], o.edge_fp) for t in range(T)]
    grays = [F.to_gray(f).astype(np.float32) for f in frames]
    yy, xx = np.mgrid[:h, :w]
    pix = np.stack([xx, yy], -1).astype(np.float32)  # [H, W, 2]
    steps = range(T - 1)
    for t in (progress(steps, total=T - 1, desc="tracks") if progress else steps):
        Kt, Kt1 = Ks[t], Ks[t + 1]
        d0, d1 = deps[t], deps[t + 1]
        f_fw = flow(frames[t], frames[t + 1])
        f_bw = flow(frames[t + 1], frames[t])
        mdist = _mask_distance(mlist[t + 1])
        # dense motion samples of frame t
        tgt = pix + f_fw
        back = tgt + F.sample(f_bw, tgt.reshape(-1, 2)).reshape(h, w, 2)
        fb_ok = F.fb_consistent(np.linalg.norm(back - pix, axis=-1), np.linalg.norm(f_fw, axis=-1),
                                o.fb_abs, o.fb_rel)
        z1 = _depth_bilinear(d1, tgt.reshape(-1, 2)).reshape(h, w)
        e1 = F.sample(edges[t + 1], tgt.reshape(-1, 2)).reshape(h, w)
        # photometric agreement of 5×5 neighbourhoods along the flow (rejects flow dragged by an occluder)
        g_back = cv2.remap(grays[t + 1], tgt[..., 0], tgt[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        photo = cv2.blur(np.abs(grays[t] - g_back), (5, 5)) <= o.photo_tol
        sample_ok = (edges[t] >= o.interior_px) & fb_ok & photo & (z1 > 0) & (e1 >= 1.0) & (d0 > 0)
        src3 = _lift(pix, d0, Kt)  # [H, W, 3]
        dst3 = _lift(tgt, z1, Kt1)
        cur, was = xy[t], vis[t]
        Xn = X.copy()
        placed = np.zeros(Kq, bool)  # new position from a measurement (local samples or own flow)
        # local rigid motion of the samples on each point's surface
        c = np.round(cur).astype(np.int64)
        P = c[:, None] + off[None]  # [K, n, 2]
        inb = (P[..., 0] >= 0) & (P[..., 0] < w) & (P[..., 1] >= 0) & (P[..., 1] < h)
        P = np.clip(P, 0, [w - 1, h - 1])
        px, py = P[..., 0], P[..., 1]
        fp = np.maximum(X[:, 2], 1e-6) / Kt[0]
        same = np.abs(d0[py, px] - X[:, 2:3]) <= fp[:, None] * (o.surface_fp + o.surface_slope * offn[None])
        W = (inb & sample_ok[py, px] & same).astype(np.float64)
        R, cs, cd = _kabsch(src3[py, px], dst3[py, px], W)
        local = ((W > 0).sum(1) >= o.min_samples) & (X[:, 2] > 0)
        Xn[local] = _apply(R[local], cs[local], cd[local], X[local])
        placed |= local
        # visible points without enough samples: their own flow, where it agrees with their neighbours' motion
        own = np.nonzero(was & ~local)[0] if o.own_flow else np.zeros(0, np.int64)
        if len(own):
            moved, err, disp = F.forward_backward_error(cur[own], f_fw, f_bw)
            zm = _depth_bilinear(d1, moved)
            zs = _depth_bilinear(d0, cur[own])
            g = F.fb_consistent(err, disp, o.fb_abs, o.fb_rel) & (zm > 0) & _inside(moved, w, h)
            g[g] &= _photo_ok(grays[t], cur[own[g]], grays[t + 1], moved[g], o.photo_tol)
            own_X = _lift(moved, zm + np.where(zs > 0, X[own, 2] - zs, 0.0), Kt1)
            nbr_X, has = _neighbour_motion(own, placed & was, Xn, hist, vis, last, order, o.long_neighbours)
            # ... and lands on a surface at the depth it is expected at (its neighbours' motion, else its own
            # last depth): a flow vector dragged onto an occluder would otherwise glue the point to the occluder
            ref_z = np.where(has, nbr_X[:, 2], X[own, 2])
            agree = (g & (~has | (np.linalg.norm(_proj(own_X, Kt1) - _proj(nbr_X, Kt1), axis=1) <= o.agree_px))
                     & (np.abs(own_X[:, 2] - ref_z) <= o.agree_fp * np.maximum(ref_z, 1e-6) / Kt1[0]))
            Xn[own[agree]] = own_X[agree]
            placed[own[agree]] = True
        # the rest (occluded, or unmeasured): rigid motion of their neighbours since they were last visible
        rest = np.nonzero(~placed)[0]
        if len(rest):
            nbr_X, has = _neighbour_motion(rest, placed & was, Xn, hist, vis, last, order, o.long_neighbours)
            Xn[rest[has]] = nbr_X[has]
            # none of their neighbours tracked (e.g. the whole queried side turned away): move with the nearest
            # visible surface (3D) of this step
            lone = rest[~has]
            if len(lone) and sample_ok.any():
                ys, xs = np.nonzero(sample_ok)
                Xn[lone] = _sample_motion(X[lone], src3[ys, xs], dst3[ys, xs], o.long_neighbours * 2)
        bad = ~np.isfinite(Xn).all(1)
        Xn[bad] = X[bad]
        u = _proj(Xn, Kt1)
        u = np.where(np.isfinite(u), u, cur)
        prob = _visible_probability(d1, Xn, u, Kt1, o.depth_tol, o.position_sigma)
        ok = _inside(u, w, h) & (Xn[:, 2] > 0) & (prob >= 0.5) & _mask_ok(mdist, u, o.mask_margin)
        # a point coming back from an occlusion drifted while hidden, and one that passes the depth test a few
        # pixels off stays off for the rest of the video: its confidence from now on is how much its 5×5 patch
        # still looks like the one where it was last seen (normalised cross-correlation, clipped to [0, 1])
        back = np.nonzero(ok & ~was)[0]
        if len(back) and o.reacquire_trust:
            for a in np.unique(last[back]):  # a: the frame where these points were last seen
                i = back[last[back] == a]
                trust[i] = np.clip(_ncc(grays[a], xy[a, i], grays[t + 1], u[i]), 0.0, 1.0)
        # visible points away from edges take the observed depth (along their viewing ray)
        snap = np.nonzero(ok & (F.sample(edges[t + 1], u) >= o.snap_px))[0]
        if len(snap):
            zb = _depth_bilinear(d1, u[snap])
            Xn[snap] = _lift(u[snap], np.where(zb > 0, zb, Xn[snap, 2]), Kt1)
        X = Xn
        hist[t + 1] = X
        last = np.where(ok, t + 1, last)
        xy[t + 1], vis[t + 1] = u, ok
        conf[t + 1] = np.where(ok, prob * np.where(placed, 1.0, 0.5) * trust, 0.0)
    return TrackResult(xy, vis, conf.astype(np.float32))
