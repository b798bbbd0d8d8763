"""drops_core.motion losses, SSIM, neighbours, track rendering (toy cases with known answers)."""

import numpy as np
import pytest
import torch

from drops_core.motion import (
    build_coarse_neighbours,
    build_dense_neighbours,
    build_neighbours,
    coarse_isometry_loss,
    dense_isometry_loss,
    depth_loss,
    neighbour_distances,
    photometric_loss,
    predicted_tracks,
    render_track_features,
    reprojected_depth_loss,
    rigidity_loss,
    sample_depth,
    ssim,
    track_loss,
)
from drops_core.quaternion import quat_normalize, quat_rotate

pytestmark = pytest.mark.usefixtures("one_torch_thread")  # tiny tensors (tests/conftest.py)


# -- SSIM / photometric --------------------------------------------------------------------
def test_ssim_identical_is_one():
    img = torch.rand(20, 24, 3)
    assert abs(float(ssim(img, img)) - 1.0) < 1e-6
    assert abs(float(ssim(img, img, padding="valid")) - 1.0) < 1e-6


def test_ssim_matches_skimage():
    skm = pytest.importorskip("skimage.metrics")
    g = np.random.default_rng(0)
    a = g.random((32, 40, 3)).astype(np.float64)
    b = np.clip(a + 0.2 * g.standard_normal(a.shape), 0, 1)
    ref = skm.structural_similarity(
        a, b, gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1.0, channel_axis=-1
    )
    ours = float(ssim(torch.from_numpy(a), torch.from_numpy(b), padding="valid"))
    assert abs(ours - ref) < 1e-3


def test_ssim_is_differentiable():
    a = torch.rand(16, 16, 3, requires_grad=True)
    (1 - ssim(a, torch.rand(16, 16, 3))).backward()
    assert a.grad.abs().sum() > 0


def test_photometric_loss_known_values():
    gt = torch.rand(16, 16, 3) * 0.8
    assert float(photometric_loss(gt, gt, ssim_weight=0.25)) == pytest.approx(0.0, abs=1e-6)
    assert float(photometric_loss(gt + 0.1, gt, ssim_weight=0.0)) == pytest.approx(0.1, abs=1e-6)
    mask = torch.zeros(16, 16, dtype=torch.bool)
    mask[:8] = True
    pred = gt.clone()
    pred[8:] += 0.5  # error only outside the mask
    assert float(photometric_loss(pred, gt, mask=mask, ssim_weight=0.0)) == pytest.approx(0.0, abs=1e-6)
    full = photometric_loss(gt + 0.1, gt, ssim_weight=0.25)
    assert float(full) > 0.1  # SSIM term adds (1 - SSIM) * 0.25 > 0 for a shifted image


# -- tracks / depth ------------------------------------------------------------------------
def test_track_loss_offset():
    gt = torch.rand(50, 2) * 100
    pred = gt + torch.tensor([1.0, 2.0])
    assert float(track_loss(pred, gt)) == pytest.approx(3.0, abs=1e-5)
    vis = torch.ones(50, dtype=torch.bool)
    pred2 = pred.clone()
    pred2[:10] += 1000.0
    vis[:10] = False
    assert float(track_loss(pred2, gt, vis)) == pytest.approx(3.0, abs=1e-4)
    conf = torch.ones(50)
    conf[10:] = 0.5
    pred3 = pred.clone()
    pred3[:10] += torch.tensor([3.0, 0.0])  # error 6 with weight 1, error 3 with weight 0.5
    expected = (10 * 6.0 + 40 * 0.5 * 3.0) / (10 + 40 * 0.5)
    assert float(track_loss(pred3, gt, None, conf)) == pytest.approx(expected, abs=1e-4)
    assert float(track_loss(pred, gt, torch.zeros(50, dtype=torch.bool))) == 0.0


