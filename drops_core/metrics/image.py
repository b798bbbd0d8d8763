"""Image-quality metrics on float images in [0, 1] (data range 1), ``[H, W, C]`` numpy arrays or tensors.

Definitions (all computed in float64):

* ``psnr(a, b) = 10 log10(1 / MSE)``, MSE over all pixels × channels (= ``skimage.metrics.peak_signal_noise_ratio``
  with ``data_range=1``); ``inf`` when the images are identical.
* ``masked_psnr(a, b, mask)``: the same with MSE over the mask pixels × channels only; ``nan`` for an empty mask.
* ``ssim_map(a, b)``: the SSIM map of Wang et al. 2004 with skimage's Gaussian window (σ = 1.5, truncated at 3.5σ,
  i.e. an 11×11 window), population (not sample) covariances, C1 = (0.01)², C2 = (0.03)², per channel. It is defined
  on the *valid* region only: the image cropped by the window radius (5 px) on every side, exactly the region
  skimage averages (``[H-10, W-10, C]``), so border padding never enters.
* ``ssim(a, b)``: the mean of ``ssim_map`` over the valid region × channels (= ``structural_similarity(...,
  gaussian_weights=True, sigma=1.5, use_sample_covariance=False, data_range=1, channel_axis=-1)``).
* ``masked_ssim(a, b, mask)``: the mean of ``ssim_map`` over the mask pixels inside the valid region × channels
  (the full-image SSIM map, *then* masked: windows straddling the mask edge see the background too).
"""

from __future__ import annotations

import math

import numpy as np
import torch

SSIM_SIGMA = 1.5
SSIM_TRUNCATE = 3.5
SSIM_RADIUS = int(SSIM_TRUNCATE * SSIM_SIGMA + 0.5)  # 5 → 11×11 window, as scipy.ndimage.gaussian_filter
SSIM_K1, SSIM_K2 = 0.01, 0.03


def _t(x) -> torch.Tensor:
    """[H, W] or [H, W, C] → float64 tensor [H, W, C]."""
    t = torch.as_tensor(np.asarray(x) if not isinstance(x, torch.Tensor) else x).detach().to(torch.float64)
    return t[..., None] if t.dim() == 2 else t


def _m(mask) -> torch.Tensor:
    """[H, W] (or [H, W, 1]) → bool tensor [H, W]."""
    m = torch.as_tensor(np.asarray(mask) if not isinstance(mask, torch.Tensor) else mask).detach()
    if m.dim() == 3:
        m = m[..., 0]
    return m.to(torch.bool)


def _psnr_from_mse(mse: float) -> float:
    if math.isnan(mse):
        return float("nan")
    return float("inf") if mse == 0 else float(10.0 * math.log10(1.0 / mse))


def psnr(pred, gt) -> float:
    """PSNR in dB of ``pred`` against ``gt`` ([H, W, C] in [0, 1])."""
    a, b = _t(pred), _t(gt)
    return _psnr_from_mse(float(((a - b) ** 2).mean()))


def masked_psnr(pred, gt, mask) -> float:
    """PSNR in dB with the MSE over the ``mask`` pixels ([H, W] bool) × channels."""
    a, b, m = _t(pred), _t(gt), _m(mask)
    n = int(m.sum())
    if n == 0:
        return float("nan")
    se = ((a - b) ** 2)[m]  # [n, C]
    return _psnr_from_mse(float(se.mean()))


def _filt(x: np.ndarray) -> np.ndarray:
    """Gaussian filter over the two image axes of [H, W, C] (scipy's, as skimage uses), then the valid region."""
    from scipy.ndimage import gaussian_filter

    r = SSIM_RADIUS
    return gaussian_filter(x, sigma=(SSIM_SIGMA, SSIM_SIGMA, 0), truncate=SSIM_TRUNCATE)[r:-r, r:-r]


def ssim_map(pred, gt) -> np.ndarray:
    """SSIM map over the valid region, [H-10, W-10, C] float64 numpy (see the module docstring)."""
    a, b = _t(pred).cpu().numpy(), _t(gt).cpu().numpy()
    H, W, C = a.shape
    if H <= 2 * SSIM_RADIUS or W <= 2 * SSIM_RADIUS:
        raise ValueError(f"SSIM needs images larger than {2 * SSIM_RADIUS + 1} px per side, got {H}x{W}")
    ux, uy = _filt(a), _filt(b)
    vx = _filt(a * a) - ux * ux
    vy = _filt(b * b) - uy * uy
    vxy = _filt(a * b) - ux * uy
    c1, c2 = SSIM_K1 ** 2, SSIM_K2 ** 2
    return ((2 * ux * uy + c1) * (2 * vxy + c2)) / ((ux * ux + uy * uy + c1) * (vx + vy + c2))


def ssim(pred, gt) -> float:
    """Mean SSIM (skimage-equivalent, see the module docstring)."""
    return float(ssim_map(pred, gt).mean())


def masked_ssim(pred, gt, mask, smap=None) -> float:
    """Mean of the SSIM map over the mask pixels inside the valid region × channels; ``nan`` if none.
    ``smap``: a precomputed ``ssim_map(pred, gt)`` to reuse."""
    s = ssim_map(pred, gt) if smap is None else smap
    r = SSIM_RADIUS
    m = _m(mask).cpu().numpy()[r:-r, r:-r]
    if int(m.sum()) == 0:
        return float("nan")
    return float(s[m].mean())
