"""Depth providers: SGBM on a synthetic rectified pair of a textured plane at known depth, the LR check, the
median-depth rule, and the FoundationStereo adapter's error without a checkpoint."""

import cv2
import numpy as np
import pytest
import torch

from drops_core.canonical.stereo import foundationstereo_depth, lr_consistent, median_depth, sgbm_depth
from drops_core.errors import MissingCheckpointError


def _texture(h, w, seed=0):
    rng = np.random.default_rng(seed)
    t = cv2.GaussianBlur(rng.random((h, w)).astype(np.float32), (0, 0), 1.0)
    t = (t - t.min()) / (t.max() - t.min())
    return np.repeat(t[..., None], 3, -1)


@pytest.mark.parametrize("z", [1.3, 2.0])
def test_sgbm_plane_depth(z):
    h, w, f, B = 96, 128, 120.0, 0.15
    d = f * B / z  # 13.85 / 9.0 px: non-integer disparities
    left = _texture(h, w)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    right = cv2.remap(left, xs + np.float32(d), ys, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    right = np.clip(right, 0, 1)  # u_right = u_left − d  (right camera moved +x)
    mask = np.zeros((h, w), bool)
    mask[8:-8, 24:-8] = True
    depth, info = sgbm_depth(left, right, f, B, (0.8 * z, 1.25 * z), mask, block=5)
    assert info["valid_fraction"] > 0.8
    assert (depth[mask] > 0).all() and (depth[~mask] == 0).all()
    # SGBM sub-pixel interpolation locks towards integer disparities (≤ ~0.2 px here): ~1 % of z
    assert abs(np.median(depth[mask]) - z) < 0.015 * z
    assert np.quantile(np.abs(depth[mask] - z), 0.9) < 0.03 * z


def test_lr_consistency():
    dl = np.full((2, 10), 2.0, np.float32)
    dr = np.full((2, 10), 2.0, np.float32)
    dr[0, 3] = 5.0  # disagrees for left pixel x = 5
    ok = lr_consistent(dl, dr, 1.0)
    assert not ok[0, 5] and ok[1, 5] and not ok[:, :2].any()  # x − d < 0 has no right pixel


def test_median_depth_rule():
    w = torch.tensor([[0.1, 0.3, 0.5, 0.1]])  # alpha 1: cumulative 0.1, 0.4, 0.9 → slab 2
    zs = w * torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    assert float(median_depth(w, zs, torch.tensor([1.0]))[0]) == pytest.approx(3.0)


def test_foundationstereo_needs_checkpoint(tmp_path):
    img = np.zeros((8, 8, 3), np.float32)
    with pytest.raises(MissingCheckpointError, match="virtual_stereo.checkpoint"):
        foundationstereo_depth(img, img, 10.0, 0.1, None)
    with pytest.raises(MissingCheckpointError, match="not found"):
        foundationstereo_depth(img, img, 10.0, 0.1, tmp_path / "model_best_bp2.pth")


def _sphere_gaussians(n=600, radius=0.3):
    from drops_core.gaussians import GaussianSet

    g = torch.Generator().manual_seed(0)
    means = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1) * radius
    quats = torch.zeros(n, 4)
    quats[:, 0] = 1
    return GaussianSet(
        means, quats, torch.full((n, 3), 0.03), torch.full((n,), 0.9), torch.rand(n, 3, generator=g), torch.ones(n)
    )


def test_sgbm_provider_agrees_with_rendered_depth():
    """The registry's sgbm provider renders the right view itself; its depth matches the Gaussians' own depth."""
    from drops_core.canonical.views import build_virtual_views
    from drops_core.pipeline.config import stage_config

    gs = _sphere_gaussians()
    views = {
        p: build_virtual_views(gs, stage_config("virtual_stereo", provider=p, num_views=2, resolution=64))
        for p in ("render", "sgbm")
    }
    assert views["render"].info["valid_fraction"] == [1.0, 1.0]
    assert all(0.3 < v <= 1.0 for v in views["sgbm"].info["valid_fraction"])  # LR-consistent disparities
    both = views["render"].masks & views["sgbm"].masks
    assert both.sum() > 0.5 * views["render"].masks.sum()
    rel = np.abs(views["sgbm"].depths[both] / views["render"].depths[both] - 1)
    assert np.median(rel) < 0.05
