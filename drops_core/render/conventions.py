"""Pixel-coordinate conventions: the one place that converts between them.

Scene convention (OpenCV, used everywhere in drops): the centre of the top-left pixel
is (0, 0); pixel (row i, col j) has its centre at (x=j, y=i).  gsplat (and the original
3DGS CUDA code) put pixel centres at (j + 0.5, i + 0.5), i.e. the same camera needs a
principal point shifted by +0.5 px.
"""

from __future__ import annotations

import torch

#: gsplat pixel coordinate = scene pixel coordinate + GSPLAT_PIXEL_OFFSET
GSPLAT_PIXEL_OFFSET = 0.5


def scene_K_to_gsplat(K: torch.Tensor) -> torch.Tensor:
    """Intrinsics [..., 3, 3] in the scene convention -> gsplat's (+0.5 px on cx, cy)."""
    K = K.clone()
    K[..., 0, 2] += GSPLAT_PIXEL_OFFSET
    K[..., 1, 2] += GSPLAT_PIXEL_OFFSET
    return K


def gsplat_xy_to_scene(xy: torch.Tensor) -> torch.Tensor:
    """2D points [..., 2] in gsplat pixel coordinates -> scene pixel coordinates."""
    return xy - GSPLAT_PIXEL_OFFSET
