"""Differentiable SSIM (Wang et al. 2004) with the 11×11 Gaussian window (σ = 1.5) used by 3DGS.

Images are [B, C, H, W] in [0, 1]; borders are zero-padded like the 3DGS reference implementation.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

_C1 = 0.01 ** 2
_C2 = 0.03 ** 2


def _kernel1d(size: int, sigma: float, dtype, device) -> torch.Tensor:  # [size]
    x = torch.arange(size, dtype=dtype, device=device) - (size - 1) / 2
    g = torch.exp(-x * x / (2 * sigma * sigma))
    return g / g.sum()


def _blur(x: torch.Tensor, g: torch.Tensor) -> torch.Tensor:
    """Separable Gaussian blur of [B, K, H, W] with zero padding (same result as the 2D 3DGS window)."""
    k, pad = x.shape[1], g.numel() // 2
    x = F.conv2d(x, g.view(1, 1, 1, -1).expand(k, 1, 1, -1), padding=(0, pad), groups=k)
    return F.conv2d(x, g.view(1, 1, -1, 1).expand(k, 1, -1, 1), padding=(pad, 0), groups=k)


def ssim(a: torch.Tensor, b: torch.Tensor, window_size: int = 11, sigma: float = 1.5) -> torch.Tensor:
    """Mean SSIM of two [B, C, H, W] image batches (scalar tensor)."""
    c = a.shape[1]
    g = _kernel1d(window_size, sigma, a.dtype, a.device)
    stats = _blur(torch.cat([a, b, a * a, b * b, a * b], 1), g)  # one pass over all five moments
    mu_a, mu_b, e_aa, e_bb, e_ab = stats.split(c, 1)
    mu_aa, mu_bb, mu_ab = mu_a * mu_a, mu_b * mu_b, mu_a * mu_b
    s_aa, s_bb, s_ab = e_aa - mu_aa, e_bb - mu_bb, e_ab - mu_ab
    num = (2 * mu_ab + _C1) * (2 * s_ab + _C2)
    den = (mu_aa + mu_bb + _C1) * (s_aa + s_bb + _C2)
    return (num / den).mean()