def test_depth_loss_uses_intersection_of_masks():
    H, W = 8, 8
    gt = torch.full((H, W), 2.0)
    pred = torch.full((H, W, 1), 2.5)
    alpha = torch.ones(H, W, 1)
    gt_mask = torch.zeros(H, W, dtype=torch.bool)
    gt_mask[:, :4] = True
    pred[:, 4:] = 100.0  # outside GT mask: ignored
    alpha[:2] = 0.1  # rendered background: ignored
    pred[:2] = -50.0
    gt[7, 0] = 0.0  # invalid GT depth: ignored
    pred[7, 0] = 9.0
    assert float(depth_loss(pred, gt, alpha, gt_mask)) == pytest.approx(0.5, abs=1e-6)


def test_reprojected_depth_loss_bilinear_and_invalid():
    H, W = 10, 12
    xs = torch.arange(W).float()
    D = (1.0 + 0.1 * xs)[None].repeat(H, 1)  # linear in x: bilinear sampling is exact
    D[:, 9:] = 0.0  # invalid region
    xy = torch.tensor([[2.5, 3.0], [4.25, 7.5], [10.0, 2.0], [-3.0, 1.0]])
    d, valid = sample_depth(D, xy)
    torch.testing.assert_close(d[:2], torch.tensor([1.25, 1.425]))
    assert valid.tolist() == [True, True, False, False]
    pred_z = torch.tensor([1.25 + 0.5, 1.425 - 0.25, 99.0, 99.0])
    assert float(reprojected_depth_loss(pred_z, D, xy)) == pytest.approx(0.375, abs=1e-5)
    vis = torch.tensor([True, False, True, True])
    assert float(reprojected_depth_loss(pred_z, D, xy, vis)) == pytest.approx(0.5, abs=1e-5)
    # pixel convention: centre of the top-left pixel is (0, 0)
    d0, _ = sample_depth(D, torch.tensor([[0.0, 0.0], [8.0, 9.0]]))
    torch.testing.assert_close(d0, torch.tensor([1.0, 1.8]))


# -- isometry / rigidity -------------------------------------------------------------------
def cloud(n=400, seed=0):
    return torch.randn(n, 3, generator=torch.Generator().manual_seed(seed))


def test_isometry_zero_for_rigid_motion():
    mu = cloud()
    q = quat_normalize(torch.tensor([[0.3, -0.2, 0.5, 0.1]])).expand(mu.shape[0], 4)
    mu_t = quat_rotate(q, mu) + torch.tensor([1.0, 2.0, -3.0])
    nb_c = build_coarse_neighbours(mu, fraction=0.1, min_points=64, k_fraction=0.1, min_k=1)
    nb_d = build_dense_neighbours(mu, k=20, beta=2.0)
    assert float(coarse_isometry_loss(mu, mu_t, nb_c)) == pytest.approx(0.0, abs=1e-5)
    assert float(dense_isometry_loss(mu, mu_t, nb_d)) == pytest.approx(0.0, abs=1e-5)


def test_isometry_of_scaled_cloud_known_value():
    mu = cloud()
    s, L = 1.5, 2.0
    nb = build_neighbours(mu, k=5, length_scale=L)
    d0 = (mu[nb.anchors][:, None] - mu[nb.index]).norm(dim=-1)  # [N, 5]
    expected = (s - 1) * float(d0.sum()) / (mu.shape[0] * L)
    assert float(dense_isometry_loss(mu, s * mu, nb)) == pytest.approx(expected, rel=1e-5)
    # precomputed canonical distances (what the trainer passes) give the same value
    assert torch.equal(neighbour_distances(mu, nb), d0)
    assert float(dense_isometry_loss(mu, s * mu, nb, d0=d0)) == float(dense_isometry_loss(mu, s * mu, nb))
    # exact toy: 3 points on a line, one neighbour each
    p = torch.tensor([[0.0, 0, 0], [1.0, 0, 0], [3.0, 0, 0]])
    nb1 = build_neighbours(p, k=1)
    assert nb1.index[:, 0].tolist() == [1, 0, 1]
    # distances 1, 1, 2 -> scaled by 2: |1-2| + |1-2| + |2-4| = 4, / 3 anchors
    assert float(coarse_isometry_loss(p, 2 * p, nb1)) == pytest.approx(4 / 3)


