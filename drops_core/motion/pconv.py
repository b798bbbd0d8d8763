"""Partial convolution (Liu et al. 2018, NVIDIA rule) and a masked BatchNorm.

PartialConv2d:  S = conv(M, 1)  (the number of valid inputs under the window),
    out  = W * (X ⊙ M) · sum(1) / S + b    where S > 0,
    out  = 0                               where S = 0,
    mask' = 1[S > 0].
``sum(1)`` is the window size: kh·kw for a single-channel mask [B,1,H,W] (broadcast over
the input channels), C_in·kh·kw for a per-channel mask [B,C_in,H,W].  The returned mask
is always single-channel [B,1,H',W'] (it is the same for every output channel).
Values of X where M = 0 never reach the output.

The mask terms (S's ratio and the new mask) depend on the mask alone. A network whose input mask is the same at
every call (the Deep Motion Prior's: the canonical grids' validity) records them once in a :class:`MaskPlan` and
replays them instead of recomputing them (the same tensors, so the same result bit for bit).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
import torch.nn.functional as F
from torch import Tensor, nn


class MaskPlan:
    """The mask terms of every partial convolution of one network pass over the input mask ``source``, in call
    order: recorded by the first pass (:meth:`terms` computes and keeps them), replayed by the later ones.

    A pass starts with :meth:`begin`; it replays once a whole pass was recorded (:meth:`end`). Use one plan per
    (network, input mask) pair: a pass over another mask must not use it (``source`` is kept to check that)."""

    def __init__(self, source: Tensor):
        self.source = source  # the input mask [B, 1, H, W] the terms belong to
        self._terms: list[tuple[Tensor, Tensor]] = []
        self._recorded = False
        self._cursor = 0

    def begin(self) -> None:
        self._cursor = 0

    def end(self) -> None:
        if not self._recorded and self._cursor != len(self._terms):
            raise RuntimeError("MaskPlan: a recorded pass ended out of step")
        self._recorded = True

    def terms(self, compute: Callable[[], tuple[Tensor, Tensor]]) -> tuple[Tensor, Tensor]:
        """The next convolution's (ratio, new_mask): ``compute()`` while recording, the recorded pair after."""
        if self._recorded:
            pair = self._terms[self._cursor]
        else:
            pair = compute()
            self._terms.append(pair)
        self._cursor += 1
        return pair


class PartialConv2d(nn.Conv2d):
    """nn.Conv2d with the partial-convolution rule; ``forward(x, mask | count=, plan=) -> (out, new_mask)``."""

    def renormalised(
        self, x: Tensor, mask: Tensor | None, count: Tensor | None, plan: MaskPlan | None
    ) -> tuple[Tensor, Tensor]:
        """(W * (X ⊙ M) · sum(1) / S where S > 0, else 0 [B, C_out, H', W'] — the output before the bias —,
        new_mask [B, 1, H', W']); arguments as :meth:`forward`."""
        if self.groups != 1:
            raise NotImplementedError("PartialConv2d supports groups=1 only")
        if (mask is None) == (count is None):
            raise ValueError("PartialConv2d.forward needs exactly one of mask and count")
        kh, kw = self.kernel_size
        if count is not None:
            win = float(x.shape[1] * kh * kw)
            m1 = count
            xm = x
        else:
            if mask.shape[1] == 1:
                win = float(kh * kw)
                m1 = mask
            elif mask.shape[1] == x.shape[1]:
                win = float(x.shape[1] * kh * kw)
                m1 = mask.to(x.dtype).sum(dim=1, keepdim=True)  # [B, 1, H, W]
            else:
                raise ValueError(f"mask must have 1 or {x.shape[1]} channels, got {mask.shape[1]}")
            xm = x * mask.to(x.dtype)
        compute = lambda: self.mask_terms(m1.to(x.dtype), win)  # noqa: E731
        ratio, new_mask = compute() if plan is None else plan.terms(compute)
        raw = F.conv2d(xm, self.weight, None, self.stride, self.padding, self.dilation)  # [B, C_out, H', W']
        return raw * ratio, new_mask

    def forward(
        self,
        x: Tensor,
        mask: Tensor | None = None,  # type: ignore[override]
        count: Tensor | None = None,
        plan: MaskPlan | None = None,
    ) -> tuple[Tensor, Tensor]:
        """x [B, C_in, H, W]; mask [B, 1, H, W] or [B, C_in, H, W] in {0, 1}; or instead ``count``
        [B, 1, H, W], the number of valid input channels per pixel, for an ``x`` that is already zero
        wherever its per-channel mask is 0 (the result equals passing that per-channel mask, without
        materialising it: the U-Net's concatenations use this). ``plan``: where the mask terms are recorded or
        replayed from (:class:`MaskPlan`)."""
        out, new_mask = self.renormalised(x, mask, count, plan)
        if self.bias is not None:
            out = out + self.bias.view(1, -1, 1, 1)
        return out * new_mask, new_mask

    def mask_terms(self, valid_count: Tensor, window: float) -> tuple[Tensor, Tensor]:
        """(ratio [B, 1, H', W'] = window / S where S > 0 else 0, new_mask [B, 1, H', W'] = 1[S > 0]) of the
        per-pixel count of valid inputs ``valid_count`` [B, 1, H, W] (S: its sum under each window)."""
        kh, kw = self.kernel_size
        with torch.no_grad():
            ones = torch.ones(1, 1, kh, kw, device=valid_count.device, dtype=valid_count.dtype)
            S = F.conv2d(valid_count, ones, stride=self.stride, padding=self.padding, dilation=self.dilation)
            new_mask = (S > 0.5).to(valid_count.dtype)  # S is an integer count
            ratio = window / S.clamp(min=1.0) * new_mask  # [B, 1, H', W']
        return ratio, new_mask


class MaskedBatchNorm2d(nn.Module):
    """BatchNorm2d whose statistics are taken over valid pixels only.

    ``forward(x [B,C,H,W], mask [B,1,H,W]) -> [B,C,H,W]`` (0 where mask = 0).  Mean and
    (biased) variance per channel are computed over all B·H·W pixels with mask = 1, in
    train *and* eval mode (no running statistics): in DRoPS the batch is always the full
    set of V virtual views of one timestep, so batch statistics are deterministic and the
    network is the same function at fit and export time.  Pixels with mask = 0 do not
    enter the statistics, so empty pixels cannot leak through the normalisation.
    """

    def __init__(self, num_features: int, eps: float = 1e-5, affine: bool = True):
        super().__init__()
        self.num_features = num_features
        self.eps = eps
        if affine:
            self.weight = nn.Parameter(torch.ones(num_features))
            self.bias = nn.Parameter(torch.zeros(num_features))
        else:
            self.register_parameter("weight", None)
            self.register_parameter("bias", None)

    def forward(self, x: Tensor, mask: Tensor) -> Tensor:
        m = mask.to(x.dtype)  # [B, 1, H, W]
        n = m.sum().clamp(min=1.0)
        mean = (x * m).sum(dim=(0, 2, 3), keepdim=True) / n  # [1, C, 1, 1]
        var = (((x - mean) * m) ** 2).sum(dim=(0, 2, 3), keepdim=True) / n
        y = (x - mean) / torch.sqrt(var + self.eps)
        if self.weight is not None:
            y = y * self.weight.view(1, -1, 1, 1) + self.bias.view(1, -1, 1, 1)
        return y * m
