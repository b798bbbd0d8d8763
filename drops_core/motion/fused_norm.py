"""The Deep Motion Prior block's normalisation in one autograd node: masked BatchNorm -> FiLM -> LeakyReLU -> mask.

``masked_norm_film_act(conv, mask, gamma, beta, film_scale, film_shift, eps, slope)`` is, at every pixel of the
mask, the plain block of drops_core.motion.unet (:class:`~drops_core.motion.pconv.MaskedBatchNorm2d`, then
``y (1 + film_scale) + film_shift``, then LeakyReLU, then ``* mask``) — to float rounding, checked against that
plain path and by gradcheck in float64 (tests/motion/test_motion_fast_paths.py). Why: autograd runs the plain chain
as about 16 element-wise passes over the [V, C, H, W] activations forward and 30 backward, about a third of a U-Net
pass on the CPU; this forward makes 8 and its hand-written backward about 12. The per-channel algebra: with
centered = (x − μ) · mask, inv = (σ² + eps)^(−1/2), a = γ (1 + s) inv and e = β (1 + s) + b, the output is
LeakyReLU(a · centered + e) · mask, and the BatchNorm backward is
dx = a · mask · (dz − Σdz / n − centered · inv² · Σ(dz · centered) / n) over the n valid pixels.

The blocks' convolutions have no bias: a per-channel constant before a BatchNorm cancels exactly.
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

_CHANNELS = (0, 2, 3)  # the dimensions a per-channel statistic sums over


def _per_channel(v: Tensor) -> Tensor:
    return v.view(1, -1, 1, 1)


class _MaskedNormFilmAct(torch.autograd.Function):
    @staticmethod
    def forward(ctx, conv, mask, gamma, beta, film_scale, film_shift, eps: float, slope: float):
        mask = mask.to(conv.dtype)
        n = mask.sum().clamp(min=1.0)
        mean = conv.sum(dim=_CHANNELS) / n  # [C] (conv is zero outside the mask)
        centered = (conv - _per_channel(mean)) * mask  # [B, C, H, W]
        var = centered.square().sum(dim=_CHANNELS) / n  # [C]
        inv = torch.rsqrt(var + eps)
        one_plus_s = 1 + film_scale
        a = gamma * one_plus_s * inv
        e = beta * one_plus_s + film_shift
        out = F.leaky_relu(torch.addcmul(_per_channel(e), centered, _per_channel(a)), slope) * mask
        ctx.save_for_backward(centered, out, mask, n, gamma, beta, one_plus_s, inv, a)
        ctx.slope = slope
        return out

    @staticmethod
    def backward(ctx, grad_out):
        centered, out, mask, n, gamma, beta, one_plus_s, inv, a = ctx.saved_tensors
        dz = torch.where(out > 0, grad_out, grad_out * ctx.slope) * mask  # out > 0 exactly where z > 0 in the mask
        sum_dz = dz.sum(dim=_CHANNELS)  # [C]: d/de
        sum_dz_centered = (dz * centered).sum(dim=_CHANNELS)  # [C]: d/da
        d_conv = None
        if ctx.needs_input_grad[0]:
            d_conv = dz - _per_channel(sum_dz / n)
            d_conv = d_conv - centered * _per_channel(inv.square() * sum_dz_centered / n)
            d_conv = d_conv * _per_channel(a) * mask
        d_gamma = sum_dz_centered * one_plus_s * inv
        d_beta = sum_dz * one_plus_s
        d_scale = sum_dz * beta + sum_dz_centered * gamma * inv
        return d_conv, None, d_gamma, d_beta, d_scale, sum_dz, None, None


def masked_norm_film_act(
    conv: Tensor,
    mask: Tensor,
    gamma: Tensor,
    beta: Tensor,
    film_scale: Tensor,
    film_shift: Tensor,
    eps: float,
    slope: float,
) -> Tensor:
    """conv [B, C, H, W] (zero outside the mask), mask [B, 1, H, W] in {0, 1}; gamma, beta
    [C] (the BatchNorm's affine), film_scale, film_shift [C] (FiLM's s and b; zeros without FiLM) ->
    [B, C, H, W], zero outside the mask. See the module docstring."""
    return _MaskedNormFilmAct.apply(conv, mask, gamma, beta, film_scale, film_shift, float(eps), float(slope))
