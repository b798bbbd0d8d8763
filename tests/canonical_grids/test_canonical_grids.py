"""Grid ↔ Gaussian back-projection, TV of grids, virtual cameras and the canonical artifact round trip."""

import numpy as np
import torch

from drops_core.cameras import Camera, backproject_depth, look_at, pixel_rays, project
from drops_core.canonical.grids import backproject_grids, grids_from_depth, to_gaussian_set
from drops_core.canonical.tv import masked_tv
from drops_core.canonical.virtual_cameras import inward_cameras, placement_directions, stereo_right
from drops_core.canonical_grids import depth_of
from drops_core.formats.grids import load_canonical, save_canonical
from drops_core.geometry import BBox
from drops_core.splats import SCALE_FACTOR


def _cams(n=2, size=12):
    return [
        Camera(20.0, 22.0, 5.5, 6.0, look_at([2 * np.cos(a), 2 * np.sin(a), 0.7], [0, 0, 0]), size, size)
        for a in np.linspace(0, 2, n)
    ]


def test_backprojection_is_ray_times_depth():
    cams = _cams()
    rng = np.random.default_rng(0)
    depth = rng.uniform(1.5, 2.5, (2, 12, 12)).astype(np.float32)
    pos, s = backproject_grids(torch.from_numpy(depth), cams)
    for j, c in enumerate(cams):
        cam_pts = pixel_rays(c.K, 12, 12) * depth[j][..., None]  # camera space
        world = cam_pts @ c.c2w[:3, :3].T + c.c2w[:3, 3]
        np.testing.assert_allclose(pos[j].numpy(), world, atol=1e-5)
        ref, rc = backproject_depth(depth[j], c.K, c.w2c)
        np.testing.assert_allclose(pos[j].numpy()[rc[:, 0], rc[:, 1]], ref, atol=1e-5)
        np.testing.assert_allclose(s[j].numpy(), depth[j] / c.fx * SCALE_FACTOR, rtol=1e-6)
        uv, z = project(pos[j].reshape(-1, 3).numpy().astype(np.float64), c.K, c.w2c)  # back to its own pixel
        u, v = np.meshgrid(np.arange(12), np.arange(12))
        np.testing.assert_allclose(uv, np.stack([u.ravel(), v.ravel()], 1), atol=1e-3)
        np.testing.assert_allclose(z, depth[j].ravel(), rtol=1e-5)


def test_tv_constant_ramp_and_mask():
    mask = torch.ones(2, 6, 7, dtype=torch.bool)
    assert float(masked_tv(torch.full((2, 6, 7, 3), 0.3), mask)) == 0.0
    x = torch.arange(7, dtype=torch.float32)
    ramp = (0.25 * x).expand(2, 6, 7)  # g = a·x, a = 0.25 → TV a per view
    np.testing.assert_allclose(float(masked_tv(ramp, mask)), 2 * 0.25, rtol=1e-6)
    both = ramp + 0.5 * torch.arange(6, dtype=torch.float32)[:, None]  # + b·y → a + b per view
    np.testing.assert_allclose(float(masked_tv(both, mask)), 2 * 0.75, rtol=1e-6)
    m = mask.clone()
    m[:, :, 3] = False  # a jump hidden behind invalid pixels
    step = torch.where(x > 3, 10.0, 0.0).expand(2, 6, 7)
    assert float(masked_tv(step, m)) == 0.0


def test_face_cameras_frame_the_box_and_stereo_disparity():
    box = BBox((-0.5, -0.3, -0.2), (0.4, 0.3, 0.6))
    cams = inward_cameras(box, 6, "faces", 32, distance=1.0)
    for c in cams:
        uv, z = project(box.corners(), c.K, c.w2c)
        assert (z > 0).all() and (uv >= -1e-6).all() and (uv <= 31 + 1e-6).all()
        uvc, _ = project(box.centre[None], c.K, c.w2c)
        np.testing.assert_allclose(uvc[0], [15.5, 15.5], atol=1e-6)
    assert placement_directions("corners", 8).shape == (8, 3)
    right = stereo_right(cams[0], 0.1)
    p = box.centre[None] + 0.05
    (ul, _), zl = project(p, cams[0].K, cams[0].w2c)[0][0], project(p, cams[0].K, cams[0].w2c)[1][0]
    ur = project(p, right.K, right.w2c)[0][0, 0]
    np.testing.assert_allclose(ul - ur, cams[0].fx * 0.1 / zl, rtol=1e-9)


def test_canonical_roundtrip(tmp_path):
    cams = _cams(3)
    rng = np.random.default_rng(1)
    depth = rng.uniform(1.5, 2.5, (3, 12, 12)).astype(np.float32)
    mask = rng.random((3, 12, 12)) > 0.3
    colors = rng.random((3, 12, 12, 3)).astype(np.float32)
    dd = rng.random((3, 3, 12, 12)) > 0.5
    g = grids_from_depth(depth, mask, colors, cams, rng.random((3, 12, 12, 4)).astype(np.float32), dd)
    save_canonical(tmp_path, g, cams, 0.1)
    h, cams2 = load_canonical(tmp_path)
    assert torch.equal(h.mask, g.mask) and torch.equal(h.dedup_masks, g.dedup_masks)
    np.testing.assert_allclose(h.positions.numpy(), g.positions.numpy(), atol=1e-6)
    np.testing.assert_allclose(h.features.numpy(), g.features.numpy(), atol=1e-6)
    np.testing.assert_allclose(depth_of(h, cams2).numpy(), np.where(g.mask, depth, 0), rtol=1e-5, atol=1e-6)
    gs = to_gaussian_set(h, h.dedup_masks[0])
    assert len(gs) == int((h.mask & h.dedup_masks[0]).sum())
    gs.save_ply(tmp_path / "c.ply")
    assert (tmp_path / "c.ply").stat().st_size > 0
