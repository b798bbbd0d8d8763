"""2D point tracking: the ``tracks`` stage's providers (:data:`TRACKERS`), query sampling, and two trackers that
chain dense optical flow: :func:`track_points` (2D only: forward–backward occlusion marking and re-finding by
long-range flow) and :func:`track_points_depth` (with depth maps: every point moves in 3D with the local rigid
motion of the flow inside its surface; visibility is a depth test).

Both trackers take the tracks stage's :class:`~drops_core.params.tracks.Params`: its flow fields (``flow_method``,
``flow_iterations``, ``fb_abs``, ``fb_rel``, ``mask_margin``, ``photo_tol``); :func:`track_points` also ``refind``
and ``neighbours``, :func:`track_points_depth` its ``depth_tracker`` group.

Conventions: points are (x, y) pixels, OpenCV pixel centres at integer coordinates; frame 0 is the reference
frame on which the K queries are defined. Outputs are ``xy [T, K, 2]`` float32, ``visible [T, K]`` bool and
``confidence [T, K]`` float32 in [0, 1].
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from drops_core.errors import InputError
from drops_core.params.tracks import DepthTracker
from drops_core.params.tracks import Params as TracksParams
from drops_core.preprocess import flow as F
from drops_core.registry import Registry

TRACKERS = Registry("tracks")


def sample_queries(mask: np.ndarray, k: int, seed: int, erode: int = 1) -> np.ndarray:
    """K foreground pixels of ``mask`` ([H, W] bool/float > 0.5) spread uniformly by farthest-point sampling (the
    first one drawn with ``seed``).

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


def _start_tracks(queries, num_frames: int) -> tuple[TrackResult, np.ndarray]:
    """Empty tracks of ``num_frames`` frames whose frame 0 holds the queries (visible, confidence 1), and the
    queries as [K, 2] float32."""
    num_points = len(queries)
    q = np.asarray(queries, np.float32).reshape(num_points, 2)
    xy = np.zeros((num_frames, num_points, 2), np.float32)
    vis = np.zeros((num_frames, num_points), bool)
    conf = np.zeros((num_frames, num_points), np.float32)
    xy[0], vis[0], conf[0] = q, True, 1.0
    return TrackResult(xy, vis, conf), q


def _steps(num_frames: int, progress):
    """The steps t → t + 1, wrapped in ``progress`` (e.g. ``ctx.progress``) when given."""
    steps = range(num_frames - 1)
    return progress(steps, total=num_frames - 1, desc="tracks") if progress else steps


# --- providers of the tracks stage -------------------------------------------------------------------------------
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
class Tracked:
    """A provider's tracks (as :class:`TrackResult`) with their queries [K, 2]; ``mode``: the opencv tracker used
    ("depth" | "2d", else None); ``oracle``: the tracks are ground truth."""

    xy: np.ndarray
    visible: np.ndarray
    confidence: np.ndarray
    queries: np.ndarray
    mode: str | None = None
    oracle: bool = False


def _queries_and_frames(inp: TrackingInput, cfg: TracksParams):
    """Queries sampled on frame 0's mask, and the video frames."""
    if inp.masks[0] is None:
        raise InputError("tracks: the masks artifact has no frame-0 video mask to sample queries on")
    queries = sample_queries(inp.masks[0], cfg.num_queries, seed=cfg.seed)
    frames = [inp.scene.video_frame(t).load_image() for t in range(inp.scene.num_frames)]
    return queries, frames


@TRACKERS.register("opencv")
def opencv_tracks(inp: TrackingInput, cfg: TracksParams) -> Tracked:
    """Chained DIS flow: :func:`track_points_depth` when the depth artifact has every frame (and ``use_depth``),
    else :func:`track_points`; the masks artifact's masks gate visibility when ``use_masks``."""
    queries, frames = _queries_and_frames(inp, cfg)
    depth = inp.read_depth() if cfg.use_depth else {}
    masks = inp.masks if cfg.use_masks else None
    num_frames = len(frames)
    if depth and all(t in depth for t in range(num_frames)):
        cams = [inp.scene.video_frame(t).camera for t in range(num_frames)]
        intrinsics = [(c.fx, c.fy, c.cx, c.cy) for c in cams]
        r = track_points_depth(
            frames, queries, [depth[t] for t in range(num_frames)], intrinsics, cfg, masks=masks, progress=inp.progress
        )
        mode = "depth"
    else:
        r = track_points(frames, queries, cfg, masks=masks, progress=inp.progress)
        mode = "2d"
    return Tracked(r.xy, r.visible, r.confidence, queries, mode)


