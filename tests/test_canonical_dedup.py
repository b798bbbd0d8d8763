"""De-duplication rule on a hand-built two-view case: a plane seen from both sides, plus a patch that only the
second camera sees (it is hidden behind the plane from the first)."""

import numpy as np
import torch

from drops_core.cameras import Camera, look_at, pixel_rays
from drops_core.canonical.dedup import dedup_masks, empty_pixels, view_order
from drops_core.canonical.grids import grids_from_depth

S = 32


def _ray_plane_depth(cam, z_plane, half):
    """Depth [S, S] of the square |x|,|y| < half at world height z_plane (0 where the ray misses it)."""
    rays = pixel_rays(cam.K, S, S) @ cam.c2w[:3, :3].T                  # world dirs with unit camera z
    o = cam.center
    t = (z_plane - o[2]) / rays[..., 2]
    p = o + rays * t[..., None]
    hit = (np.abs(p[..., 0]) < half) & (np.abs(p[..., 1]) < half) & (t > 0)
    return np.where(hit, t, 0.0)


def test_two_facing_cameras():
    f = 40.0
    above = Camera(f, f, (S - 1) / 2, (S - 1) / 2, look_at([0, 0, 2], [0, 0, 0], up=(0, 1, 0)), S, S)
    below = Camera(f, f, (S - 1) / 2, (S - 1) / 2, look_at([0, 0, -2], [0, 0, 0], up=(0, 1, 0)), S, S)
    d0 = _ray_plane_depth(above, 0.0, 0.5)
    d1 = _ray_plane_depth(below, 0.0, 0.5)
    patch = _ray_plane_depth(below, -0.3, 0.12)                         # between the plane and `below`
    d1 = np.where(patch > 0, patch, d1)
    depth = np.stack([d0, d1]).astype(np.float32)
    mask = depth > 0
    g = grids_from_depth(depth, mask, np.ones(depth.shape + (3,), np.float32), [above, below])
    dd = dedup_masks(g.positions, g.scales, g.mask, torch.from_numpy(depth), [above, below], 0.1, 0.01)
    assert dd.shape == (2, 2, S, S)
    keep0 = dd[0]
    assert torch.equal(keep0[0], g.mask[0])                             # the starting view keeps everything
    plane1 = torch.from_numpy((d1 > 0) & (patch == 0))
    interior = torch.zeros(S, S, dtype=torch.bool)
    interior[4:-4, 4:-4] = True                                         # away from the plane's border
    covered = plane1 & interior
    assert covered.sum() > 100 and not keep0[1][covered].any()          # duplicate surface → masked
    occluded = torch.from_numpy(patch > 0)
    assert occluded.sum() > 10 and keep0[1][occluded].all()             # hidden behind the plane → kept
    # symmetric start: view 1 first keeps all of view 1, then masks view 0's plane where view 1 saw it
    assert torch.equal(dd[1][1], g.mask[1])
    assert (~dd[1][0][torch.from_numpy(d0 > 0) & interior]).sum() > 100


def test_empty_rule_and_order():
    T = torch.tensor([[0.05, 0.05, 0.5, 0.05]])
    rd = torch.tensor([[1.0, 1.5, 1.0, 0.0]])
    d = torch.tensor([[1.005, 1.0, 1.0, 1.0]])
    valid = torch.ones(1, 4, dtype=torch.bool)
    # covered + same depth → empty; covered at another depth, uncovered, or nothing rendered → kept
    assert empty_pixels(T, rd, d, valid, 0.1, 0.01).tolist() == [[True, False, False, False]]
    assert view_order(2, 4) == [2, 3, 0, 1]


def test_view_tau_pixel_footprints():
    from drops_core.canonical.dedup import view_tau
    from drops_core.cameras import Camera

    c = Camera(200.0, 200.0, 63.5, 63.5, np.eye(4), 128, 128)
    assert view_tau(c, 0.01) == 0.01                                   # relative (paper) form
    assert abs(view_tau(c, 0.01, 4.0) - 4.0 / 200.0) < 1e-12          # τ_px footprints D/f → relative τ_px / f


def test_refine_with_dedup_renders_only_kept_gaussians():
    """A de-duplication set restricts both the rendered Gaussians and the gradients to its kept pixels."""
    from drops_core.canonical.refine import GridModel, RefineConfig, refine, render_model
    from drops_core.cameras import Camera, look_at

    cams = [Camera(20.0, 20.0, 5.5, 5.5, look_at([0, 0, 2.0 * s], [0, 0, 0], [0, 1, 0]), 12, 12) for s in (1, -1)]
    depth = np.full((2, 12, 12), 2.0, np.float32)
    colors = np.full((2, 12, 12, 3), 0.5, np.float32)
    mask = np.ones((2, 12, 12), bool)
    keep = torch.zeros(1, 2, 12, 12, dtype=torch.bool)
    keep[0, 0] = True                                                    # only view 0's pixels
    model = GridModel(depth, colors, mask, cams)
    assert model.gaussians(keep[0])[0].shape[0] == 144 and model.gaussians()[0].shape[0] == 288
    bg = np.ones(3, np.float32)
    with torch.no_grad():
        img = render_model(model, [cams[0]], bg, keep[0])
    target = (img * 0).numpy()                                          # pull every rendered colour to black
    refine(model, [cams[0]], target, bg, RefineConfig(iterations=3, batch_views=1, tv_weight=0.0), dedup=keep)
    with torch.no_grad():
        c = model.colors()
    assert (c[0] < 0.5).any() and torch.equal(c[1], torch.full_like(c[1], 0.5))   # view 1 never rendered
