"""De-duplication rule on a hand-built two-view case: a plane seen from both sides, plus a patch that only the
second camera sees (it is hidden behind the plane from the first)."""

import numpy as np
import torch

from drops_core.cameras import Camera, look_at, pixel_rays
from drops_core.canonical.dedup import dedup_masks, empty_pixels, view_order
from drops_core.canonical.grids import grids_from_depth
from drops_core.pipeline.config import stage_config

S = 32


def _ray_plane_depth(cam, z_plane, half):
    """Depth [S, S] of the square |x|,|y| < half at world height z_plane (0 where the ray misses it)."""
    rays = pixel_rays(cam.K, S, S) @ cam.c2w[:3, :3].T  # world dirs with unit camera z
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
    patch = _ray_plane_depth(below, -0.3, 0.12)  # between the plane and `below`
    d1 = np.where(patch > 0, patch, d1)
    depth = np.stack([d0, d1]).astype(np.float32)
    mask = depth > 0
    g = grids_from_depth(depth, mask, np.ones(depth.shape + (3,), np.float32), [above, below])
    dd = dedup_masks(
        g.positions,
        g.scales,
        g.mask,
        torch.from_numpy(depth),
        [above, below],
        0.1,
        0.01,
        depth_tau_px=None,
        depth_test="band",
    )
    assert dd.shape == (2, 2, S, S)
    keep0 = dd[0]
    assert torch.equal(keep0[0], g.mask[0])  # the starting view keeps everything
    plane1 = torch.from_numpy((d1 > 0) & (patch == 0))
    interior = torch.zeros(S, S, dtype=torch.bool)
    interior[4:-4, 4:-4] = True  # away from the plane's border
    covered = plane1 & interior
    assert covered.sum() > 100 and not keep0[1][covered].any()  # duplicate surface → masked
    occluded = torch.from_numpy(patch > 0)
    assert occluded.sum() > 10 and keep0[1][occluded].all()  # hidden behind the plane → kept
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
    from drops_core.cameras import Camera
    from drops_core.canonical.dedup import view_tau

    c = Camera(200.0, 200.0, 63.5, 63.5, np.eye(4), 128, 128)
    assert view_tau(c, 0.01, None) == 0.01  # relative (paper) form
    assert abs(view_tau(c, 0.01, 4.0) - 4.0 / 200.0) < 1e-12  # τ_px footprints D/f → relative τ_px / f


def test_refine_with_dedup_renders_only_kept_gaussians():
    """A de-duplication set restricts both the rendered Gaussians and the gradients to its kept pixels."""
    from drops_core.cameras import Camera, look_at
    from drops_core.canonical.refine import GridModel, refine, render_model

    cams = [Camera(20.0, 20.0, 5.5, 5.5, look_at([0, 0, 2.0 * s], [0, 0, 0], [0, 1, 0]), 12, 12) for s in (1, -1)]
    depth = np.full((2, 12, 12), 2.0, np.float32)
    colors = np.full((2, 12, 12, 3), 0.5, np.float32)
    mask = np.ones((2, 12, 12), bool)
    keep = torch.zeros(1, 2, 12, 12, dtype=torch.bool)
    keep[0, 0] = True  # only view 0's pixels
    model = GridModel(depth, colors, mask, cams)
    assert model.gaussians(keep[0])[0].shape[0] == 144 and model.gaussians()[0].shape[0] == 288
    bg = np.ones(3, np.float32)
    with torch.no_grad():
        img = render_model(model, [cams[0]], bg, keep[0])
    target = (img * 0).numpy()  # pull every rendered colour to black
    cfg = stage_config("canonical_refine", iterations=3, batch_views=1, lr_depth=1e-4, lr_color=5e-3, tv_weight=0.0)
    refine(model, [cams[0]], target, bg, cfg, dedup=keep)
    with torch.no_grad():
        c = model.colors()
    assert (c[0] < 0.5).any() and torch.equal(c[1], torch.full_like(c[1], 0.5))  # view 1 never rendered