@TRACKERS.register("cotracker")
def cotracker_tracks(inp: TrackingInput, cfg: TracksParams) -> Tracked:
    """CoTracker from ``checkpoint`` (drops_core.preprocess.adapters)."""
    from drops_core.preprocess import adapters

    queries, frames = _queries_and_frames(inp, cfg)
    xy, vis, conf = adapters.cotracker_tracks(frames, queries, cfg.checkpoint, inp.device)
    return Tracked(xy, vis, conf, queries)


@TRACKERS.register("alltracker")
def alltracker_tracks(inp: TrackingInput, cfg: TracksParams) -> Tracked:
    """AllTracker from ``checkpoint`` (drops_core.preprocess.adapters)."""
    from drops_core.preprocess import adapters

    queries, frames = _queries_and_frames(inp, cfg)
    xy, vis, conf = adapters.alltracker_tracks(frames, queries, cfg.checkpoint, inp.device)
    return Tracked(xy, vis, conf, queries)


@TRACKERS.register("oracle")
def oracle_tracks(inp: TrackingInput, cfg: TracksParams) -> Tracked:
    """The scene's GT tracks visible at frame 0 projected into the video cameras (ablations only); the queries are
    their frame-0 projections, the confidence their visibility."""
    from drops_core.preprocess.metrics import project_gt_tracks

    inp.log.warning("tracks: provider 'oracle' uses GROUND-TRUTH tracks (ablations only)")
    scene = inp.scene
    gt = scene.load_gt_tracks()
    if gt is None:
        raise InputError(f"tracks provider 'oracle' needs {scene.root}/gt_tracks.parquet, which is absent")
    xyz, vis, _ = gt
    cams = [scene.video_frame(t).camera for t in range(scene.num_frames)]
    uv = project_gt_tracks(xyz, cams)
    if vis is None:
        vis = np.isfinite(uv).all(-1)
    sel = vis[0] & np.isfinite(uv[0]).all(-1)
    xy = np.nan_to_num(uv[:, sel]).astype(np.float32)
    vis = vis[:, sel]
    return Tracked(xy, vis, vis.astype(np.float32), xy[0].copy(), oracle=True)


# --- checks both trackers apply to a flow step --------------------------------------------------------------------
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


def _flow_ok(err, disp, moved, size, mask_dist, cfg: TracksParams):
    """Flow vectors that pass the forward–backward test (round-trip ``err``, displacement ``disp``) and land
    inside the image (``size`` = (w, h)) and on, or within ``mask_margin`` of, the object mask (``mask_dist``)."""
    return (
        F.fb_consistent(err, disp, cfg.fb_abs, cfg.fb_rel)
        & _inside(moved, *size)
        & _mask_ok(mask_dist, moved, cfg.mask_margin)
    )


# --- 2D tracker ---------------------------------------------------------------------------------------------------
@dataclass
class _FlowVideo:
    """The 2D tracker's inputs: the frames, their grey levels, the flow estimator, the image size (w, h) and the
    tracks Params."""

    frames: list
    grays: list
    flow: F.FlowEstimator
    size: tuple[int, int]
    cfg: TracksParams


