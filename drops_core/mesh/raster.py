"""A small software triangle rasteriser for the report's mesh stills (no OpenGL on a headless machine).

OpenCV pinhole (:class:`drops_core.cameras.Camera`), pixel centres at integer coordinates. Every face whose three
vertices are in front of the camera is scan-converted over its pixel bounding box (vectorised over all
face × pixel candidates), depth-tested per pixel on the perspective-correct depth, coloured by its barycentric blend
of vertex colours and shaded with a headlight (ambient 0.35 + 0.65 · |n · view|), rendered at ``supersample``² the
size and box-filtered.
"""

from __future__ import annotations

import numpy as np

AMBIENT = 0.35
CHUNK = 2_000_000  # face × pixel candidates per batch


def render_mesh(vertices, faces, colors, camera, background=(1.0, 1.0, 1.0), supersample: int = 2):
    """(rgb [H, W, 3] float32 in [0, 1], coverage [H, W] float32 in [0, 1]) of the mesh from ``camera``."""
    s = int(supersample)
    R, t = camera.w2c[:3, :3], camera.w2c[:3, 3]
    pc = np.asarray(vertices, np.float64) @ R.T + t  # [V, 3] camera frame
    W, H = camera.width * s, camera.height * s
    fx, fy = camera.fx * s, camera.fy * s
    cx, cy = (camera.cx + 0.5) * s - 0.5, (camera.cy + 0.5) * s - 0.5
    with np.errstate(divide="ignore", invalid="ignore"):
        uv = np.stack([fx * pc[:, 0] / pc[:, 2] + cx, fy * pc[:, 1] / pc[:, 2] + cy], 1)
    faces = np.asarray(faces, np.int64)
    faces = faces[(pc[faces, 2] > 1e-6).all(1)]
    pix, z, f, bary = _fragments(uv, pc[:, 2], faces, W, H)
    rgb = np.empty((H * W, 3), np.float32)
    rgb[:] = np.asarray(background, np.float32)
    cover = np.zeros(H * W, np.float32)
    if len(pix):
        first = _nearest(pix, z)
        pix, f, bary = pix[first], f[first], bary[first]
        col = (bary[..., None] * np.asarray(colors, np.float32)[faces[f]]).sum(1)
        rgb[pix] = np.clip(col * _shade(pc, faces)[f, None], 0, 1)
        cover[pix] = 1.0
    rgb, cover = rgb.reshape(H, W, 3), cover.reshape(H, W)
    return _downsample(rgb, s), _downsample(cover, s)


def _fragments(uv, z, faces, W, H):
    """(pixel index [M], depth [M], face [M], barycentrics [M, 3]) of every pixel centre inside a face."""
    out = ([], [], [], [])
    tri = uv[faces]  # [F, 3, 2]
    lo = np.clip(np.ceil(tri.min(1)), 0, [W, H]).astype(np.int64)
    hi = np.clip(np.floor(tri.max(1)), -1, [W - 1, H - 1]).astype(np.int64)
    n = np.maximum(hi - lo + 1, 0)
    count = n[:, 0] * n[:, 1]
    keep = np.nonzero(count > 0)[0]
    step = max(1, len(keep) * CHUNK // max(int(count[keep].sum()), 1))  # faces per batch
    for a in range(0, len(keep), step):
        idx = keep[a : a + step]
        f = np.repeat(idx, count[idx])
        local = np.arange(len(f)) - np.repeat(np.cumsum(count[idx]) - count[idx], count[idx])
        px = lo[f, 0] + local % n[f, 0]
        py = lo[f, 1] + local // n[f, 0]
        b = _barycentric(tri[f], px, py)
        inside = (b >= -1e-9).all(1)
        f, px, py, b = f[inside], px[inside], py[inside], b[inside]
        inv = (b / z[faces[f]]).sum(1)  # perspective-correct: 1/z is affine in screen space
        bp = b / z[faces[f]] / inv[:, None]
        for lst, v in zip(out, (py * W + px, 1.0 / inv, f, bp)):
            lst.append(v)
    if not out[0]:
        return np.zeros(0, np.int64), np.zeros(0), np.zeros(0, np.int64), np.zeros((0, 3))
    return tuple(np.concatenate(v) for v in out)


def _barycentric(tri, px, py):
    """[M, 3] screen-space barycentrics of points (px, py) in triangles ``tri`` [M, 3, 2] (NaN-free: a degenerate
    triangle gives −1, outside)."""
    a, b, c = tri[:, 0], tri[:, 1], tri[:, 2]
    area = (b[:, 0] - a[:, 0]) * (c[:, 1] - a[:, 1]) - (b[:, 1] - a[:, 1]) * (c[:, 0] - a[:, 0])
    ok = np.abs(area) > 1e-12
    area = np.where(ok, area, 1.0)
    w0 = ((b[:, 0] - px) * (c[:, 1] - py) - (b[:, 1] - py) * (c[:, 0] - px)) / area
    w1 = ((c[:, 0] - px) * (a[:, 1] - py) - (c[:, 1] - py) * (a[:, 0] - px)) / area
    out = np.stack([w0, w1, 1.0 - w0 - w1], 1)
    out[~ok] = -1.0
    return out


def _nearest(pix, z):
    """Indices of the nearest fragment per pixel."""
    order = np.lexsort((z, pix))
    first = np.ones(len(order), bool)
    first[1:] = pix[order][1:] != pix[order][:-1]
    return order[first]


def _shade(pc, faces):
    """[F] headlight shading of each face (camera-frame vertices ``pc``)."""
    v = pc[faces]
    n = np.cross(v[:, 1] - v[:, 0], v[:, 2] - v[:, 0])
    n /= np.maximum(np.linalg.norm(n, axis=1, keepdims=True), 1e-20)
    view = v.mean(1)
    view /= np.maximum(np.linalg.norm(view, axis=1, keepdims=True), 1e-20)
    return (AMBIENT + (1 - AMBIENT) * np.abs((n * view).sum(1))).astype(np.float32)


def _downsample(a, s: int):
    if s == 1:
        return a
    H, W = a.shape[0] // s, a.shape[1] // s
    return a.reshape(H, s, W, s, *a.shape[2:]).mean((1, 3))