def test_neighbour_weights():
    mu = cloud(200)
    feats = torch.randn(200, 8)
    nb = build_neighbours(mu, k=4, features=feats)
    f = torch.nn.functional.normalize(feats, dim=-1)
    cos = (f[nb.anchors][:, None] * f[nb.index]).sum(-1).clamp(min=0)
    torch.testing.assert_close(nb.weight, cos)
    nb_d = build_dense_neighbours(mu, k=4, beta=2000.0, length_scale=10.0)
    d = (mu[nb_d.anchors][:, None] - mu[nb_d.index]).norm(dim=-1)
    torch.testing.assert_close(nb_d.weight, torch.exp(-2000.0 * (d / 10.0) ** 2))
    nb_c = build_coarse_neighbours(cloud(10000), fraction=0.01, min_points=64, k_fraction=0.01, min_k=1)
    assert nb_c.anchors.numel() == 100 and nb_c.k == 1  # 1 % and 1 % of it
    assert torch.isin(nb_c.index, nb_c.anchors).all()  # neighbours within the subset


def test_rigidity_loss():
    mu = cloud(300)
    nb = build_coarse_neighbours(mu, fraction=0.2, min_points=64, k_fraction=0.05, min_k=1)
    q = quat_normalize(torch.tensor([0.9, 0.1, -0.3, 0.2])).expand(300, 4).clone()
    assert float(rigidity_loss(q, nb)) == pytest.approx(0.0, abs=1e-7)
    q[::2] = -q[::2]  # q and -q: same rotation
    assert float(rigidity_loss(q, nb)) == pytest.approx(0.0, abs=1e-7)
    p = torch.zeros(3, 3)
    p[1, 0], p[2, 0] = 1.0, 3.0
    nb1 = build_neighbours(p, k=1)  # 0<->1, 2->1
    qs = torch.tensor([[1.0, 0, 0, 0], [1.0, 0, 0, 0], [0.0, 1, 0, 0]])
    assert float(rigidity_loss(qs, nb1)) == pytest.approx(2.0 / 3.0)  # only anchor 2: |(1,-1,0,0)|_1


# -- track rendering -----------------------------------------------------------------------
class FakeRasterOutput:
    def __init__(self, features, alpha):
        self.features, self.alpha = features, alpha
        self.depth, self.meta = None, {}


def nearest_splat_render_fn(means, quats, scales, opacities, features, K, w2c, width, height, **kw):
    """TEST DOUBLE for drops_core.render.rasterize: each Gaussian writes its feature to the
    nearest pixel of its projection (nearest camera z wins); alpha 1 there, 0 elsewhere."""
    K = K.reshape(3, 3)
    w2c = w2c.reshape(4, 4)
    cam = means @ w2c[:3, :3].T + w2c[:3, 3]
    uv = cam @ K.T
    xy = (uv[:, :2] / uv[:, 2:]).round().long()
    feats = torch.zeros(height, width, features.shape[1])
    alpha = torch.zeros(height, width, 1)
    zbuf = torch.full((height, width), float("inf"))
    for i in range(means.shape[0]):
        x, y = int(xy[i, 0]), int(xy[i, 1])
        if 0 <= x < width and 0 <= y < height and cam[i, 2] < zbuf[y, x]:
            zbuf[y, x] = cam[i, 2]
            feats[y, x] = features[i]
            alpha[y, x] = 1.0
    return FakeRasterOutput(feats[None], alpha[None])


