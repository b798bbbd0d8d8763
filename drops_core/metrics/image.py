"""Image-quality metrics on float images in [0, 1] (data range 1), ``[H, W, C]`` numpy arrays or tensors.

Definitions (all computed in float64):

* ``psnr(a, b) = 10 log10(1 / MSE)``, MSE over all pixels × channels (= ``skimage.metrics.peak_signal_noise_ratio``
  with ``data_range=1``); ``inf`` when the images are identical. ``psnr(a, b, mask)`` / ``masked_psnr(a, b, mask)``:
  the same with MSE over the mask pixels × channels only; ``nan`` for an empty mask. This is drops' one PSNR: the
  pre-scan and canonical stages call it too, with keyword arguments that reproduce their float64 arithmetic bit for
  bit (numpy summation and ``np.log10``, an MSE floor, −10 log10(MSE)); see :func:`psnr`.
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
PSNR_MSE_FLOOR = 1e-12  # the pre-scan and canonical PSNRs clamp the MSE to this (at most 120 dB)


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


def _mse_torch(pred, gt, mask) -> float | None:
    """float64 MSE by torch's summation (over the ``mask`` pixels × channels if given); None for an empty mask."""
    a, b = _t(pred), _t(gt)
    if mask is None:
        return float(((a - b) ** 2).mean())
    m = _m(mask)
    if int(m.sum()) == 0:
        return None
    return float(((a - b) ** 2)[m].mean())  # [n, C]


def _mse_numpy(pred, gt, mask) -> float | None:
    """float64 MSE by numpy's summation (over the ``mask`` pixels × channels if given); None for an empty mask."""
    a, b = np.asarray(pred, np.float64), np.asarray(gt, np.float64)
    if mask is None:
        return float(((a - b) ** 2).mean())
    m = np.asarray(mask, bool)
    if not m.any():
        return None
    return float(((a - b) ** 2)[m].mean())  # [n, C]


def psnr(
    pred, gt, mask=None, *, arithmetic: str = "torch", mse_floor: float | None = None, negated_log: bool = False
) -> float:
    """PSNR in dB of ``pred`` against ``gt`` ([H, W, C] in [0, 1], numpy or torch), with the MSE over the ``mask``
    pixels ([H, W] bool) × channels if given: ``nan`` for an empty mask, ``inf`` for identical images.

    The keyword arguments change the float64 arithmetic only (the last bits), so that each stage's published
    numbers stay what they were: ``arithmetic`` "torch" (torch summation, ``math.log10``; the evaluate stage) or
    "numpy" (numpy summation, ``np.log10``; prescan_3dgs, canonical_refine); ``mse_floor``: the MSE is clamped to at
    least this (``PSNR_MSE_FLOOR`` there, so identical images give 120 dB); ``negated_log``: −10 log10(MSE) instead
    of 10 log10(1 / MSE) (prescan_3dgs)."""
    if arithmetic not in ("torch", "numpy"):
        raise ValueError(f"psnr: arithmetic must be 'torch' or 'numpy', got {arithmetic!r}")
    mse = (_mse_numpy if arithmetic == "numpy" else _mse_torch)(pred, gt, mask)
    if mse is None:
        return float("nan")
    if mse_floor is not None:
        mse = max(mse, mse_floor)
    if math.isnan(mse):
        return float("nan")
    if mse == 0:
        return float("inf")
    log10 = np.log10 if arithmetic == "numpy" else math.log10
    return float(-10.0 * log10(mse) if negated_log else 10.0 * log10(1.0 / mse))


def masked_psnr(pred, gt, mask) -> float:
    """PSNR in dB with the MSE over the ``mask`` pixels ([H, W] bool) × channels: :func:`psnr` with a mask."""
    return psnr(pred, gt, mask)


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
    c1, c2 = SSIM_K1**2, SSIM_K2**2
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
