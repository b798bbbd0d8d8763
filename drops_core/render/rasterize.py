"""The one entry point that renders Gaussians: :func:`rasterize`.

Conventions: OpenCV cameras (x right, y down, z forward), ``w2c`` world-to-camera 4x4,
``K`` with the centre of the top-left pixel at (0, 0).  Semantics: gsplat "classic"
(EWA + Jacobian clamp, eps2d = 0.3 px^2, 3.33-sigma extent, near plane 0.01,
alpha = min(0.999, o exp(-sigma)), skip alpha < 1/255, stop at T <= 1e-4).

Backends:
  "cpp"    C++ CPU kernel (built with g++ on first use, see _cpu_ext.py); float32/float64.
  "torch"  pure-PyTorch tiled compositor (any device; slow but bounded memory).
  "gsplat" gsplat CUDA kernels (CUDA tensors, gsplat installed).
  "auto"   gsplat if the tensors are on CUDA and gsplat imports; else "cpp" for CPU
           tensors when the kernel is available; else "torch".

Known differences from gsplat (CPU backends):
  * 2D covariance is formed as (J Rc R S)(J Rc R S)^T instead of J (Rc Sigma Rc^T) J^T:
    identical maths, different float rounding.
  * Tile lists use the closed radius box around the pixel centres; gsplat's tile rectangle
    differs at the edges but only by pixels where alpha < 1/255, so images are identical.
  * Not implemented: antialiased mode / compensation, opacity-tightened radii, packed mode,
    absgrad, camera models other than pinhole, far-plane other than 1e10.
  * Depth is 0 where alpha == 0 (gsplat: 0/clamp(alpha, 1e-10) = 0 as well).
  * gsplat >= 1.5 tightens radii by opacity and culls Gaussians with opacity < 1/255: same
    image, but meta["radii"] and the visible set (densification statistics) differ.
  * gsplat runs in float32 with fast-math exp; a Gaussian exactly on the near plane is kept
    by gsplat (z < near culls) and culled here (z <= near).
  Tolerances used against gsplat (drops_core/render/compare.TOLERANCES): colour / alpha / depth
  within 1e-3 on all but 0.1 % of the values (float32 flips pixels across the 1/255 alpha
  threshold), gradients within 1e-2 relative L2.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import torch
from torch import Tensor

from . import _cpu_ext, gsplat_backend
from .cpu_backend import composite_cpp
from .projection import project_gaussians
from .torch_backend import composite_torch

BACKENDS = ("auto", "cpp", "torch", "gsplat")
TILE_SIZE = {"cpp": 8, "torch": 16}  # measured: 8 is faster for the C++ kernel at sigma 1-3 px


@dataclass
class RasterOutput:
    features: Tensor  # [C, H, W, D] = sum_i w_i f_i + T_final * background
    depth: Tensor  # [C, H, W, 1] alpha-normalised expected camera z (0 where alpha == 0)
    alpha: Tensor  # [C, H, W, 1] = 1 - T_final
    meta: dict = field(default_factory=dict)


def resolve_backend(backend: str, device: torch.device) -> str:
    """The backend that ``backend`` names on ``device`` ("auto" picks as the module docstring says)."""
    if backend not in BACKENDS:
        raise ValueError(f"unknown backend {backend!r}; expected one of {BACKENDS}")
    if backend != "auto":
        return backend
    if device.type == "cuda" and gsplat_backend.available():
        return "gsplat"
    if device.type == "cpu" and _cpu_ext.available():
        return "cpp"
    return "torch"


def rasterize(
    means: Tensor,  # [N, 3] world
    quats: Tensor,  # [N, 4] (w, x, y, z), need not be normalised
    scales: Tensor,  # [N, 3] std-devs, world units, > 0
    opacities: Tensor,  # [N] in [0, 1]
    features: Tensor,  # [N, D], D >= 1
    K: Tensor,  # [C, 3, 3] (or [3, 3]) scene convention
    w2c: Tensor,  # [C, 4, 4] (or [4, 4]) world-to-camera
    width: int,
    height: int,
    background: Tensor | None = None,  # [D] or None (zeros)
    backend: str = "auto",
    tile_size: int | None = None,
) -> RasterOutput:
    """Render N Gaussians into C cameras; differentiable w.r.t. means, quats, scales,
    opacities, features and background.

    ``out.meta``: ``means2d`` [C,N,2] is the non-leaf tensor in the autograd graph: call
    ``out.meta["means2d"].retain_grad()`` before ``backward()`` to read the view-space
    positional gradient used by 3DGS densification (the gradient is the same in any pixel
    convention; the *values* are scene coords on CPU, gsplat's +0.5 coords on gsplat);
    ``means2d_scene`` [C,N,2] detached values in scene coords (all backends), ``depths`` [C,N] camera z,
    ``radii`` [C,N,2] int32 (0 = culled), ``conics`` [C,N,3], ``backend``, ``pixel_convention`` of the
    ``means2d`` values ("scene" or "gsplat"), ``n_isects`` (CPU backends).
    ``tile_size`` (CPU backends) only affects speed, never the result.
    """
    K = K[None] if K.dim() == 2 else K
    w2c = w2c[None] if w2c.dim() == 2 else w2c
    _check_shapes(means, quats, scales, opacities, features, K, w2c, background)
    width, height = int(width), int(height)
    dtype = means.dtype
    K, w2c = K.to(dtype), w2c.to(dtype)

    name = resolve_backend(backend, means.device)
    if name == "gsplat":
        feats, depth, alpha, meta = gsplat_backend.rasterize_gsplat(
            means, quats, scales, opacities, features, K, w2c, width, height, background
        )
        meta["backend"] = "gsplat"
        return RasterOutput(feats, depth, alpha, meta)
    return _rasterize_cpu(name, means, quats, scales, opacities, features, K, w2c, width, height, background, tile_size)


def _check_shapes(means, quats, scales, opacities, features, K, w2c, background) -> None:
    """Raise ValueError naming the first argument whose shape does not fit N Gaussians, C cameras, D features."""
    N = means.shape[0]
    if features.dim() != 2 or features.shape[0] != N or features.shape[1] < 1:
        raise ValueError(f"features must be [N, D>=1], got {tuple(features.shape)}")
    for name, t, shape in (
        ("means", means, (N, 3)),
        ("quats", quats, (N, 4)),
        ("scales", scales, (N, 3)),
        ("opacities", opacities, (N,)),
    ):
        if tuple(t.shape) != shape:
            raise ValueError(f"{name} must be {shape}, got {tuple(t.shape)}")
    C = K.shape[0]
    if tuple(K.shape) != (C, 3, 3) or tuple(w2c.shape) != (C, 4, 4):
        raise ValueError(f"K must be [C,3,3] and w2c [C,4,4], got {tuple(K.shape)}, {tuple(w2c.shape)}")
    D = features.shape[1]
    if background is not None and tuple(background.shape) != (D,):
        raise ValueError(f"background must be [D]={D}, got {tuple(background.shape)}")


def _rasterize_cpu(
    name: str,
    means,
    quats,
    scales,
    opacities,
    features,
    K,
    w2c,
    width: int,
    height: int,
    background,
    tile_size: int | None,
) -> RasterOutput:
    """Project with :func:`project_gaussians`, then composite with the ``name`` ("cpp" or "torch") kernel."""
    N, D, C = means.shape[0], features.shape[1], K.shape[0]
    dtype = means.dtype
    proj = project_gaussians(means, quats, scales, K, w2c, width, height)
    opac_c = opacities.to(dtype)[None].expand(C, N)
    feat_c = features.to(dtype)[None].expand(C, N, D)
    if name == "cpp":
        if not _cpu_ext.available():
            raise RuntimeError(f"backend='cpp' unavailable: {_cpu_ext.error()}")
        comp = composite_cpp
    else:
        comp = composite_torch
    tile_size = int(tile_size or TILE_SIZE[name])
    acc, accd, T, n_isects = comp(
        proj.means2d, proj.conics, opac_c, feat_c, proj.depths, proj.radii, width, height, tile_size
    )
    T = T[..., None]  # [C,H,W,1]
    alpha = 1 - T
    feats = acc if background is None else acc + T * background.to(dtype)
    depth = torch.where(alpha > 0, accd[..., None] / alpha.clamp(min=1e-10), torch.zeros_like(alpha))
    meta = {
        "means2d": proj.means2d,
        "means2d_scene": proj.means2d.detach(),
        "depths": proj.depths,
        "radii": proj.radii,
        "conics": proj.conics,
        "backend": name,
        "n_isects": n_isects,
        "pixel_convention": "scene",
    }
    return RasterOutput(feats, depth, alpha, meta)
