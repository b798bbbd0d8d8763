"""Sinusoidal encodings of time and position."""

from __future__ import annotations

import math

import torch
from torch import Tensor


def time_encoding(t_norm: float | Tensor, num_freqs: int = 4, device=None, dtype=torch.float32) -> Tensor:
    """gamma(t) = [sin(2^k pi t), cos(2^k pi t)]_{k=0..F-1}, interleaved, t in [0, 1].

    t_norm: float or tensor [...] -> [..., 2F].
    """
    t = torch.as_tensor(t_norm, device=device, dtype=dtype)
    freqs = (2.0 ** torch.arange(num_freqs, device=t.device, dtype=t.dtype)) * math.pi  # [F]
    a = t[..., None] * freqs  # [..., F]
    return torch.stack([a.sin(), a.cos()], dim=-1).flatten(-2)  # [..., 2F]


def positional_encoding(x: Tensor, num_freqs: int, include_input: bool = True) -> Tensor:
    """NeRF encoding of x [..., D] -> [..., D (if include_input) + 2 D F].

    Frequencies 2^k pi, k = 0..F-1, applied to each coordinate (x is expected in ~[-1, 1]).
    """
    freqs = (2.0 ** torch.arange(num_freqs, device=x.device, dtype=x.dtype)) * math.pi
    a = x[..., None, :] * freqs[:, None]  # [..., F, D]
    enc = torch.cat([a.sin(), a.cos()], dim=-1).flatten(-2)  # [..., 2 F D]
    return torch.cat([x, enc], dim=-1) if include_input else enc
