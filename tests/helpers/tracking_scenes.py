"""Synthetic tracking scenes with exact motion (tests/preprocess/): a textured disc translating and rotating, and a
ray-cast spinning sphere with depth."""

import cv2
import numpy as np


def texture(h, w, seed=0):
    rng = np.random.default_rng(seed)
    t = rng.random((h // 4, w // 4, 3)).astype(np.float32)
    t = cv2.resize(t, (w, h), interpolation=cv2.INTER_CUBIC)
    return (np.clip(t, 0, 1) * 255).astype(np.uint8)


def moving_disc(T=8, size=96, r=18, step=(1.5, 0.75), rot_deg=2.0):
    """A textured disc on a grey background translating by ``step`` px and rotating per frame.
    Returns frames, masks, and the affine A_t mapping frame-0 pixels to frame t."""
    tex = texture(size, size, seed=1)
    c0 = np.array([size * 0.4, size * 0.45])
    frames, masks, affs = [], [], []
    yy, xx = np.mgrid[:size, :size]
    disc = ((xx - c0[0]) ** 2 + (yy - c0[1]) ** 2 <= r * r).astype(np.float32)
    for t in range(T):
        A = cv2.getRotationMatrix2D((float(c0[0]), float(c0[1])), rot_deg * t, 1.0)
        A[:, 2] += np.array(step) * t
        img = cv2.warpAffine(tex, A, (size, size), flags=cv2.INTER_LINEAR)
        m = cv2.warpAffine(disc, A, (size, size), flags=cv2.INTER_LINEAR) > 0.5
        bg = np.full_like(img, 120)
        frames.append(np.where(m[..., None], img, bg).astype(np.uint8))
        masks.append(m)
        affs.append(A)
    return frames, masks, affs


def spinning_sphere(T=30, size=64, f=80.0, radius=0.5, dist=2.0, amplitude=80.0, ss=3, seed=0):
    """A sphere with a smooth random colour texture, turning about the camera's vertical axis by
    amplitude · sin(π t / (T − 1)) degrees (out to ±80° and back), ray-cast with 3×3 supersampled colour and
    point-sampled depth. Its silhouette stays put while the surface slides through it. Returns frames, depths,
    masks, intrinsics and ``gt(queries, frame=0) → (xy [T, K, 2], cos of the viewing angle [T, K]; > 0 = facing)``
    for queries at ``frame``."""
    rng = np.random.default_rng(seed)
    dirs = rng.normal(size=(6, 3))
    dirs /= np.linalg.norm(dirs, axis=1, keepdims=True)
    freq, phase = rng.uniform(25, 40, 6), rng.uniform(0, 2 * np.pi, (6, 3))
    Kc = (f, f, (size - 1) / 2, (size - 1) / 2)
    C = np.array([0.0, 0.0, dist])

    def albedo(P):  # canonical surface points [..., 3] → RGB in [0, 1]
        s = np.sin(np.einsum("...j,kj->...k", P, dirs)[..., None] * freq[:, None] + phase)
        return np.clip(0.5 + 0.64 * s.mean(-2), 0, 1)

    def rot(t):
        a = np.radians(amplitude * np.sin(np.pi * t / (T - 1)))
        return np.array([[np.cos(a), 0, np.sin(a)], [0, 1, 0], [-np.sin(a), 0, np.cos(a)]])

    def cast(px, py, t):
        d = np.stack([(px - Kc[2]) / Kc[0], (py - Kc[3]) / Kc[1], np.ones_like(px)], -1)
        d /= np.linalg.norm(d, axis=-1, keepdims=True)
        b = (d * C).sum(-1)
        disc = b**2 - (C @ C - radius**2)
        X = d * (b - np.sqrt(np.maximum(disc, 0)))[..., None]
        return disc > 0, X, (X - C) @ rot(t)  # hit, camera point, canonical point R^T (X - C)

    frames, depths, masks = [], [], []
    yy, xx = np.mgrid[:size, :size].astype(np.float64)
    sub = (np.arange(ss) + 0.5) / ss - 0.5
    for t in range(T):
        col = np.zeros((size, size, 3))
        for dy in sub:
            for dx in sub:
                hit, _, P = cast(xx + dx, yy + dy, t)
                col += np.where(hit[..., None], albedo(P), 1.0)
        hit, X, _ = cast(xx, yy, t)
        frames.append((col / ss**2 * 255 + 0.5).astype(np.uint8))
        depths.append(np.where(hit, X[..., 2], 0.0).astype(np.float32))
        masks.append(hit)

    def gt(queries, frame=0):
        _, _, P = cast(queries[:, 0].astype(np.float64), queries[:, 1].astype(np.float64), frame)
        xy, cos = [], []
        for t in range(T):
            Xt = P @ rot(t).T + C
            xy.append(np.stack([Kc[0] * Xt[:, 0] / Xt[:, 2] + Kc[2], Kc[1] * Xt[:, 1] / Xt[:, 2] + Kc[3]], 1))
            cos.append(-((Xt - C) / radius * Xt).sum(1) / np.linalg.norm(Xt, axis=1))
        return np.stack(xy), np.stack(cos)

    return frames, depths, masks, Kc, gt
