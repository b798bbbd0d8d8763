"""Mesh-to-video alignment maths: PnP with outliers, lifting render pixels with depth, scale from depth, the
similarity composition, and the fundamental-matrix verification (synthetic data, no rendering)."""

import numpy as np
import pytest

from drops_core.cameras import Camera, intrinsics_matrix, invert_rigid, look_at, project
from drops_core.errors import MissingCheckpointError
from drops_core.inthewild.align import scale_from_depth
from drops_core.inthewild.matching import Mast3rMatcher, Matches, make_matcher, verify_fundamental
from drops_core.inthewild.pnp import lift_to_3d, solve_pnp
from drops_core.inthewild.render_mesh import decompose_similarity, similarity
from drops_core.inthewild.select_view import fibonacci_sphere, ring_directions

K = intrinsics_matrix(200.0, 200.0, 63.5, 63.5)


def _rot(axis, deg):
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    a = np.deg2rad(deg)
    Kx = np.array([[0, -axis[2], axis[1]], [axis[2], 0, -axis[0]], [-axis[1], axis[0], 0]])
    return np.eye(3) + np.sin(a) * Kx + (1 - np.cos(a)) * Kx @ Kx


def _angle_deg(Ra, Rb):
    return np.degrees(np.arccos(np.clip((np.trace(Ra @ Rb.T) - 1) / 2, -1, 1)))


def test_pnp_recovers_pose_with_outliers():
    rng = np.random.default_rng(0)
    X = rng.uniform(-0.4, 0.4, (300, 3))  # mesh points [N, 3]
    pose = np.eye(4)
    pose[:3, :3] = _rot([0.3, -1.0, 0.5], 137.0)
    pose[:3, 3] = [0.05, -0.03, 2.2]
    uv, z = project(X, K, pose)
    assert (z > 0).all()
    uv = uv + rng.normal(0, 0.2, uv.shape)  # 0.2 px noise
    bad = rng.choice(len(X), 90, replace=False)  # 30 % gross outliers
    uv[bad] = rng.uniform(0, 128, (90, 2))
    res = solve_pnp(X, uv, K, ransac_px=1.5)
    assert res is not None
    assert _angle_deg(res.pose[:3, :3], pose[:3, :3]) < 0.1
    assert np.linalg.norm(res.pose[:3, 3] - pose[:3, 3]) < 0.005 * np.linalg.norm(pose[:3, 3])
    good = np.setdiff1d(np.arange(len(X)), bad)
    assert res.inliers[good].mean() > 0.95 and res.inliers[bad].mean() < 0.1
    assert res.rms_px < 0.5


def test_pnp_too_few_points_gives_none():
    assert solve_pnp(np.zeros((4, 3)), np.zeros((4, 2)), K) is None


def test_lift_to_3d_inverts_projection_and_rejects_edges():
    cam = Camera(200.0, 200.0, 63.5, 63.5, look_at([0, -2.0, 0.3], [0, 0, 0]), 128, 128)
    depth = np.zeros((128, 128), np.float32)
    depth[20:100, 20:100] = 2.0  # a fronto-parallel square at z = 2
    xy = np.array([[50.3, 60.7], [21.5, 40.0], [19.5, 40.0], [110.0, 5.0]])
    Xw, valid = lift_to_3d(xy, depth, cam)
    assert valid.tolist() == [True, True, False, False]  # inside / inside / straddles the edge / off
    uv, z = project(Xw[:2], cam.K, cam.w2c)
    np.testing.assert_allclose(uv, xy[:2], atol=1e-9)
    np.testing.assert_allclose(z, 2.0, atol=1e-6)


def test_scale_from_depth_median_ratio():
    rng = np.random.default_rng(1)
    render = np.zeros((64, 64), np.float32)
    render[10:50, 12:52] = rng.uniform(1.0, 1.5, (40, 40))
    s = 1.37
    video = render * s * (1 + rng.normal(0, 0.003, render.shape)).astype(np.float32)
    video[10:14, 12:52] = 9.0  # a band of wrong depth (occluder): rejected by the median
    vmask = video > 0
    est, n, spread = scale_from_depth(video, vmask, render, render > 0)
    assert abs(est / s - 1) < 0.002
    assert n > 1000 and spread < 0.01


def test_similarity_composition_about_the_camera_centre():
    """PnP on the unscaled mesh gives x_true = s (R X + t); the world similarity c2w · diag(s) · P reproduces
    the true world points and its depth in the camera is s × the unscaled render depth."""
    rng = np.random.default_rng(2)
    X = rng.uniform(-0.3, 0.3, (50, 3))
    S_true = similarity(_rot([1, 2, 3], 70.0), [0.1, -0.2, 0.05], 0.8)
    w2c = look_at([1.5, -1.5, 0.6], [0, 0, 0])
    Y = X @ S_true[:3, :3].T + S_true[:3, 3]  # true world points
    cam_true = Y @ w2c[:3, :3].T + w2c[:3, 3]
    # the pose PnP would find for the unscaled mesh: same image, camera-frame points divided by s
    s = 0.8
    P = np.eye(4)
    P[:3, :3] = w2c[:3, :3] @ S_true[:3, :3] / s
    P[:3, 3] = (w2c[:3, :3] @ S_true[:3, 3] + w2c[:3, 3]) / s
    cam_unscaled = X @ P[:3, :3].T + P[:3, 3]
    np.testing.assert_allclose(cam_unscaled[:, :2] / cam_unscaled[:, 2:], cam_true[:, :2] / cam_true[:, 2:], atol=1e-12)
    np.testing.assert_allclose(cam_true[:, 2] / cam_unscaled[:, 2], s, rtol=1e-12)
    S = invert_rigid(w2c) @ np.diag([s, s, s, 1.0]) @ P
    np.testing.assert_allclose(S, S_true, atol=1e-12)
    R, t, s_est = decompose_similarity(S)
    assert abs(s_est - 0.8) < 1e-12 and abs(np.linalg.det(R) - 1) < 1e-12


def test_fundamental_verification_separates_true_matches():
    rng = np.random.default_rng(3)
    X = rng.uniform(-0.5, 0.5, (80, 3))
    a, _ = project(X, K, look_at([0, -2, 0.2], [0, 0, 0]))
    b, _ = project(X, K, look_at([0.6, -1.9, 0.4], [0, 0, 0]))
    b[:20] = rng.uniform(0, 128, (20, 2))
    inl = verify_fundamental(Matches(a, b, np.ones(len(a))), 1.0)
    assert inl[20:].mean() > 0.9 and inl[:20].mean() < 0.3


def test_candidate_directions():
    d = fibonacci_sphere(100)
    np.testing.assert_allclose(np.linalg.norm(d, axis=1), 1.0)
    assert abs(d.mean(0)).max() < 0.02  # evenly spread
    h = fibonacci_sphere(50, hemisphere=True, up=(0, 1, 0))
    assert (h[:, 1] >= -1e-9).all()
    r = ring_directions(np.array([0, 0, 1.0]), 10.0, 6)
    np.testing.assert_allclose(np.degrees(np.arccos(r[:, 2])), 10.0, atol=1e-9)


def test_mast3r_adapter_needs_a_local_checkpoint(tmp_path):
    with pytest.raises(MissingCheckpointError, match="mast3r"):
        make_matcher("mast3r", None)
    missing = tmp_path / "MASt3R_missing.pth"
    with pytest.raises(MissingCheckpointError, match=str(missing)):
        Mast3rMatcher(missing)
