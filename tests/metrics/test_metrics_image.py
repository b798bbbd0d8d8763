"""PSNR / SSIM (and masked variants) against scikit-image and hand-computed toys; the SSIM's two arithmetics (the
evaluate stage's scipy one, the fits' differentiable torch one) agree."""

from __future__ import annotations

import math

import numpy as np
import pytest
from skimage.metrics import peak_signal_noise_ratio, structural_similarity

from drops_core.metrics.image import PSNR_MSE_FLOOR, SSIM_RADIUS, masked_psnr, masked_ssim, psnr, ssim, ssim_map


@pytest.fixture
def pair():
    rng = np.random.default_rng(0)
    gt = rng.random((37, 41, 3))
    pred = np.clip(gt + 0.1 * rng.standard_normal(gt.shape), 0, 1)
    return pred, gt


EVAL = {"padding": "valid", "arithmetic": "scipy"}  # the evaluate stage's SSIM (skimage's arithmetic)


def _sk_ssim(pred, gt, full=False):
    return structural_similarity(
        gt,
        pred,
        gaussian_weights=True,
        sigma=1.5,
        use_sample_covariance=False,
        data_range=1.0,
        channel_axis=-1,
        full=full,
    )


def test_psnr_matches_skimage(pair):
    pred, gt = pair
    assert psnr(pred, gt) == pytest.approx(peak_signal_noise_ratio(gt, pred, data_range=1.0), abs=1e-9)


def test_psnr_hand_computed():
    gt = np.zeros((4, 4, 3))
    pred = np.full((4, 4, 3), 0.1)  # MSE = 0.01 → 20 dB
    assert psnr(pred, gt) == pytest.approx(20.0)
    assert psnr(gt, gt) == math.inf


def test_masked_psnr_uses_only_mask_pixels():
    gt = np.zeros((4, 4, 3))
    pred = np.zeros((4, 4, 3))
    pred[:2] = 0.1  # error only in the top half
    pred[2:] = 0.5
    mask = np.zeros((4, 4), bool)
    mask[:2] = True
    assert masked_psnr(pred, gt, mask) == pytest.approx(20.0)
    # all-ones mask = plain PSNR; empty mask = nan
    assert masked_psnr(pred, gt, np.ones((4, 4), bool)) == pytest.approx(psnr(pred, gt))
    assert math.isnan(masked_psnr(pred, gt, np.zeros((4, 4), bool)))


def test_masked_psnr_matches_skimage_on_mask_pixels(pair):
    pred, gt = pair
    mask = np.zeros(gt.shape[:2], bool)
    mask[5:20, 8:30] = True
    ref = peak_signal_noise_ratio(gt[mask], pred[mask], data_range=1.0)
    assert masked_psnr(pred, gt, mask) == pytest.approx(ref, abs=1e-9)


def test_psnr_arithmetic_variants_are_the_stages_formulas_bit_for_bit(pair):
    """The one PSNR reproduces the pre-scan and canonical stages' float64 arithmetic exactly (their numbers in
    metrics.json must not move), and the variants agree to rounding."""
    pred, gt = pair
    mask = np.zeros(gt.shape[:2], bool)
    mask[3:30, 2:25] = True
    d = (pred.astype(np.float64) - gt.astype(np.float64)) ** 2
    prescan = -10.0 * np.log10(max(float(d[mask].mean()), 1e-12))
    canonical = float(10 * np.log10(1.0 / max(float(np.mean((pred[mask] - gt[mask]) ** 2)), 1e-12)))
    assert psnr(pred, gt, mask, arithmetic="numpy", mse_floor=PSNR_MSE_FLOOR, negated_log=True) == prescan
    assert psnr(pred, gt, mask, arithmetic="numpy", mse_floor=PSNR_MSE_FLOOR) == canonical
    assert psnr(pred, gt, mask) == pytest.approx(canonical, abs=1e-9) == masked_psnr(pred, gt, mask)
    # the floor: identical images give 120 dB instead of inf; an empty mask stays nan
    assert psnr(gt, gt, arithmetic="numpy", mse_floor=PSNR_MSE_FLOOR) == pytest.approx(120.0)
    assert math.isnan(psnr(pred, gt, np.zeros_like(mask), arithmetic="numpy", mse_floor=PSNR_MSE_FLOOR))
    with pytest.raises(ValueError, match="arithmetic"):
        psnr(pred, gt, arithmetic="float32")


def test_ssim_matches_skimage(pair):
    pred, gt = pair
    assert ssim(pred, gt, **EVAL) == pytest.approx(_sk_ssim(pred, gt), abs=1e-9)
    g = gt[..., 0]  # single channel
    assert ssim(pred[..., 0], g, **EVAL) == pytest.approx(
        structural_similarity(
            g, pred[..., 0], gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1.0
        ),
        abs=1e-9,
    )


def test_ssim_map_is_skimage_map_cropped(pair):
    pred, gt = pair
    _, S = _sk_ssim(pred, gt, full=True)
    r = SSIM_RADIUS
    np.testing.assert_allclose(ssim_map(pred, gt, **EVAL), S[r:-r, r:-r], atol=1e-9)


def test_masked_ssim_is_mean_of_map_over_mask(pair):
    pred, gt = pair
    _, S = _sk_ssim(pred, gt, full=True)
    mask = np.zeros(gt.shape[:2], bool)
    mask[10:25, 3:35] = True
    r = SSIM_RADIUS
    valid = np.zeros_like(mask)
    valid[r:-r, r:-r] = True
    assert masked_ssim(pred, gt, mask) == pytest.approx(S[mask & valid].mean(), abs=1e-9)
    assert masked_ssim(pred, gt, np.ones_like(mask)) == pytest.approx(ssim(pred, gt, **EVAL), abs=1e-12)


def test_ssim_toys():
    x = np.random.default_rng(1).random((16, 16, 3))
    assert ssim(x, x, **EVAL) == pytest.approx(1.0)
    # constant images a, b: SSIM = (2ab + C1) / (a² + b² + C1) (variances 0 → contrast term 1)
    a, b, c1 = 0.2, 0.6, 0.01**2
    assert ssim(np.full((16, 16), a), np.full((16, 16), b), **EVAL) == pytest.approx(
        (2 * a * b + c1) / (a * a + b * b + c1)
    )
    with pytest.raises(ValueError):
        ssim(np.zeros((8, 8)), np.zeros((8, 8)), **EVAL)


def test_accepts_torch_tensors(pair):
    torch = pytest.importorskip("torch")
    pred, gt = pair
    assert psnr(torch.from_numpy(pred).float(), torch.from_numpy(gt).float()) == pytest.approx(psnr(pred, gt), abs=1e-4)


def test_ssim_arithmetics_agree(pair):
    """The fits' differentiable SSIM (torch, valid windows) and the evaluate stage's (scipy) are one definition."""
    torch = pytest.importorskip("torch")
    pred, gt = pair
    ours = ssim(torch.from_numpy(pred), torch.from_numpy(gt), padding="valid")
    assert float(ours) == pytest.approx(ssim(pred, gt, **EVAL), abs=1e-12)
    with pytest.raises(ValueError, match="valid"):
        ssim_map(pred, gt, arithmetic="scipy")