def track_points(frames, queries: np.ndarray, cfg: TracksParams, masks=None, progress=None) -> TrackResult:
    """Track ``queries`` ([K, 2] pixels at frame 0) through ``frames`` (list of T [H, W, 3] uint8 images).

    Frame-to-frame flow is chained; a step whose forward–backward round trip fails, or that lands outside the
    image or (if ``masks``, T [H, W]) the object's mask, or whose 5×5 patches disagree (``photo_tol``), marks the
    point occluded. Occluded points follow the median motion of their ``neighbours`` nearest visible points and
    (``refind``) are re-found when the long-range flow from their last visible frame is consistent again.
    ``progress`` wraps an iterable (e.g. ``ctx.progress``)."""
    flow = F.FlowEstimator(cfg.flow_method, iterations=cfg.flow_iterations)
    h, w = frames[0].shape[:2]
    video = _FlowVideo(frames, [F.to_gray(f) for f in frames], flow, (w, h), cfg)
    res, q = _start_tracks(queries, len(frames))
    last_frame = np.zeros(len(q), np.int64)  # frame where each point was last visible
    last_xy = q.copy()
    order = _image_neighbours(q, cfg.neighbours)
    flows_to_now: dict[int, np.ndarray] = {}  # last-visible frame a → flow a→t, warm start for long-range flow
    for t in _steps(len(frames), progress):
        f_fw = flow(frames[t], frames[t + 1])
        f_bw = flow(frames[t + 1], frames[t])
        mask_dist = _mask_distance(None if masks is None else masks[t + 1])
        nxt, ok, conf = _chain_step(video, res, t, f_fw, f_bw, mask_dist, order)
        flows_from = {t: f_fw}
        if cfg.refind and (~res.visible[t]).any():
            lost = ~res.visible[t]
            for a in np.unique(last_frame[lost]):
                idx = np.nonzero(lost & (last_frame == a))[0]
                warm = F.compose(flows_to_now[a], f_fw) if a in flows_to_now else None
                flows_from[int(a)] = _refind(video, a, t, last_xy[idx], warm, mask_dist, (idx, nxt, ok, conf))
        res.xy[t + 1], res.visible[t + 1], res.confidence[t + 1] = nxt, ok, conf
        last_frame = np.where(ok, t + 1, last_frame)
        last_xy = np.where(ok[:, None], nxt, last_xy)
        in_use = set(last_frame[~ok].tolist())
        flows_to_now = {a: f for a, f in flows_from.items() if a in in_use}
    return TrackResult(res.xy, res.visible, res.confidence.astype(np.float32))


def _image_neighbours(q, neighbours: int):
    """[K, K−1] the other queries by distance at frame 0 (nearest first); None without neighbours to follow."""
    if len(q) > 1 and neighbours > 0:
        d = np.linalg.norm(q[:, None] - q[None], axis=2)  # [K, K] (K ≤ a few thousand)
        return np.argsort(d, axis=1)[:, 1:]  # self excluded
    return None


