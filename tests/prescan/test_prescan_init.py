"""Pre-scan initialisation: visual hull carving and depth back-projection."""

from __future__ import annotations

import numpy as np
import torch

from drops_core.cameras import project
from drops_core.prescan.init import init_from_depth, initialise, visual_hull
from drops_core.prescan.views import camera_extent, look_at_point, split_holdout
from tests.helpers.prescan_synthetic import orbit_cameras, sphere_views

CENTRE = np.array([0.1, -0.05, 0.05])
RADIUS = 0.5


def _views(size=48):
    cams = orbit_cameras(10, size, distance=3.0, elevations=(-40.0, 0.0, 40.0))
    return sphere_views(cams, CENTRE, RADIUS)


def test_visual_hull_contains_sphere_and_is_tighter_than_its_box():
    views = _views()
    surf, kept, size = visual_hull(views, resolution=32, min_fraction=0.95)
    rng = np.random.default_rng(0)
    # points inside the sphere (shrunk by half a voxel diagonal and a pixel footprint: masks are sampled at the
    # nearest pixel) all lie in a kept voxel
    pixel = 2.5 / views[0].camera.fx
    d = rng.normal(size=(2000, 3))
    d /= np.linalg.norm(d, axis=1, keepdims=True)
    inner = CENTRE + d * (RADIUS - 0.87 * size - pixel) * rng.uniform(0, 1, (2000, 1)) ** (1 / 3)
    dist, _ = __import__("scipy.spatial", fromlist=["cKDTree"]).cKDTree(kept).query(inner, p=np.inf)
    assert (dist <= 0.5 * size + 1e-9).all()
    # tighter than the bounding box: hull volume well below (2r)^3 (sphere: 0.52 of it)
    vol = len(kept) * size**3
    assert vol < 0.8 * (2 * RADIUS) ** 3
    assert vol > 0.45 * (2 * RADIUS) ** 3
    # surface voxels sit near the sphere surface
    r = np.linalg.norm(surf - CENTRE, axis=1)
    assert r.min() > RADIUS - 2 * size
    assert np.median(np.abs(r - RADIUS)) < 3 * size


def test_hull_initialisation_gives_foreground_surface_gaussians():
    views = _views(32)
    g, mode = initialise(
        views, "hull", 400, np.random.default_rng(0), plain_background=True, hull_resolution=24, hull_min_fraction=0.95
    )
    assert mode == "hull" and len(g) == 400
    assert torch.all(g.fg == 1)
    r = (g.means.double() - torch.tensor(CENTRE)).norm(dim=1)
    assert float((r - RADIUS).abs().median()) < 0.1
    assert torch.allclose(g.colors, torch.full_like(g.colors, 0.5), atol=1e-6)


def test_depth_init_backprojects_onto_the_surface_with_pixel_colours():
    views = _views(24)[:3]
    v = views[0]
    # paint each pixel a distinct colour to check colour lookup
    h, w = v.mask.shape
    rr, cc = np.mgrid[0:h, 0:w]
    v.image[...] = np.stack([rr / h, cc / w, np.full_like(rr, 0.25, dtype=float)], -1)
    one = [v]
    n_fg = int((v.depth > 0).sum())
    g = init_from_depth(one, budget=10 * n_fg, rng=np.random.default_rng(0))
    assert len(g) == n_fg
    p = g.means.double().numpy()
    assert np.allclose(np.linalg.norm(p - CENTRE, axis=1), RADIUS, atol=1e-4)
    uv, z = project(p, v.camera.K, v.camera.w2c)
    px = np.rint(uv).astype(int)
    assert np.allclose(uv, px, atol=1e-3)  # back-projected pixel centres re-project onto themselves
    assert np.allclose(g.colors.numpy(), v.image[px[:, 1], px[:, 0]], atol=1e-6)
    assert torch.all(g.fg == 1)
    # scales from the neighbour distance: about the pixel footprint at the surface
    footprint = np.median(z) / v.camera.fx
    assert 0.5 * footprint < float(g.scales[:, 0].median()) < 3 * footprint
    # budget respected; background pixels (depth but no mask) get fg = 0 and 30% of the budget when there is
    # enough foreground to fill the rest
    v2 = views[1]
    v2.depth[v2.depth == 0] = 5.0
    n_fg2 = int((v2.mask > 0.5).sum())
    budget = int(n_fg2 / 0.7) - 2
    g2 = init_from_depth([v2], budget=budget, rng=np.random.default_rng(0))
    assert len(g2) == budget
    assert int((g2.fg == 0).sum()) == budget - int(round(0.7 * budget))


def test_holdout_every_tenth_and_extent():
    idx = list(range(25))
    train, held, hi = split_holdout(idx, 10)
    assert hi == [0, 10, 20] and held == [0, 10, 20] and len(train) == 22
    cams = orbit_cameras(8, 16, distance=2.0, target=(1.0, 2.0, 3.0))
    p, ok = look_at_point(cams)
    assert ok and np.allclose(p, [1, 2, 3], atol=1e-6)
    _, r = camera_extent(cams)
    assert abs(r - 1.1 * 2.0 * np.cos(np.deg2rad(20))) < 1e-6