def _plane_and_patch():
    """One camera 2 m above a plane (z = 0) that fills the image, with a square patch 0.5 m above the plane."""
    f = 16.0
    cam = Camera(f, f, (S - 1) / 2, (S - 1) / 2, look_at([0, 0, 2], [0, 0, 0], up=(0, 1, 0)), S, S)
    depth = np.full((S, S), 2.0, np.float32)
    depth[10:22, 10:22] = 1.5
    return cam, depth


def test_band_transmittance_ignores_occluder_tails():
    """Per-band coverage: the surface behind the splat tails of a nearer part is still covered at its depth, while
    the blended expected depth there is off by more than τ (why the literal test keeps a ring of duplicates)."""
    from drops_core.canonical.dedup import band_transmittance
    from drops_core.canonical.render import isotropic, render

    cam, d = _plane_and_patch()
    g = grids_from_depth(d[None], np.ones((1, S, S), bool), np.ones((1, S, S, 3), np.float32), [cam])
    mu, s = g.positions[0].reshape(-1, 3), g.scales[0].reshape(-1)
    # plane hidden under the patch is not represented (only what the view sees was placed): at the patch pixels
    # a query at the plane's depth finds only the occluder in front -> not covered (T = 1)
    plane_depth = torch.full((S, S), 2.0)
    T_plane = band_transmittance(mu, s, cam, plane_depth, 0.05)
    T_own = band_transmittance(mu, s, cam, torch.from_numpy(d), 0.05)
    assert float(T_own[2:-2, 2:-2].max()) < 0.1  # every pixel covered at its own depth
    assert float(T_plane[12:20, 12:20].min()) == 1.0  # only occluders in front
    assert float(band_transmittance(mu, s, cam, torch.full((S, S), 3.0), 0.05)[2:-2, 2:-2].min()) == 1.0
    assert float(band_transmittance(mu, s, cam, torch.full((S, S), 1.0), 0.05).min()) == 1.0  # nothing there
    # the plane pixels next to the patch: covered at their depth, but the expected depth is blended
    q, sc = isotropic(s)
    _, rd, alpha = render(mu, q, sc, torch.full_like(s, 0.98), torch.ones(len(s), 1), [cam])
    ring = (slice(10, 22), 22)
    assert float(T_own[ring].max()) < 0.1 and float(alpha[0, ..., 0][ring].min()) > 0.9
    assert float(((rd[0, ..., 0][ring] - 2.0).abs() / 2.0).max()) > 0.05


def test_band_test_removes_contour_duplicates():
    """The same view twice: everything in the second copy is a duplicate. The band test empties all of it; the
    literal (expected-depth) test keeps a ring around the patch's contour."""
    cam, d = _plane_and_patch()
    depth = np.stack([d, d])
    mask = np.ones(depth.shape, bool)
    g = grids_from_depth(depth, mask, np.ones(depth.shape + (3,), np.float32), [cam, cam])
    band = dedup_masks(
        g.positions,
        g.scales,
        g.mask,
        torch.from_numpy(depth),
        [cam, cam],
        0.1,
        0.05,
        depth_tau_px=None,
        starts=[0],
        depth_test="band",
    )[0]
    literal = dedup_masks(
        g.positions,
        g.scales,
        g.mask,
        torch.from_numpy(depth),
        [cam, cam],
        0.1,
        0.05,
        depth_tau_px=None,
        starts=[0],
        depth_test="expected",
    )[0]
    inner = torch.zeros(S, S, dtype=torch.bool)
    inner[2:-2, 2:-2] = True  # away from the image border
    assert not band[1][inner].any()
    assert literal[1][inner].sum() >= 20  # the contour ring (both sides)
    assert torch.equal(band[0], g.mask[0]) and torch.equal(literal[0], g.mask[0])
    import pytest

    with pytest.raises(ValueError, match="depth_test"):
        dedup_masks(
            g.positions,
            g.scales,
            g.mask,
            torch.from_numpy(depth),
            [cam, cam],
            0.1,
            0.05,
            depth_tau_px=None,
            depth_test="median",
        )
