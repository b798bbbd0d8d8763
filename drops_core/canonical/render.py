"""Thin helpers around :func:`drops_core.render.rasterize` for lists of :class:`Camera` (all the same size)."""

from __future__ import annotations

import numpy as np
import torch

from drops_core.cameras import Camera
from drops_core.render import rasterize


def camera_tensors(cams: list[Camera], device="cpu", dtype=torch.float32):
    """(K [C, 3, 3], w2c [C, 4, 4]) tensors."""
    K = torch.tensor(np.stack([c.K for c in cams]), dtype=dtype, device=device)
    w2c = torch.tensor(np.stack([c.w2c for c in cams]), dtype=dtype, device=device)
    return K, w2c


def render(means, quats, scales, opacities, features, cams: list[Camera], background=None, chunk: int = 8):
    """Render into ``cams`` in chunks of ``chunk`` cameras → RasterOutput-like tuple
    (features [C, H, W, D], depth [C, H, W, 1] expected z, alpha [C, H, W, 1]); differentiable."""
    w, h = cams[0].width, cams[0].height
    if any((c.width, c.height) != (w, h) for c in cams):
        raise ValueError("render(): all cameras must have the same image size")
    feats, depth, alpha = [], [], []
    for i in range(0, len(cams), chunk):
        K, w2c = camera_tensors(cams[i : i + chunk], means.device, means.dtype)
        out = rasterize(means, quats, scales, opacities, features, K, w2c, w, h, background=background)
        feats.append(out.features)
        depth.append(out.depth)
        alpha.append(out.alpha)
    return torch.cat(feats), torch.cat(depth), torch.cat(alpha)


def isotropic(scales: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """(identity quats [N, 4], scales [N, 3]) for isotropic std-devs ``scales`` [N]."""
    q = torch.zeros(scales.shape[0], 4, dtype=scales.dtype, device=scales.device)
    q[:, 0] = 1.0
    return q, scales[:, None].expand(-1, 3)
