"""Depth-aware tracking (local rigid 3D motion of dense flow samples + depth test) on synthetic scenes with known
motion and depth: a textured disc (with a sweeping occluder) and an analytically rendered spinning sphere."""

import numpy as np

from drops_core.pipeline.config import stage_config
from drops_core.preprocess.tracking import depth_geometry as geom
from drops_core.preprocess.tracking import sample_queries, track_points_depth
from tests.helpers.tracking_scenes import moving_disc, spinning_sphere

K = (80.0, 80.0, 47.5, 47.5)
CFG = stage_config("tracks")  # the tracker options the demo runs with


def _scene(T=10, occluder=True):
    """The moving disc at 2 m; optionally a square occluder at 1 m sweeping across it (not part of the object)."""
    frames, masks, affs = moving_disc(T=T, step=(1.0, 0.5), rot_deg=1.5)
    depths, spans = [], []
    for t in range(T):
        d = np.where(masks[t], 2.0, 0.0).astype(np.float32)
        x0 = 5 + 9 * t
        if occluder:
            f = frames[t].copy()
            f[20:75, x0 : x0 + 12] = (30, 200, 30)
            frames[t] = f
            d[20:75, x0 : x0 + 12] = 1.0
            m = masks[t].copy()
            m[20:75, x0 : x0 + 12] = False
            masks[t] = m
        depths.append(d)
        spans.append((x0, x0 + 12))
    return frames, masks, depths, affs, spans


def _gt(q, affs):
    return np.stack([q @ A[:, :2].T + A[:, 2] for A in affs])  # [T, K, 2]


def test_depth_tracker_follows_known_motion():
    frames, masks, depths, affs, _ = _scene(occluder=False)
    q = sample_queries(masks[0], 64, seed=0, erode=3)
    res = track_points_depth(frames, q, depths, K, CFG, masks=masks)
    e = np.linalg.norm(res.xy - _gt(q, affs), axis=2)
    assert np.median(e[res.visible]) < 0.5
    assert res.visible.mean() > 0.9
    assert res.xy.shape == (len(frames), len(q), 2) and res.confidence.dtype == np.float32
    assert (res.confidence >= 0).all() and (res.confidence <= 1).all()


def test_depth_test_marks_occlusion_and_refinds():
    """Points behind the nearer occluder fail the depth test, move with their neighbours, and come back; flow
    dragged along by the fast occluder does not drag the points next to it."""
    frames, masks, depths, affs, spans = _scene()
    q = sample_queries(masks[0], 128, seed=0, erode=3)
    res = track_points_depth(frames, q, depths, [K] * len(frames), CFG, masks=masks)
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
    err = np.linalg.norm(res.xy - gt, axis=2)
    assert np.median(err[-1][refound]) < 1.5  # the occluded points moved with the disc while hidden
    assert np.percentile(err[far], 90) < 1.5  # nothing dragged along with the occluder


def test_own_flow_must_land_at_the_expected_depth():
    """With every visible point forced onto its own flow vector (no local-sample fits), flow dragged along by the
    fast occluder (1 m nearer) would carry the points next to it away; the depth-agreement check (``agree_fp``)
    refuses a flow vector that lands that far off the point's expected depth."""
    frames, masks, depths, affs, spans = _scene()
    q = sample_queries(masks[0], 128, seed=0, erode=3)
    gt = _gt(q, affs)
    far = np.zeros((len(frames), len(q)), bool)
    for t, (a, b) in enumerate(spans):
        far[t] = (gt[t, :, 0] < a - 4) | (gt[t, :, 0] > b + 4)
    errs = {}
    off = 1e6  # the largest value a param may take (drops_core.bounds.MAX_SCALAR; inf is refused): the check is off
    for agree_fp in (CFG.depth_tracker.agree_fp, off):
        cfg = stage_config("tracks", depth_tracker={"min_samples": 10**6, "agree_fp": agree_fp})
        res = track_points_depth(frames, q, depths, K, cfg, masks=masks)
        errs[agree_fp] = np.linalg.norm(res.xy - gt, axis=2)[far]
    assert errs[off].max() > 8  # without the check some points ride off on the occluder
    assert errs[CFG.depth_tracker.agree_fp].max() < 6


def test_reacquired_points_are_trusted_as_much_as_they_still_look_alike():
    """Points picked up again after the occluder has passed keep a high confidence when they look as they did
    when last seen, and get a low one when the surface they come back on looks different (here: its texture
    inverted wherever the occluder has passed)."""
    frames, masks, depths, affs, spans = _scene()
    q = sample_queries(masks[0], 128, seed=0, erode=3)
    gt = _gt(q, affs)
    changed = [f.copy() for f in frames]
    for t, (a, _) in enumerate(spans):
        m = masks[t].copy()
        m[:, a:] = False  # object pixels the occluder has already passed over
        changed[t][m] = 255 - changed[t][m]
    conf = {}
    for name, fr in (("same", frames), ("changed", changed)):
        res = track_points_depth(fr, q, depths, K, CFG, masks=masks)
        covered = np.zeros_like(res.visible)
        for t, (a, b) in enumerate(spans):
            covered[t] = (gt[t, :, 0] >= a - 0.5) & (gt[t, :, 0] <= b - 0.5) & (gt[t, :, 1] >= 20) & (gt[t, :, 1] < 75)
        back = covered[1:-2].any(0) & res.visible[-1]  # hidden at some point, visible at the end
        assert back.sum() > 5
        conf[name] = float(np.median(res.confidence[-1][back]))
    assert conf["same"] > 0.6
    assert conf["changed"] < 0.2