def _chain_step(video: _FlowVideo, res: TrackResult, t: int, f_fw, f_bw, mask_dist, order):
    """One step t → t+1 of the 2D tracker: points visible at t whose flow passes :func:`_flow_ok` and the patch
    test move along it; the others (occluded now or before) move with the median motion of their nearest visible
    neighbours. Returns (positions [K, 2], visible [K], confidence [K]: exp(−round-trip error / fb_abs))."""
    cfg = video.cfg
    cur, was = res.xy[t], res.visible[t]
    moved, err, disp = F.forward_backward_error(cur, f_fw, f_bw)
    ok = was & _flow_ok(err, disp, moved, video.size, mask_dist, cfg)
    ok[ok] &= _photo_ok(video.grays[t], cur[ok], video.grays[t + 1], moved[ok], cfg.photo_tol)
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
    positions, visibility and confidence, updated in place where the flow passes :func:`_flow_ok` and the patch
    test). Returns the flow a → t+1."""
    idx, nxt, ok, conf = step
    cfg = video.cfg
    f_a = video.flow(video.frames[a], video.frames[t + 1], init=warm)
    f_b = video.flow(video.frames[t + 1], video.frames[a])
    moved, err, disp = F.forward_backward_error(seen_xy, f_a, f_b)
    good = _flow_ok(err, disp, moved, video.size, mask_dist, cfg)
    good[good] &= _photo_ok(video.grays[a], seen_xy[good], video.grays[t + 1], moved[good], cfg.photo_tol)
    ok[idx[good]] = True
    nxt[idx[good]] = moved[good]
    conf[idx[good]] = np.exp(-err[good] / max(cfg.fb_abs, 1e-6))
    return f_a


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
    ok = (
        (x0 >= 0) & (y0 >= 0) & (x0 + 1 < w) & (y0 + 1 < h) & (d > 0).all(1) & ((d.max(1) - d.min(1)) <= rel * d.max(1))
    )
    return np.where(ok, (wts * d).sum(1), _depth_at(depth, pts)).astype(np.float32)


def _lift(pts, z, intrinsics):
    """Pixels [..., 2] at depths z [...] → camera points [..., 3] float64."""
    fx, fy, cx, cy = intrinsics
    return np.stack([(pts[..., 0] - cx) / fx * z, (pts[..., 1] - cy) / fy * z, z], axis=-1).astype(np.float64)


def _proj(points, intrinsics):
    """Camera points [N, 3] → pixels [N, 2] float32 (depth clamped to ≥ 1e-9)."""
    fx, fy, cx, cy = intrinsics
    z = np.where(points[:, 2] > 1e-9, points[:, 2], 1e-9)
    return np.stack([fx * points[:, 0] / z + cx, fy * points[:, 1] / z + cy], axis=1).astype(np.float32)


def _kabsch(src, dst, weights):
    """Weighted rigid fits dst ≈ R (src − cs) + cd, one per row: src, dst [K, n, 3], weights [K, n] ≥ 0 →
    R [K, 3, 3], cs, cd [K, 3] (weighted centroids). Rows with no weight give R = I, cs = cd = 0."""
    ws = np.maximum(weights.sum(1, keepdims=True), 1e-12)
    cs = (weights[..., None] * src).sum(1) / ws
    cd = (weights[..., None] * dst).sum(1) / ws
    H = np.einsum("kn,kni,knj->kij", weights, src - cs[:, None], dst - cd[:, None])
    U, _, Vt = np.linalg.svd(H)
    dsg = np.sign(np.linalg.det(np.einsum("kij,kjl->kil", U, Vt)))
    E = np.tile(np.eye(3), (len(src), 1, 1))
    E[:, 2, 2] = np.where(dsg == 0, 1.0, dsg)
    R = np.einsum("kji,kjl,klm->kim", Vt, E, np.transpose(U, (0, 2, 1)))  # V E U^T
    return R, cs, cd


def _apply(R, cs, cd, points):
    """Points [K, 3] moved by the per-row rigid motions of :func:`_kabsch`."""
    return np.einsum("kij,kj->ki", R, points - cs) + cd


def _edge_distance(depth, mask, intrinsics, edge_fp):
    """[H, W] distance (px) to the nearest pixel off the object (mask, or invalid depth) or on a depth
    discontinuity (neighbouring depths differing by more than ``edge_fp`` pixel footprints)."""
    valid = depth > 0
    if mask is not None:
        valid &= np.asarray(mask) > 0.5
    edge = ~valid
    h, w = depth.shape
    for dy, dx in ((0, 1), (1, 0)):
        a, b = depth[: h - dy, : w - dx], depth[dy:, dx:]
        jump = (a > 0) & (b > 0) & (np.abs(a - b) > edge_fp * np.maximum(a, b) / intrinsics[0])
        edge[: h - dy, : w - dx] |= jump
        edge[dy:, dx:] |= jump
    return cv2.distanceTransform((~edge).astype(np.uint8), cv2.DIST_L2, 3)


def _visible_probability(depth, points, u, intrinsics, tol_fp, sigma):
    """Depth test of camera points [N, 3] projected at u [N, 2]: the nearest pixel's depth is within ``tol_fp``
    pixel footprints of the point's, averaged over a Gaussian (``sigma`` px) of positions around u (5×5 samples)
    so that the decision is stable for points near a silhouette or a depth edge. Returns [N] in [0, 1]."""
    tol = tol_fp * np.maximum(points[:, 2], 1e-6) / intrinsics[0]
    if sigma <= 0:
        d = _depth_at(depth, u)
        return ((d > 0) & (np.abs(d - points[:, 2]) < tol)).astype(np.float64)
    g = np.linspace(-1.5, 1.5, 5) * sigma
    offs = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    wts = np.exp(-(offs**2).sum(1) / (2 * sigma**2))
    wts /= wts.sum()
    p = np.zeros(len(points))
    for off, wt in zip(offs, wts):
        d = _depth_at(depth, (u + off).astype(np.float32))
        p += wt * ((d > 0) & (np.abs(d - points[:, 2]) < tol))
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


def _sample_motion(points, src, dst, k):
    """Points [R, 3] moved by the rigid motion (Kabsch) of their ``k`` nearest (3D) motion samples src → dst
    ([S, 3] each); translation only with fewer than 3 samples."""
    from scipy.spatial import cKDTree

    k = int(min(max(k, 1), len(src)))
    _, j = cKDTree(src).query(points, k=k)
    j = np.asarray(j).reshape(len(points), k)
    R, cs, cd = _kabsch(src[j], dst[j], np.ones(j.shape))
    out = _apply(R, cs, cd, points) if k >= 3 else points + (cd - cs)
    return out


def _neighbour_motion(idx, anchors, positions_now, history, visible, last_seen, order, n):
    """Positions of points ``idx`` moved by the rigid motion (Kabsch), from the frame a where each was last visible
    to now, of its ``n`` nearest points (``order``: frame-0 neighbour ranking) that are ``anchors`` now (placed
    by a measurement, positions ``positions_now``) and were ``visible`` at a (positions ``history[a]``);
    translation only with fewer than 3 such neighbours. Returns ([len(idx), 3], [len(idx)] bool: had at least
    one)."""
    a = last_seen[idx]
    nb = order[idx]  # [R, K-1]
    co = anchors[nb] & visible[a[:, None], nb]
    n = max(1, int(n))
    sel = co & (np.cumsum(co, 1) <= n)
    cnt = sel.sum(1)
    j = -np.sort(-np.where(sel, nb, -1), axis=1)[:, :n]
    wgt = (j >= 0).astype(np.float64)
    j = np.maximum(j, 0)
    R, cs, cd = _kabsch(history[a[:, None], j], positions_now[j], wgt)
    then = history[a, idx]
    out = _apply(R, cs, cd, then)
    few = (cnt > 0) & (cnt < 3)
    out[few] = then[few] + (cd[few] - cs[few])
    return out, cnt > 0


@dataclass
class _DepthVideo:
    """The per-frame inputs of the depth-aware tracker."""

    frames: list  # T [H, W, 3] uint8
    grays: list  # T [H, W] float32 grey levels
    depths: list  # T [H, W] float32 metres, 0 = invalid (non-finite and negative values zeroed)
    masks: list  # T [H, W] bool object masks, or None
    edges: list  # T [H, W] distance (px) to the silhouette or a depth edge (:func:`_edge_distance`)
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

    res: TrackResult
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
    frames, queries, depths, intrinsics, cfg: TracksParams, masks=None, progress=None
) -> TrackResult:
    """:func:`track_points` with metric depth maps (T [H, W] z metres, 0 = invalid) and pinhole ``intrinsics``
    ((fx, fy, cx, cy), or one tuple per frame). Every point carries a 3D position in the current camera's frame.
    The options are the flow fields of ``cfg`` and its ``depth_tracker`` group (below).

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
    flow = F.FlowEstimator(cfg.flow_method, iterations=cfg.flow_iterations)
    res, q = _start_tracks(queries, len(frames))
    if len(q) == 0 or len(frames) < 2:
        return res
    video = _depth_video(frames, depths, intrinsics, masks, cfg.depth_tracker)
    state = _start_depth_tracks(res, q, video)
    for t in _steps(len(frames), progress):
        _depth_step(video, state, t, flow, cfg)
    return TrackResult(res.xy, res.visible, res.confidence.astype(np.float32))


