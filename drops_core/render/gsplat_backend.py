"""Adapter to gsplat (CUDA only; written against gsplat 1.5.3, the version bench/gpu_check.sh pins).
Import-guarded: ``available()`` is False without CUDA or without gsplat.

Converts the scene pixel convention to gsplat's once (conventions.scene_K_to_gsplat) and
gsplat's 2D means back (conventions.gsplat_xy_to_scene); renders RGB+ED in "classic" mode
so depth is the alpha-normalised expected camera z, like the CPU paths.

gsplat facts this relies on (gsplat/rendering.py and cuda/_wrapper.py of 1.4.0 and 1.5.3):
  * ``backgrounds`` is [C, D] for the D colour channels: in "RGB+ED" mode gsplat appends the
    depth channel's zero background itself (a [C, D + 1] background fails its shape assert).
  * its kernels are float32; its ``-use_fast_math`` build makes ``exp`` approximate (~1e-6 rel).
  * radii are [C, N, 2] (1.5) or [C, N] (1.4); since 1.5 they are tightened by opacity
    (extent min(3.33, sqrt(2 ln(255 o))) sigma) and Gaussians with o < 1/255 are culled: the
    image is the same as the CPU kernel's (those pixels have alpha < 1/255), the radii and the
    visible set are not.
  * the first call JIT-compiles its CUDA extension with nvcc (minutes) unless a prebuilt
    ``gsplat.csrc`` is installed: ``available()`` only says the package imports.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .conventions import gsplat_xy_to_scene, scene_K_to_gsplat
from .projection import EPS2D, FAR_PLANE, NEAR_PLANE

_gsplat = None
_import_error: str | None = None
GSPLAT_DTYPE = torch.float32


def _load():
    global _gsplat, _import_error
    if _gsplat is None and _import_error is None:
        try:
            import gsplat  # type: ignore

            _gsplat = gsplat
        except Exception as exc:  # noqa: BLE001
            _import_error = f"{type(exc).__name__}: {exc}"
    return _gsplat


def available() -> bool:
    return torch.cuda.is_available() and _load() is not None


def unavailable_reason() -> str:
    if not torch.cuda.is_available():
        return "CUDA is not available"
    _load()
    return _import_error or ""


def gsplat_arguments(
    means, quats, scales, opacities, features, K, w2c, width, height, background: Tensor | None
) -> dict:
    """The keyword arguments of ``gsplat.rasterization`` for one :func:`rasterize` call (any device):
    float32 tensors, K in gsplat's pixel convention, background [C, D] (no depth column)."""
    f32 = GSPLAT_DTYPE
    C = K.shape[0]
    D = features.shape[1]
    bgs = None
    if background is not None:
        bgs = background.to(f32)[None].expand(C, D).contiguous()
    return dict(
        means=means.to(f32),
        quats=quats.to(f32),
        scales=scales.to(f32),
        opacities=opacities.to(f32),
        colors=features.to(f32),
        viewmats=w2c.to(f32),
        Ks=scene_K_to_gsplat(K.to(f32)),
        width=int(width),
        height=int(height),
        near_plane=NEAR_PLANE,
        far_plane=FAR_PLANE,
        eps2d=EPS2D,
        packed=False,
        render_mode="RGB+ED",
        rasterize_mode="classic",
        backgrounds=bgs,
        absgrad=False,
        sh_degree=None,
    )


def split_render(render: Tensor, alphas: Tensor, D: int, dtype: torch.dtype):
    """gsplat's [C, H, W, D + 1] RGB+ED render and [C, H, W, 1] alphas -> (features, depth, alpha) in
    ``dtype``; depth is 0 where alpha == 0 (gsplat divides ED by alpha clamped at 1e-10)."""
    feats = render[..., :D]
    depth = render[..., D : D + 1]
    depth = torch.where(alphas > 0, depth, torch.zeros_like(depth))
    return feats.to(dtype), depth.to(dtype), alphas.to(dtype)


def per_axis_radii(radii: Tensor) -> Tensor:
    """gsplat radii ([C, N] in 1.4, [C, N, 2] in 1.5) -> [C, N, 2] int32."""
    if radii.dim() == 2:
        radii = radii[..., None].expand(*radii.shape, 2)
    return radii.to(torch.int32)


def rasterize_gsplat(means, quats, scales, opacities, features, K, w2c, width, height, background: Tensor | None):
    gs = _load()
    if gs is None or not torch.cuda.is_available():
        raise RuntimeError(
            f"backend='gsplat' unavailable: {unavailable_reason()} "
            "(install gsplat on a CUDA machine, or use backend='cpp'/'torch')"
        )
    D = features.shape[1]
    render, alphas, info = gs.rasterization(
        **gsplat_arguments(means, quats, scales, opacities, features, K, w2c, width, height, background)
    )
    feats, depth, alpha = split_render(render, alphas, D, means.dtype)
    means2d = info["means2d"]
    meta = {
        "means2d": means2d,  # gsplat coords; grad via means2d.retain_grad() before backward
        "means2d_scene": gsplat_xy_to_scene(means2d.detach()),
        "depths": info["depths"],
        "radii": per_axis_radii(info["radii"]),
        "conics": info["conics"],
        "gsplat_info": info,
        "pixel_convention": "gsplat",
    }
    return feats, depth, alpha, meta
