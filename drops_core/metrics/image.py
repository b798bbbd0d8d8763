"""Image-quality metrics on float images in [0, 1] (data range 1): drops' one PSNR and one SSIM, for the stages'
figures and the fits' photometric loss alike.

PSNR (on ``[H, W, C]`` numpy arrays or tensors, computed in float64):

* ``psnr(a, b) = 10 log10(1 / MSE)``, MSE over all pixels × channels (= ``skimage.metrics.peak_signal_noise_ratio``
  with ``data_range=1``); ``inf`` when the images are identical. ``psnr(a, b, mask)`` / ``masked_psnr(a, b, mask)``:
  the same with MSE over the mask pixels × channels only; ``nan`` for an empty mask. The evaluate stage calls it as
  is; the pre-scan and canonical stages call it with keyword arguments that reproduce their float64 arithmetic bit
  for bit (numpy summation and ``np.log10``, an MSE floor, −10 log10(MSE)); see :func:`psnr`.

SSIM (Wang et al. 2004, the 3DGS / skimage variant): Gaussian window 11×11 with σ = 1.5 (skimage's: truncated at
3.5σ), C1 = (0.01 L)², C2 = (0.03 L)² with data range L, population (not sample) covariances, per channel.
``padding="zeros"`` is 3DGS's zero-padded map (same size as the input); ``padding="valid"`` keeps only the windows
fully inside the image (the image cropped by the window radius, 5 px, on every side: ``[H-10, W-10, C]``), whose
mean equals ``skimage.metrics.structural_similarity(gaussian_weights=True, sigma=1.5, use_sample_covariance=False,
data_range=L, channel_axis=-1)``. Two arithmetics of that one definition (one formula, :func:`_ssim_from_moments`),
chosen with ``arithmetic``; they agree to ~1e-15 and each caller keeps the bits it always had:

* ``"torch"`` (the default): differentiable, on the input's device and dtype, a separable ``conv2d``; [H, W, C]
  images or [B, C, H, W] batches; the fits' loss (pre-scan 3DGS, canonical refine, motion).
* ``"scipy"``: float64 numpy, ``scipy.ndimage.gaussian_filter`` as skimage uses it, ``padding="valid"`` only;
  [H, W] or [H, W, C] images (numpy or torch); the evaluate stage's ``ssim_full`` (the map's mean) and ``ssim``
  (:func:`masked_ssim`: the full-image map, *then* averaged over the mask pixels inside the valid region, so
  windows straddling the mask edge see the background too).
"""

from __future__ import annotations

import math

import numpy as np
import torch
import torch.nn.functional as F
from torch import Tensor

SSIM_SIGMA = 1.5
SSIM_RADIUS = 5  # skimage's window for σ = 1.5: scipy.ndimage.gaussian_filter truncated at 3.5σ, int(3.5σ + 0.5)
SSIM_WINDOW = 2 * SSIM_RADIUS + 1  # 11×11
SSIM_K1, SSIM_K2 = 0.01, 0.03
SSIM_ARITHMETICS = ("torch", "scipy")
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


def masked_psnr(
    pred, gt, mask, *, arithmetic: str = "torch", mse_floor: float | None = None, negated_log: bool = False
) -> float:
    """PSNR in dB with the MSE over the ``mask`` pixels ([H, W] bool) × channels: :func:`psnr` with a mask (and its
    keyword arguments)."""
    return psnr(pred, gt, mask, arithmetic=arithmetic, mse_floor=mse_floor, negated_log=negated_log)


def gaussian_kernel1d(size: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA, device=None, dtype=torch.float32) -> Tensor:
    """[size] normalised 1D Gaussian; the 2D window is its outer product (separable)."""
    x = torch.arange(size, device=device, dtype=dtype) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return g / g.sum()


def gaussian_window(size: int = SSIM_WINDOW, sigma: float = SSIM_SIGMA, device=None, dtype=torch.float32) -> Tensor:
    """[size, size] normalised Gaussian window."""
    g = gaussian_kernel1d(size, sigma, device, dtype)
    return g[:, None] * g[None, :]


def _ssim_from_moments(mu1, mu2, e11, e22, e12, data_range: float):
    """The SSIM of local means ``mu1``, ``mu2`` and local second moments ``e11`` = E[x²], ``e22`` = E[y²],
    ``e12`` = E[xy] (tensors or arrays, elementwise): the one formula both arithmetics evaluate."""
    s11, s22, s12 = e11 - mu1 * mu1, e22 - mu2 * mu2, e12 - mu1 * mu2
    c1, c2 = (SSIM_K1 * data_range) ** 2, (SSIM_K2 * data_range) ** 2
    return ((2 * mu1 * mu2 + c1) * (2 * s12 + c2)) / ((mu1 * mu1 + mu2 * mu2 + c1) * (s11 + s22 + c2))