def _depth_video(frames, depths, intrinsics, masks, dt: DepthTracker) -> _DepthVideo:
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
    r = int(dt.window)
    window = np.stack(np.meshgrid(np.arange(-r, r + 1), np.arange(-r, r + 1)), -1).reshape(-1, 2)  # [n, 2]
    yy, xx = np.mgrid[:h, :w]
    return _DepthVideo(
        frames=frames,
        grays=[F.to_gray(f).astype(np.float32) for f in frames],
        depths=clean,
        masks=bool_masks,
        edges=[_edge_distance(clean[t], bool_masks[t], per_frame[t], dt.edge_fp) for t in range(num_frames)],
        intrinsics=per_frame,
        pixels=np.stack([xx, yy], -1).astype(np.float32),
        window=window,
        window_radius=np.linalg.norm(window, axis=1),
    )


def _start_depth_tracks(res: TrackResult, q, video: _DepthVideo) -> _DepthTracks:
    """The queries lifted to 3D with frame 0's depth, and their frame-0 3D neighbour ranking."""
    num_frames, num_points = res.visible.shape
    positions = _lift(q, _initial_depth(video.depths[0], q), video.intrinsics[0])  # [K, 3]
    history = np.zeros((num_frames, num_points, 3))
    history[0] = positions
    order = np.argsort(np.linalg.norm(positions[:, None] - positions[None], axis=2), axis=1)[:, 1:]
    return _DepthTracks(
        res, positions, history, last_seen=np.zeros(num_points, np.int64), trust=np.ones(num_points), order=order
    )


