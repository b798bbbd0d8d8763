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
    d = f * B / z                                          # 13.85 / 9.0 px: non-integer disparities
    left = _texture(h, w)
    xs, ys = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
    right = cv2.remap(left, xs + np.float32(d), ys, cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
    right = np.clip(right, 0, 1)                           # u_right = u_left − d  (right camera moved +x)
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
    dr[0, 3] = 5.0                                          # disagrees for left pixel x = 5
    ok = lr_consistent(dl, dr, 1.0)
    assert not ok[0, 5] and ok[1, 5] and not ok[:, :2].any()   # x − d < 0 has no right pixel


def test_median_depth_rule():
    w = torch.tensor([[0.1, 0.3, 0.5, 0.1]])               # alpha 1: cumulative 0.1, 0.4, 0.9 → slab 2
    zs = w * torch.tensor([[1.0, 2.0, 3.0, 4.0]])
    assert float(median_depth(w, zs, torch.tensor([1.0]))[0]) == pytest.approx(3.0)


def test_foundationstereo_needs_checkpoint(tmp_path):
    img = np.zeros((8, 8, 3), np.float32)
    with pytest.raises(MissingCheckpointError, match="virtual_stereo.checkpoint"):
        foundationstereo_depth(img, img, 10.0, 0.1, None)
    with pytest.raises(MissingCheckpointError, match="not found"):
        foundationstereo_depth(img, img, 10.0, 0.1, tmp_path / "model_best_bp2.pth")
