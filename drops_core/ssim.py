"""Differentiable SSIM (3DGS / skimage definition): the one used by every fit (pre-scan 3DGS, canonical refine,
motion).

Gaussian window 11x11, sigma 1.5, C1 = (0.01 L)^2, C2 = (0.03 L)^2 with data range L,
population (biased) local statistics.  ``padding="zeros"`` is 3DGS's zero-padded map (same
size as the input); ``padding="valid"`` keeps only the windows fully inside the image, whose
mean equals ``skimage.metrics.structural_similarity(gaussian_weights=True, sigma=1.5,
use_sample_covariance=False, data_range=L)`` (skimage crops 5 px each side).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor


def gaussian_kernel1d(size: int = 11, sigma: float = 1.5, device=None, dtype=torch.float32) -> Tensor:
    """[size] normalised 1D Gaussian; the 2D window is its outer product (separable)."""
    x = torch.arange(size, device=device, dtype=dtype) - (size - 1) / 2
    g = torch.exp(-(x**2) / (2 * sigma**2))
    return g / g.sum()


def gaussian_window(size: int = 11, sigma: float = 1.5, device=None, dtype=torch.float32) -> Tensor:
    """[size, size] normalised Gaussian window."""
    g = gaussian_kernel1d(size, sigma, device, dtype)
    return g[:, None] * g[None, :]


def _blur(z: Tensor, g: Tensor, pad: int) -> Tensor:
    """Separable Gaussian filter of [B, K, H, W] (zero padding ``pad``, or valid windows when 0)."""
    k = z.shape[1]
    z = F.conv2d(z, g.view(1, 1, 1, -1).expand(k, 1, 1, -1), padding=(0, pad), groups=k)
    return F.conv2d(z, g.view(1, 1, -1, 1).expand(k, 1, -1, 1), padding=(pad, 0), groups=k)


def ssim_map(
    img1: Tensor,
    img2: Tensor,
    window_size: int = 11,
    sigma: float = 1.5,
    data_range: float = 1.0,
    padding: str = "zeros",
) -> Tensor:
    """Per-pixel SSIM of images [H,W,C] (or [B,C,H,W]) -> [H',W',C] (or [B,C,H',W'])."""
    if padding not in ("zeros", "valid"):
        raise ValueError(f"padding must be 'zeros' or 'valid', got {padding!r}")
    hwc = img1.dim() == 3
    x = img1.permute(2, 0, 1)[None] if hwc else img1  # [B, C, H, W]
    y = img2.permute(2, 0, 1)[None] if hwc else img2
    C = x.shape[1]
    g = gaussian_kernel1d(window_size, sigma, x.device, x.dtype)
    pad = window_size // 2 if padding == "zeros" else 0
    stats = _blur(torch.cat([x, y, x * x, y * y, x * y], 1), g, pad)  # one pass over all five moments
    mu1, mu2, e11, e22, e12 = stats.split(C, 1)
    s11, s22, s12 = e11 - mu1 * mu1, e22 - mu2 * mu2, e12 - mu1 * mu2
    c1, c2 = (0.01 * data_range) ** 2, (0.03 * data_range) ** 2
    s = ((2 * mu1 * mu2 + c1) * (2 * s12 + c2)) / ((mu1 * mu1 + mu2 * mu2 + c1) * (s11 + s22 + c2))
    return s[0].permute(1, 2, 0) if hwc else s


def ssim(img1: Tensor, img2: Tensor, mask: Tensor | None = None, **kw) -> Tensor:
    """Mean SSIM of [H,W,C] images or [B,C,H,W] batches (scalar); ``mask`` [H,W] (for [H,W,C] input) averages the
    map over the mask only (with ``padding="zeros"``)."""
    s = ssim_map(img1, img2, **kw)  # [H', W', C]
    if mask is None:
        return s.mean()
    m = mask.to(s.dtype)[..., None].expand_as(s)
    return (s * m).sum() / m.sum().clamp(min=1.0)
