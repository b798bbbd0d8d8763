"""Depth-aware tracking (local rigid 3D motion + depth test) on a synthetic disc with known motion and depth."""

import numpy as np

from drops_core.preprocess.tracks import sample_queries, track_points_depth
from tests.test_preprocess_flow import _moving_disc

K = (80.0, 80.0, 47.5, 47.5)


def _scene(T=10, occluder=True):
    """The moving disc at 2 m; optionally a square occluder at 1 m sweeping across it (not part of the object)."""
    frames, masks, affs = _moving_disc(T=T, step=(1.0, 0.5), rot_deg=1.5)
    depths, spans = [], []
    for t in range(T):
        d = np.where(masks[t], 2.0, 0.0).astype(np.float32)
        x0 = 5 + 9 * t
        if occluder:
            f = frames[t].copy()
            f[20:75, x0:x0 + 12] = (30, 200, 30)
            frames[t] = f
            d[20:75, x0:x0 + 12] = 1.0
            m = masks[t].copy()
            m[20:75, x0:x0 + 12] = False
            masks[t] = m
        depths.append(d)
        spans.append((x0, x0 + 12))
    return frames, masks, depths, affs, spans


def _gt(q, affs):
    return np.stack([q @ A[:, :2].T + A[:, 2] for A in affs])  # [T, K, 2]


def test_depth_tracker_follows_known_motion():
    frames, masks, depths, affs, _ = _scene(occluder=False)
    q = sample_queries(masks[0], 64, erode=3)
    res = track_points_depth(frames, q, depths, K, masks=masks)
    e = np.linalg.norm(res.xy - _gt(q, affs), axis=2)
    assert np.median(e[res.visible]) < 0.5
    assert res.visible.mean() > 0.9
    assert res.xy.shape == (len(frames), len(q), 2) and res.confidence.dtype == np.float32


def test_depth_test_marks_occlusion_and_refinds():
    """Points behind the nearer occluder fail the depth test, move with their neighbours, and come back."""
    frames, masks, depths, affs, spans = _scene()
    q = sample_queries(masks[0], 128, erode=3)
    res = track_points_depth(frames, q, depths, [K] * len(frames), masks=masks)
    gt = _gt(q, affs)
    covered = np.zeros_like(res.visible)
    far = np.zeros_like(res.visible)
    for t, (a, b) in enumerate(spans):
        x, y = gt[t, :, 0], gt[t, :, 1]
        covered[t] = (x >= a - 0.5) & (x <= b - 0.5) & (y >= 20) & (y < 75)
        far[t] = (x < a - 4) | (x > b + 4)
    assert (~res.visible[covered]).mean() > 0.9  # occluded points are marked
    assert res.visible[far].mean() > 0.85  # points clear of the occluder (including re-found ones) are visible
    refound = covered[2:6].any(0) & far[-1] & res.visible[-1]
    assert refound.sum() > 5
    err = np.linalg.norm(res.xy[-1] - gt[-1], axis=1)
    assert np.median(err[refound]) < 1.5  # the occluded points moved with the disc while hidden
