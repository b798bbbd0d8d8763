"""3D-track visualisation: trajectories of a subset of Gaussians projected into a novel view and drawn as
coloured polylines over that view's render (OpenCV drawing). Colour = the track's canonical position (normalised
x, y, z → RGB), so nearby points share hues. Tracks are not occlusion-tested (the paper draws them on top)."""

from __future__ import annotations

import cv2
import numpy as np

from drops_core.cameras import Camera, project


def select_tracks(model, num: int, fg_threshold: float = 0.5, seed: int = 0) -> np.ndarray:
    """[M ≤ num] Gaussian indices: farthest-point sample of the foreground Gaussians (``fg >= fg_threshold``; all
    Gaussians if none is) at frame 0, spread over the object; the first one drawn with ``seed``."""
    m = model.means[0].detach().cpu().numpy().astype(np.float64)
    cand = np.nonzero(model.canonical.fg.detach().cpu().numpy() >= fg_threshold)[0]
    if len(cand) == 0:
        cand = np.arange(len(m))
    num = min(num, len(cand))
    rng = np.random.default_rng(seed)
    chosen = [int(rng.integers(len(cand)))]
    d = np.linalg.norm(m[cand] - m[cand[chosen[0]]], axis=1)
    for _ in range(num - 1):
        j = int(d.argmax())
        chosen.append(j)
        d = np.minimum(d, np.linalg.norm(m[cand] - m[cand[j]], axis=1))
    return cand[np.asarray(chosen)]


def track_colours(points0: np.ndarray) -> np.ndarray:
    """[M, 3] points → [M, 3] uint8 RGB from their normalised coordinates."""
    lo, hi = points0.min(0), points0.max(0)
    c = (points0 - lo) / np.maximum(hi - lo, 1e-9)
    return (40 + 200 * c).astype(np.uint8)


def draw_tracks(
    image,
    camera: Camera,
    paths: np.ndarray,
    colours: np.ndarray,
    upto: int | None = None,
    tail: int | None = None,
    thickness: int = 1,
) -> np.ndarray:
    """Draw paths [T, M, 3] (world metres) onto ``image`` ([H, W, 3] float in [0, 1] or uint8) up to frame ``upto``
    (inclusive; all frames by default), the last ``tail`` frames only if given. Returns [H, W, 3] uint8."""
    img = image if image.dtype == np.uint8 else (np.clip(image, 0, 1) * 255 + 0.5).astype(np.uint8)
    img = np.ascontiguousarray(img.copy())
    T, M, _ = paths.shape
    upto = T - 1 if upto is None else int(upto)
    start = 0 if tail is None else max(0, upto - tail)
    uv, z = project(paths[start : upto + 1].reshape(-1, 3), camera.K, camera.w2c)
    uv = uv.reshape(-1, M, 2)
    ok = (z.reshape(-1, M) > 0.01) & np.isfinite(uv).all(-1)
    shift = 4  # sub-pixel precision for cv2
    pts = np.round(uv * (1 << shift)).astype(np.int64)
    for k in range(M):
        col = tuple(int(c) for c in colours[k])
        for t in range(1, pts.shape[0]):
            if ok[t - 1, k] and ok[t, k]:
                cv2.line(img, tuple(pts[t - 1, k]), tuple(pts[t, k]), col, thickness, cv2.LINE_AA, shift)
        if ok[-1, k]:
            cv2.circle(img, tuple(pts[-1, k]), 2 << shift, col, -1, cv2.LINE_AA, shift)
    return img


def track_visualisation(
    model, camera: Camera, num_tracks: int, background, backend: str, tail: int | None, upscale: int, progress=None
):
    """(still [H, W, 3] uint8: all trajectories over the last frame's render, video frames [T × [H, W, 3] uint8]:
    the render at t with each trajectory up to t, its last ``tail`` frames only if given). ``upscale`` renders at a
    larger size for thinner lines."""
    from drops_core.novel_view import render_model

    cam = camera if upscale == 1 else camera.scaled(upscale)
    idx = select_tracks(model, num_tracks)
    paths = model.means[:, idx].detach().cpu().numpy().astype(np.float64)  # [T, M, 3]
    colours = track_colours(paths[0])
    frames = []
    T = model.num_frames
    it = range(T) if progress is None else progress(range(T), total=T, desc="tracks")
    r = None
    for t in it:
        r = render_model(model, cam, t, background=background, backend=backend)
        frames.append(draw_tracks(r.rgb, cam, paths, colours, upto=t, tail=tail))
    still = draw_tracks(r.rgb, cam, paths, colours)  # the last frame's render, full trajectories
    return still, frames