def test_spinning_sphere_tracks_turn_away_and_return():
    """Points carried behind the sphere's fixed silhouette are marked occluded (flow there follows the outline),
    the facing ones stay accurate, and those that turned away are found again when the sphere turns back."""
    frames, depths, masks, Kc, gt = spinning_sphere()
    q = sample_queries(masks[0], 150, seed=0, erode=2)
    xy, cos = gt(q)
    res = track_points_depth(frames, q, depths, Kc, CFG, masks=masks)
    err = np.linalg.norm(res.xy - xy, axis=2)
    front, back = cos > 0.3, cos < -0.2
    assert np.median(err[1:][front[1:]]) < 0.5
    assert res.visible[front].mean() > 0.9
    assert (~res.visible[back]).mean() > 0.95
    returned = (cos < -0.1).any(0) & front[-1]  # turned away, facing again at the end
    assert returned.sum() > 30
    assert res.visible[-1][returned].mean() > 0.8
    assert np.median(err[-1][returned]) < 4.0


def test_depth_tracker_degenerate_inputs():
    frames, masks, depths, _, _ = _scene(T=3, occluder=False)
    res = track_points_depth(frames, np.zeros((0, 2), np.float32), depths, K, CFG, masks=masks)
    assert res.xy.shape == (3, 0, 2) and res.visible.shape == (3, 0)
    one = track_points_depth(frames[:1], np.array([[40.0, 40.0]], np.float32), depths[:1], K, CFG)
    assert one.visible.all() and np.allclose(one.xy[0], [40, 40])


def test_kabsch_recovers_rigid_motion():
    rng = np.random.default_rng(0)
    S = rng.normal(size=(2, 20, 3))
    a = 0.4
    R = np.array([[np.cos(a), -np.sin(a), 0], [np.sin(a), np.cos(a), 0], [0, 0, 1]])
    D = S @ R.T + np.array([0.1, -0.2, 0.3])
    W = np.ones((2, 20))
    W[1, 10:] = 0.0  # weights select points
    D[1, 10:] += 5.0  # outliers with zero weight
    Rh, cs, cd = geom.kabsch(S, D, W)
    assert np.allclose(Rh, R[None], atol=1e-8)
    assert np.allclose(geom.apply_rigid(Rh, cs, cd, S[:, 0]), D[:, 0], atol=1e-8)


def test_depth_bilinear_and_edges():
    d = np.zeros((10, 10), np.float32)
    d[:, :5] = 2.0 + 0.01 * np.arange(5)[None]  # a gentle slope …
    d[:, 5:] = 3.0  # … next to a far step
    z = geom.depth_bilinear(d, np.array([[1.5, 4.0], [4.4, 4.0], [7.2, 7.7]], np.float32))
    assert np.isclose(z[0], 2.015, atol=1e-5)  # interpolated on one surface
    assert np.isclose(z[1], 2.04)  # across the step: nearest pixel, no blend
    assert np.isclose(z[2], 3.0)
    e = geom.edge_distance(d, None, K, edge_fp=4.0)  # footprint 2/80 m: the 1 m step is an edge
    assert e[5, 4] <= 1.0 and e[5, 5] <= 1.0 and e[5, 2] > 1.5 and e[5, 0] > 3.0
    m = np.ones((10, 10), bool)
    m[:, 8:] = False
    assert geom.edge_distance(d, m, K, 4.0)[5, 8] == 0  # off the mask


def test_visible_probability_depth_test():
    d = np.zeros((20, 20), np.float32)
    d[:, :10] = 2.0
    fp = 2.0 / K[0]
    X = np.array([[0, 0, 2.0], [0, 0, 2.0 + 10 * fp], [0, 0, 2.0], [0, 0, 2.0]])
    u = np.array([[5.0, 5.0], [5.0, 5.0], [9.5, 5.0], [15.0, 5.0]], np.float32)
    p = geom.visible_probability(d, X, u, K, tol_fp=3.0, sigma=0.7)
    assert p[0] > 0.99 and p[1] < 0.01 and 0.3 < p[2] < 0.7 and p[3] < 0.01  # on, behind, on the edge, off
    u[2, 0] = 9.3  # nearest pixel 9: on the surface
    assert geom.visible_probability(d, X, u, K, tol_fp=3.0, sigma=0.0).tolist() == [1.0, 0.0, 1.0, 0.0]
