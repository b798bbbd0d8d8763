"""Geometry of the depth-aware tracker: depth lookups, lifting and projection, weighted rigid fits (Kabsch), depth
edges, the visibility depth test, and the rigid motion of neighbours or nearby motion samples. Points are in each
frame's camera coordinates (metres), pixels (x, y) with OpenCV pixel centres."""

from __future__ import annotations

import cv2
import numpy as np


def depth_at(depth, pts):
    """Nearest-pixel depth [N] at points [N, 2] (0 outside the image or where invalid)."""
    h, w = depth.shape
    c = np.round(pts).astype(np.int64)
    ok = (c[:, 0] >= 0) & (c[:, 0] < w) & (c[:, 1] >= 0) & (c[:, 1] < h)
    out = np.zeros(len(pts), np.float32)
    out[ok] = depth[c[ok, 1], c[ok, 0]]
    return np.where(np.isfinite(out), out, 0.0)


def depth_bilinear(depth, pts, rel: float = 0.02):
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
    return np.where(ok, (wts * d).sum(1), depth_at(depth, pts)).astype(np.float32)


def lift(pts, z, intrinsics):
    """Pixels [..., 2] at depths z [...] → camera points [..., 3] float64."""
    fx, fy, cx, cy = intrinsics
    return np.stack([(pts[..., 0] - cx) / fx * z, (pts[..., 1] - cy) / fy * z, z], axis=-1).astype(np.float64)


def project(points, intrinsics):
    """Camera points [N, 3] → pixels [N, 2] float32 (depth clamped to ≥ 1e-9)."""
    fx, fy, cx, cy = intrinsics
    z = np.where(points[:, 2] > 1e-9, points[:, 2], 1e-9)
    return np.stack([fx * points[:, 0] / z + cx, fy * points[:, 1] / z + cy], axis=1).astype(np.float32)


def kabsch(src, dst, weights):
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


def apply_rigid(R, cs, cd, points):
    """Points [K, 3] moved by the per-row rigid motions of :func:`kabsch`."""
    return np.einsum("kij,kj->ki", R, points - cs) + cd


def edge_distance(depth, mask, intrinsics, edge_fp):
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


def visible_probability(depth, points, u, intrinsics, tol_fp, sigma):
    """Depth test of camera points [N, 3] projected at u [N, 2]: the nearest pixel's depth is within ``tol_fp``
    pixel footprints of the point's, averaged over a Gaussian (``sigma`` px) of positions around u (5×5 samples)
    so that the decision is stable for points near a silhouette or a depth edge. Returns [N] in [0, 1]."""
    tol = tol_fp * np.maximum(points[:, 2], 1e-6) / intrinsics[0]
    if sigma <= 0:
        d = depth_at(depth, u)
        return ((d > 0) & (np.abs(d - points[:, 2]) < tol)).astype(np.float64)
    g = np.linspace(-1.5, 1.5, 5) * sigma
    offs = np.stack(np.meshgrid(g, g), -1).reshape(-1, 2)
    wts = np.exp(-(offs**2).sum(1) / (2 * sigma**2))
    wts /= wts.sum()
    p = np.zeros(len(points))
    for off, wt in zip(offs, wts):
        d = depth_at(depth, (u + off).astype(np.float32))
        p += wt * ((d > 0) & (np.abs(d - points[:, 2]) < tol))
    return p


def initial_depth(d0, q):
    """Depth of the queries on frame 0; queries on invalid depth take the nearest valid pixel's."""
    h, w = d0.shape
    z0 = depth_bilinear(d0, q)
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


def sample_motion(points, src, dst, k):
    """Points [R, 3] moved by the rigid motion (Kabsch) of their ``k`` nearest (3D) motion samples src → dst
    ([S, 3] each); translation only with fewer than 3 samples."""
    from scipy.spatial import cKDTree

    k = int(min(max(k, 1), len(src)))
    _, j = cKDTree(src).query(points, k=k)
    j = np.asarray(j).reshape(len(points), k)
    R, cs, cd = kabsch(src[j], dst[j], np.ones(j.shape))
    out = apply_rigid(R, cs, cd, points) if k >= 3 else points + (cd - cs)
    return out


def neighbour_motion(idx, anchors, positions_now, history, visible, last_seen, order, n):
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
    R, cs, cd = kabsch(history[a[:, None], j], positions_now[j], wgt)
    then = history[a, idx]
    out = apply_rigid(R, cs, cd, then)
    few = (cnt > 0) & (cnt < 3)
    out[few] = then[few] + (cd[few] - cs[few])
    return out, cnt > 0
