"""Flow chaining, forward–backward occlusion marking and mask propagation on synthetic warps with exact motion."""

import cv2
import numpy as np

from drops_core.pipeline.config import stage_config
from drops_core.preprocess import flow as flow_ops
from drops_core.preprocess.masks import iou, propagate_masks
from drops_core.preprocess.tracking import sample_queries, track_points
from tests.helpers.tracking_scenes import moving_disc, texture


def test_flow_recovers_translation():
    tex = texture(64, 64)
    A = np.float32([[1, 0, 1.5], [0, 1, -0.5]])
    b = cv2.warpAffine(tex, A, (64, 64), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REFLECT)
    f = flow_ops.FlowEstimator("dis")(tex, b)
    inner = f[12:-12, 12:-12].reshape(-1, 2)
    assert np.abs(np.median(inner, axis=0) - [1.5, -0.5]).max() < 0.1


def test_compose_translations():
    f1 = np.zeros((20, 20, 2), np.float32)
    f1[..., 0] = 1.0
    f2 = np.zeros((20, 20, 2), np.float32)
    f2[..., 1] = 2.0
    c = flow_ops.compose(f1, f2)
    assert np.allclose(c[5, 5], [1.0, 2.0])


def test_chained_tracks_follow_known_motion():
    frames, masks, affs = moving_disc()
    q = sample_queries(masks[0], 64, seed=0, erode=3)
    res = track_points(frames, q, stage_config("tracks"), masks=masks)
    errs = []
    for t, A in enumerate(affs):
        gt = q @ A[:, :2].T + A[:, 2]
        errs.append(np.linalg.norm(res.xy[t] - gt, axis=1)[res.visible[t]])
    e = np.concatenate(errs)
    assert np.median(e) < 0.5
    assert res.visible.mean() > 0.9
    assert res.xy.shape == (len(frames), len(q), 2) and res.confidence.dtype == np.float32


def test_forward_backward_marks_occlusion_and_refinds():
    """A square occluder slides over the disc: points under it become invisible, then are re-found."""
    frames, masks, affs = moving_disc(T=10, step=(0.0, 0.0), rot_deg=0.0)
    occl = []
    for t, f in enumerate(frames):
        f = f.copy()
        x0 = 5 + 10 * t  # occluder sweeps left to right across the disc
        f[20:70, x0 : x0 + 12] = (30, 200, 30)
        frames[t] = f
        occl.append((x0, x0 + 12))
    q = sample_queries(masks[0], 128, seed=0, erode=3)
    q = q[(q[:, 0] < 5) | (q[:, 0] > 5 + 12)]  # visible in frame 0
    res = track_points(frames, q, stage_config("tracks"))
    covered = np.zeros_like(res.visible)
    for t, (a, b) in enumerate(occl):
        covered[t] = (q[:, 0] >= a - 1) & (q[:, 0] <= b) & (q[:, 1] >= 20) & (q[:, 1] < 70)
    far = np.zeros_like(covered)
    for t, (a, b) in enumerate(occl):
        far[t] = (q[:, 0] < a - 6) | (q[:, 0] > b + 6)
    assert (~res.visible[covered]).mean() > 0.8  # occluded points are marked
    assert res.visible[far].mean() > 0.8  # points far from the occluder (including re-found ones) are visible
    refound = covered[3:6].any(0) & res.visible[-1] & far[-1]
    assert refound.sum() > 5


def test_sample_queries_spread_over_mask():
    m = np.zeros((50, 50), bool)
    m[10:40, 5:45] = True
    q = sample_queries(m, 100, seed=0)
    assert len(q) == 100 and m[q[:, 1].astype(int), q[:, 0].astype(int)].all()
    # coverage: every mask pixel is within a few pixels of a query
    ys, xs = np.nonzero(m)
    d = np.linalg.norm(np.stack([xs, ys], 1)[:, None] - q[None], axis=2).min(1)
    assert d.max() < 4.5


def test_mask_propagation_on_moving_shape():
    frames, masks, _ = moving_disc(T=10, step=(2.0, 1.0), rot_deg=3.0)
    out, conf = propagate_masks(frames, masks[0])
    ious = [iou(o, m) for o, m in zip(out, masks)]
    assert min(ious) > 0.9
    assert conf.shape == (10,) and (conf > 0.5).all()


def test_sample_takes_more_points_than_a_remap_side():
    """flow.sample of a 256² image's every pixel (65 536 points > cv2.remap's 32 767 map side; the tracks stage
    failed there) gives, point by point, exactly what one small remap per point gives."""
    rng = np.random.default_rng(0)
    field = rng.normal(size=(256, 256, 2)).astype(np.float32)
    pts = rng.uniform(-3, 259, size=(256 * 256 + 7, 2)).astype(np.float32)  # some outside: clamped to the border
    got = flow_ops.sample(field, pts)
    assert got.shape == (len(pts), 2)
    idx = rng.choice(len(pts), 300, replace=False)
    one = [
        cv2.remap(field, p[None, None, :1], p[None, None, 1:], cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE)
        for p in pts[idx]
    ]
    np.testing.assert_array_equal(got[idx], np.stack(one).reshape(-1, 2))
    assert flow_ops.sample(field[..., 0], pts[:5]).shape == (5,) and flow_ops.sample(field, pts[:0]).shape == (0, 2)
