"""Least-squares colour solve (drops_core.canonical.colors) on a synthetic grid: known colours are recovered."""

import numpy as np
import torch

from drops_core.cameras import Camera, look_at
from drops_core.canonical.colors import _groups, solve_colors
from drops_core.canonical.refine import GridModel, render_model

S = 16


def _setup(seed=0):
    """A 16×16 grid of a plane at depth 2 seen by its own camera; three pre-scan cameras looking at it at
    slightly different angles; random known colours."""
    grid_cam = Camera(20.0, 20.0, (S - 1) / 2, (S - 1) / 2, look_at([0, 0, 2.0], [0, 0, 0], up=(0, 1, 0)), S, S)
    depth = np.full((1, S, S), 2.0, np.float32)
    mask = np.ones((1, S, S), bool)
    mask[0, :2] = False  # some non-grid pixels
    rng = np.random.default_rng(seed)
    truth = rng.uniform(0.1, 0.9, (1, S, S, 3)).astype(np.float32)
    views = [
        Camera(22.0, 22.0, (S - 1) / 2, (S - 1) / 2, look_at([x, y, 2.2], [0, 0, 0], up=(0, 1, 0)), S, S)
        for x, y in [(0.0, 0.0), (0.15, 0.0), (0.0, -0.15)]
    ]
    return grid_cam, depth, mask, truth, views


def test_solve_recovers_known_colours():
    torch.manual_seed(0)
    grid_cam, depth, mask, truth, views = _setup()
    bg = np.ones(3, np.float32)
    with torch.no_grad():
        images = render_model(GridModel(depth, truth, mask, [grid_cam]), views, bg).numpy()
    model = GridModel(depth, np.full_like(truth, 0.5), mask, [grid_cam])
    with torch.no_grad():
        err0 = float((render_model(model, views, bg) - torch.from_numpy(images)).abs().mean())
    info = solve_colors(model, views, images, bg, iterations=100)  # white-noise colours: badly conditioned
    with torch.no_grad():
        err1 = float((render_model(model, views, bg) - torch.from_numpy(images)).abs().mean())
        c = model.colors()[0].numpy()
    m = mask[0]
    inner = np.zeros_like(m)
    inner[4:-2, 2:-2] = True  # well inside every view
    assert info["iterations"] > 0 and info["residual_first_last"][1] < 0.1 * info["residual_first_last"][0]
    assert err1 < 0.05 * err0
    e = np.abs(c[inner & m] - truth[0][inner & m])  # the colours themselves, not just the images
    assert e.mean() < 0.03 and e.max() < 0.08  # (start: mean 0.2)
    untouched = model.color[0][~torch.from_numpy(m)].detach().numpy()
    np.testing.assert_array_equal(untouched, 0.5)  # non-grid pixels untouched


def test_solve_weights_and_unseen_gaussians():
    """Zero-weight pixels do not pull the colours; a Gaussian that no view sees keeps its colour."""
    grid_cam, depth, mask, _, views = _setup(1)
    yy, xx = np.meshgrid(np.linspace(0, 1, S), np.linspace(0, 1, S), indexing="ij")
    truth = np.stack([0.2 + 0.6 * xx, 0.8 - 0.6 * yy, 0.3 + 0.3 * xx * yy], -1)[None].astype(np.float32)  # smooth
    bg = np.zeros(3, np.float32)
    with torch.no_grad():
        images = render_model(GridModel(depth, truth, mask, [grid_cam]), views[:1], bg).numpy()
    w = np.zeros((1, S, S), np.float32)
    w[0, :, : S // 2] = 1  # only the left half of the image counts
    images_bad = images.copy()
    images_bad[0, :, S // 2 :] = 1.0  # garbage where the weight is 0
    model = GridModel(depth, np.full_like(truth, 0.5), mask, [grid_cam])
    solve_colors(model, views[:1], images_bad, bg, weights=w, iterations=40)
    with torch.no_grad():
        c = model.colors()[0].numpy()
    left = np.zeros((S, S), bool)
    left[4:-2, 2 : S // 2 - 3] = True
    assert np.abs(c[left] - truth[0][left]).mean() < 0.03
    right = np.zeros((S, S), bool)
    right[4:-2, S // 2 + 3 :] = True
    assert np.abs(c[right] - 1.0).min() > 0.05  # not pulled to the garbage value

    # a camera that sees only part of the grid: the rest stays at its start colour
    side = Camera(60.0, 60.0, (S - 1) / 2, (S - 1) / 2, look_at([0.6, 0, 2.0], [0.6, 0, 0], up=(0, 1, 0)), S, S)
    with torch.no_grad():
        img = render_model(GridModel(depth, truth, mask, [grid_cam]), [side], bg).numpy()
    model = GridModel(depth, np.full_like(truth, 0.5), mask, [grid_cam])
    solve_colors(model, [side], img, bg, iterations=10)
    with torch.no_grad():
        c = model.colors()[0].numpy()
    assert np.all(c[2:, :3] == 0.5)  # x ≈ −0.7 m: outside the side view


def test_keep_sets_assign_views_round_robin():
    """View r is rendered with set r mod S: targets made that way are fitted exactly by the true colours."""
    assert _groups(5, 2, 8) == [(0, [0, 2, 4]), (1, [1, 3])]
    assert _groups(5, 1, 2) == [(0, [0, 1]), (0, [2, 3]), (0, [4])]
    grid_cam, depth, mask, _, views = _setup(2)
    yy, xx = np.meshgrid(np.linspace(0, 1, S), np.linspace(0, 1, S), indexing="ij")
    truth = np.stack([0.2 + 0.6 * yy, 0.3 + 0.5 * xx, 0.7 - 0.4 * xx * yy], -1)[None].astype(np.float32)
    bg = np.ones(3, np.float32)
    keep = torch.ones(2, 1, S, S, dtype=torch.bool)
    keep[1, 0, :, S // 2 :] = False  # set 1: the left half only
    ref = GridModel(depth, truth, mask, [grid_cam])
    with torch.no_grad():
        images = np.stack([render_model(ref, [v], bg, keep[r % 2])[0].numpy() for r, v in enumerate(views)])
    model = GridModel(depth, np.full_like(truth, 0.5), mask, [grid_cam])
    info = solve_colors(model, views, images, bg, keep_sets=keep, iterations=60)
    assert info["residual_first_last"][1] < 0.1 * info["residual_first_last"][0]
    with torch.no_grad():
        c = model.colors()[0].numpy()
    inner = np.zeros((S, S), bool)
    inner[4:-2, 2:-2] = True
    assert np.abs(c[inner] - truth[0][inner]).mean() < 0.03
