"""Issue 28: the extraction's multi-view depth consistency check (drops_core.mesh.extract.consistent_depths) — a
rendered depth that no other view confirms (an alpha-blended depth mixing in what lies behind the front surface)
is not fused, so it cannot carve the inside of the object."""

from __future__ import annotations

import numpy as np
import torch

from drops_core.mesh import extract as ex
from tests.helpers.toy_dynamic import toy_model


def _toy_renders(views=12, size=48):
    g = ex.foreground(toy_model().canonical, 0.5)
    means = g.means.numpy().astype(np.float64)
    cams = ex.fusion_cameras(means.mean(0), float(np.linalg.norm(np.ptp(means, 0))) / 2 + 0.15, views, size)
    with torch.no_grad():
        return ex.render_depths(g, cams, "auto"), cams


def test_a_depth_no_other_view_confirms_is_dropped_and_carves_nothing():
    renders, cams = _toy_renders()
    tol = 0.02
    kept = ex.consistent_depths(renders, cams, tol, min_views=2)
    on = [a >= 0.5 for _, a in renders]
    dropped = np.mean([np.isnan(d[o]).mean() for (d, _), o in zip(kept, on)])
    assert dropped < 0.3  # the toy's surface: most depths confirmed (not all at its blurred rim)
    assert all(np.array_equal(a, b) for (_, a), (_, b) in zip(kept, renders))  # alpha untouched
    bad = [(d.copy(), a) for d, a in renders]
    d0, a0 = bad[0]
    patch = np.zeros_like(on[0])
    c = d0.shape[0] // 2
    patch[c - 4 : c + 4, c - 4 : c + 4] = True
    d0[patch] += 0.25  # "seen through": 25 cm behind the front surface, inside the toy sphere
    kept = ex.consistent_depths(bad, cams, tol, min_views=2)
    assert np.isnan(kept[0][0][patch]).all()
    assert ex.consistent_depths(bad, cams, tol, min_views=0) is bad  # 0: every depth kept
    points, voxel = ex.grid_points(np.full(3, -0.5), np.full(3, 0.5), 24)
    raw, _ = ex.fuse_tsdf(points, bad, cams, 3 * voxel)
    fused, _ = ex.fuse_tsdf(points, kept, cams, 3 * voxel)
    r = np.linalg.norm(points, axis=-1)
    inside = r < 0.2  # well inside the toy's surface (centres on a 0.3 m sphere)
    assert (fused[inside] < 0).all()
    assert (raw[inside] > 0).any()  # without the check the bad view carves the inside