def _pixel_plane(W, H, z=4.0):
    """Gaussians (means [H·W, 3], identity quats [H·W, 4]) on the pixel centres of the camera K (f = 20,
    centre 7.5) at identity pose, on the plane at depth ``z``."""
    ys, xs = torch.meshgrid(torch.arange(H).float(), torch.arange(W).float(), indexing="ij")
    means = torch.stack([(xs - 7.5) / 20 * z, (ys - 7.5) / 20 * z, torch.full_like(xs, z)], -1).reshape(-1, 3)
    quats = torch.zeros(len(means), 4)
    quats[:, 0] = 1
    return means, quats, z


def test_render_track_features_and_predicted_tracks():
    W = H = 16
    K = torch.tensor([[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]])
    w2c_ref = torch.eye(4)
    means_ref, quats, z = _pixel_plane(W, H)
    N = means_ref.shape[0]
    motion = torch.tensor([0.2, -0.4, 1.0])  # world translation at t
    means_t = means_ref + motion
    w2c_t = torch.eye(4)
    w2c_t[:3, 3] = torch.tensor([0.0, 0.0, 1.0])  # camera t moved 1 m back
    K_t = torch.tensor([[30.0, 0, 8.0], [0, 30.0, 8.0], [0, 0, 1]])
    fmap, alpha = render_track_features(
        nearest_splat_render_fn,
        means_ref,
        quats,
        torch.full((N,), 0.01),
        torch.ones(N),
        means_t,
        K,
        w2c_ref,
        w2c_t,
        W,
        H,
    )
    assert fmap.shape == (H, W, 3) and alpha.shape == (H, W, 1)
    query = torch.tensor([[3.0, 4.0], [10.0, 12.0], [7.0, 7.0]])
    xy, zt = predicted_tracks(fmap, K_t, query)
    idx = (query[:, 1] * W + query[:, 0]).long()
    cam_t = means_t[idx] + w2c_t[:3, 3]
    exp_xy = (cam_t @ K_t.T)[:, :2] / cam_t[:, 2:]
    torch.testing.assert_close(xy, exp_xy)
    torch.testing.assert_close(zt, torch.full((3,), z + 1.0 + 1.0))
    assert float(track_loss(xy, exp_xy + torch.tensor([1.0, 2.0]))) == pytest.approx(3.0, abs=1e-4)


def test_track_rendering_with_real_rasterizer_gradients():
    rasterize = pytest.importorskip("drops_core.render.rasterize").rasterize
    W = H = 16
    K = torch.tensor([[20.0, 0, 7.5], [0, 20.0, 7.5], [0, 0, 1]])
    means_ref, quats, z = _pixel_plane(W, H)
    N = means_ref.shape[0]
    shift = torch.zeros(3, requires_grad=True)

    def render_fn(*a, **k):
        return rasterize(*a, backend="torch", **k)

    def track(means_t):
        fmap, _ = render_track_features(
            render_fn,
            means_ref,
            quats,
            torch.full((N,), 0.05),
            torch.full((N,), 0.98),
            means_t,
            K,
            torch.eye(4),
            torch.eye(4),
            W,
            H,
        )
        return predicted_tracks(fmap, K, torch.tensor([[7.0, 8.0]]))

    xy0, z0 = track(means_ref)
    xy, zt = track(means_ref + torch.tensor([0.2, 0.0, 0.0]) + shift)
    # the blend weights do not depend on means_t; at constant z the projection is affine in x,
    # so a 0.2 m shift at z = 4 with f = 20 moves the predicted track by exactly 1 px
    torch.testing.assert_close(xy - xy0.detach(), torch.tensor([[1.0, 0.0]]), atol=1e-4, rtol=0)
    torch.testing.assert_close(zt, torch.tensor([4.0]), atol=1e-4, rtol=0)
    assert (xy0 - torch.tensor([[7.0, 8.0]])).abs().max() < 0.5
    track_loss(xy, xy0.detach() + torch.tensor([[2.0, 0.0]])).backward()
    assert shift.grad[0] < 0  # moving right reduces the loss