def _depth_step(video: _DepthVideo, state: _DepthTracks, t: int, flow, cfg: TracksParams) -> None:
    """One step t → t+1 of the depth-aware tracker (see :func:`track_points_depth`); updates ``state``."""
    dt = cfg.depth_tracker
    f_fw = flow(video.frames[t], video.frames[t + 1])
    f_bw = flow(video.frames[t + 1], video.frames[t])
    mask_dist = _mask_distance(video.masks[t + 1])
    samples = _motion_samples(video, t, f_fw, f_bw, cfg)
    moved = state.positions.copy()
    placed = _local_rigid_motion(video, state, t, samples, moved, dt)  # new position from a measurement
    if dt.own_flow:
        _own_flow(video, state, t, f_fw, f_bw, moved, placed, cfg)
    _move_with_neighbours(state, t, samples, moved, placed, dt)
    bad = ~np.isfinite(moved).all(1)
    moved[bad] = state.positions[bad]
    cam = video.intrinsics[t + 1]
    cur = state.res.xy[t]
    u = _proj(moved, cam)
    u = np.where(np.isfinite(u), u, cur)
    prob = _visible_probability(video.depths[t + 1], moved, u, cam, dt.depth_tol, dt.position_sigma)
    ok = _inside(u, *video.size) & (moved[:, 2] > 0) & (prob >= 0.5) & _mask_ok(mask_dist, u, cfg.mask_margin)
    if dt.reacquire_trust:
        _reacquire(video, state, t, u, ok)
    _snap_to_depth(video, t, moved, u, ok, dt.snap_px)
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
    back = tgt + F.sample(f_bw, tgt.reshape(-1, 2)).reshape(h, w, 2)
    fb_ok = F.fb_consistent(np.linalg.norm(back - pix, axis=-1), np.linalg.norm(f_fw, axis=-1), cfg.fb_abs, cfg.fb_rel)
    z1 = _depth_bilinear(d1, tgt.reshape(-1, 2)).reshape(h, w)
    e1 = F.sample(video.edges[t + 1], tgt.reshape(-1, 2)).reshape(h, w)
    g_back = cv2.remap(video.grays[t + 1], tgt[..., 0], tgt[..., 1], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
    photo = cv2.blur(np.abs(video.grays[t] - g_back), (5, 5)) <= cfg.photo_tol
    ok = (video.edges[t] >= cfg.depth_tracker.interior_px) & fb_ok & photo & (z1 > 0) & (e1 >= 1.0) & (d0 > 0)
    return _MotionSamples(ok, _lift(pix, d0, video.intrinsics[t]), _lift(tgt, z1, video.intrinsics[t + 1]))


def _local_rigid_motion(
    video: _DepthVideo, state: _DepthTracks, t: int, samples: _MotionSamples, moved, dt: DepthTracker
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
        dt.surface_fp + dt.surface_slope * video.window_radius[None]
    )
    weights = (in_image & samples.ok[py, px] & same).astype(np.float64)
    R, cs, cd = _kabsch(samples.src[py, px], samples.dst[py, px], weights)
    local = ((weights > 0).sum(1) >= dt.min_samples) & (positions[:, 2] > 0)
    moved[local] = _apply(R[local], cs[local], cd[local], positions[local])
    return local


def _own_flow(video: _DepthVideo, state: _DepthTracks, t: int, f_fw, f_bw, moved, placed, cfg: TracksParams):
    """Points visible at t and not yet placed follow their own flow vector where it is consistent (forward–backward,
    in the image, on valid depth, photometrically), within ``agree_px`` of their neighbours' motion, and lands on
    a surface at the depth it is expected at (its neighbours' motion, else its own last depth; within
    ``agree_fp`` footprints): a flow vector dragged onto an occluder would otherwise glue the point to the
    occluder. Updates ``moved`` and ``placed`` in place."""
    dt = cfg.depth_tracker
    d0, d1, cam = video.depths[t], video.depths[t + 1], video.intrinsics[t + 1]
    cur, was = state.res.xy[t], state.res.visible[t]
    own = np.nonzero(was & ~placed)[0]
    if not len(own):
        return
    target, err, disp = F.forward_backward_error(cur[own], f_fw, f_bw)
    z_target = _depth_bilinear(d1, target)
    z_start = _depth_bilinear(d0, cur[own])
    consistent = F.fb_consistent(err, disp, cfg.fb_abs, cfg.fb_rel) & (z_target > 0) & _inside(target, *video.size)
    consistent[consistent] &= _photo_ok(
        video.grays[t], cur[own[consistent]], video.grays[t + 1], target[consistent], cfg.photo_tol
    )
    own_points = _lift(target, z_target + np.where(z_start > 0, state.positions[own, 2] - z_start, 0.0), cam)
    nbr_points, has = _neighbour_motion(
        own, placed & was, moved, state.history, state.res.visible, state.last_seen, state.order, dt.long_neighbours
    )
    ref_z = np.where(has, nbr_points[:, 2], state.positions[own, 2])
    image_agrees = np.linalg.norm(_proj(own_points, cam) - _proj(nbr_points, cam), axis=1) <= dt.agree_px
    agree = (consistent & (~has | image_agrees)) & (
        np.abs(own_points[:, 2] - ref_z) <= dt.agree_fp * np.maximum(ref_z, 1e-6) / cam[0]
    )
    moved[own[agree]] = own_points[agree]
    placed[own[agree]] = True


def _move_with_neighbours(state: _DepthTracks, t: int, samples: _MotionSamples, moved, placed, dt: DepthTracker):
    """The points not placed by a measurement (occluded, or unmeasured) take the rigid motion of their neighbours
    since they were last visible; those without any tracked neighbour (e.g. the whole queried side turned away)
    move with the nearest visible surface (3D) of this step. Updates ``moved`` in place."""
    rest = np.nonzero(~placed)[0]
    if not len(rest):
        return
    was = state.res.visible[t]
    nbr_points, has = _neighbour_motion(
        rest, placed & was, moved, state.history, state.res.visible, state.last_seen, state.order, dt.long_neighbours
    )
    moved[rest[has]] = nbr_points[has]
    lone = rest[~has]
    if len(lone) and samples.ok.any():
        ys, xs = np.nonzero(samples.ok)
        moved[lone] = _sample_motion(
            state.positions[lone], samples.src[ys, xs], samples.dst[ys, xs], dt.long_neighbours * 2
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
        state.trust[i] = np.clip(_ncc(video.grays[a], state.res.xy[a, i], video.grays[t + 1], u[i]), 0.0, 1.0)


def _snap_to_depth(video: _DepthVideo, t: int, moved, u, ok, snap_px: float) -> None:
    """Visible points at least ``snap_px`` from edges take the observed depth of frame t+1 along their viewing
    ray (``moved`` updated in place)."""
    snap = np.nonzero(ok & (F.sample(video.edges[t + 1], u) >= snap_px))[0]
    if len(snap):
        cam = video.intrinsics[t + 1]
        zb = _depth_bilinear(video.depths[t + 1], u[snap])
        moved[snap] = _lift(u[snap], np.where(zb > 0, zb, moved[snap, 2]), cam)