def _blur(z: Tensor, g: Tensor, pad: int) -> Tensor:
    """Separable Gaussian filter of [B, K, H, W] (zero padding ``pad``, or valid windows when 0)."""
    k = z.shape[1]
    z = F.conv2d(z, g.view(1, 1, 1, -1).expand(k, 1, 1, -1), padding=(0, pad), groups=k)
    return F.conv2d(z, g.view(1, 1, -1, 1).expand(k, 1, -1, 1), padding=(pad, 0), groups=k)


def _ssim_map_torch(img1: Tensor, img2: Tensor, window_size: int, sigma: float, data_range: float, padding: str):
    hwc = img1.dim() == 3
    x = img1.permute(2, 0, 1)[None] if hwc else img1  # [B, C, H, W]
    y = img2.permute(2, 0, 1)[None] if hwc else img2
    C = x.shape[1]
    g = gaussian_kernel1d(window_size, sigma, x.device, x.dtype)
    pad = window_size // 2 if padding == "zeros" else 0
    stats = _blur(torch.cat([x, y, x * x, y * y, x * y], 1), g, pad)  # one pass over all five moments
    s = _ssim_from_moments(*stats.split(C, 1), data_range)
    return s[0].permute(1, 2, 0) if hwc else s


def _ssim_map_scipy(pred, gt, window_size: int, sigma: float, data_range: float) -> np.ndarray:
    from scipy.ndimage import gaussian_filter

    a, b = _t(pred).cpu().numpy(), _t(gt).cpu().numpy()
    H, W, _ = a.shape
    r = window_size // 2
    if H <= 2 * r or W <= 2 * r:
        raise ValueError(f"SSIM needs images larger than {2 * r + 1} px per side, got {H}x{W}")

    def filt(z: np.ndarray) -> np.ndarray:  # over the two image axes (scipy's, as skimage), then the valid region
        return gaussian_filter(z, sigma=(sigma, sigma, 0), radius=(r, r, 0))[r:-r, r:-r]

    return _ssim_from_moments(filt(a), filt(b), filt(a * a), filt(b * b), filt(a * b), data_range)


def ssim_map(
    img1,
    img2,
    window_size: int = SSIM_WINDOW,
    sigma: float = SSIM_SIGMA,
    data_range: float = 1.0,
    padding: str = "zeros",
    arithmetic: str = "torch",
):
    """Per-pixel SSIM. ``arithmetic="torch"``: images [H,W,C] (or [B,C,H,W]) tensors -> [H',W',C] (or
    [B,C,H',W']), differentiable. ``arithmetic="scipy"`` (``padding="valid"`` only): [H,W] or [H,W,C] -> float64
    numpy [H-10, W-10, C]. See the module docstring."""
    if padding not in ("zeros", "valid"):
        raise ValueError(f"padding must be 'zeros' or 'valid', got {padding!r}")
    if arithmetic not in SSIM_ARITHMETICS:
        raise ValueError(f"ssim: arithmetic must be 'torch' or 'scipy', got {arithmetic!r}")
    if arithmetic == "scipy":
        if padding != "valid":
            raise ValueError("ssim: arithmetic='scipy' computes the valid region only (padding='valid')")
        return _ssim_map_scipy(img1, img2, window_size, sigma, data_range)
    return _ssim_map_torch(img1, img2, window_size, sigma, data_range, padding)


def ssim(
    img1,
    img2,
    mask=None,
    *,
    window_size: int = SSIM_WINDOW,
    sigma: float = SSIM_SIGMA,
    data_range: float = 1.0,
    padding: str = "zeros",
    arithmetic: str = "torch",
):
    """Mean SSIM of [H,W,C] images or [B,C,H,W] batches (a scalar tensor; with ``arithmetic="scipy"``,
    ``padding="valid"`` a float); ``mask`` [H,W] (for [H,W,C] input) averages the map over the mask only: with the
    torch arithmetic and ``padding="zeros"``, the whole map (an empty mask gives 0); with the scipy one,
    :func:`masked_ssim`."""
    s = ssim_map(img1, img2, window_size, sigma, data_range, padding, arithmetic)  # [H', W', C]
    if arithmetic == "scipy":
        return float(s.mean()) if mask is None else masked_ssim(img1, img2, mask, s, window_size)
    if mask is None:
        return s.mean()
    m = mask.to(s.dtype)[..., None].expand_as(s)
    return (s * m).sum() / m.sum().clamp(min=1.0)


def masked_ssim(pred, gt, mask, smap=None, window_size: int = SSIM_WINDOW) -> float:
    """Mean of the valid-region SSIM map (scipy arithmetic) over the mask pixels inside the valid region ×
    channels; ``nan`` if none. ``smap``: a precomputed ``ssim_map(pred, gt, padding="valid", arithmetic="scipy")``
    to reuse."""
    s = ssim_map(pred, gt, window_size, padding="valid", arithmetic="scipy") if smap is None else smap
    r = window_size // 2
    m = _m(mask).cpu().numpy()[r:-r, r:-r]
    if int(m.sum()) == 0:
        return float("nan")
    return float(s[m].mean())
