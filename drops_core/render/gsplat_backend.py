"""Adapter to gsplat (CUDA only).  Import-guarded: ``available()`` is False without it.

Converts the scene pixel convention to gsplat's once (conventions.scene_K_to_gsplat) and
gsplat's 2D means back (conventions.gsplat_xy_to_scene); renders RGB+ED in "classic" mode
so depth is the alpha-normalised expected camera z, like the CPU paths.
"""

from __future__ import annotations

import torch
from torch import Tensor

from .conventions import gsplat_xy_to_scene, scene_K_to_gsplat
from .projection import EPS2D, NEAR_PLANE

_gsplat = None
_import_error: str | None = None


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


def rasterize_gsplat(means, quats, scales, opacities, features, K, w2c, width, height,
                     background: Tensor | None):
    gs = _load()
    if gs is None or not torch.cuda.is_available():
        raise RuntimeError(f"backend='gsplat' unavailable: {unavailable_reason()} "
                           "(install gsplat on a CUDA machine, or use backend='cpp'/'torch')")
    C = K.shape[0]
    N, D = features.shape
    bgs = None
    if background is not None:
        # extra ED channel: background depth 0 (it is divided by alpha afterwards)
        bg = torch.cat([background, background.new_zeros(1)])
        bgs = bg[None].expand(C, D + 1).contiguous()
    render, alphas, info = gs.rasterization(
        means=means, quats=quats, scales=scales, opacities=opacities, colors=features,
        viewmats=w2c, Ks=scene_K_to_gsplat(K), width=width, height=height,
        near_plane=NEAR_PLANE, eps2d=EPS2D, packed=False, render_mode="RGB+ED",
        rasterize_mode="classic", backgrounds=bgs, absgrad=False,
    )
    feats = render[..., :D]
    depth = render[..., D:D + 1]  # gsplat already divides ED by alpha (clamped at 1e-10)
    depth = torch.where(alphas > 0, depth, torch.zeros_like(depth))
    means2d = info["means2d"]
    radii = info["radii"]
    if radii.dim() == 2:  # older gsplat: one radius per Gaussian
        radii = radii[..., None].expand(*radii.shape, 2)
    meta = {
        "means2d": means2d,  # gsplat coords; grad via means2d.retain_grad() before backward
        "means2d_scene": gsplat_xy_to_scene(means2d.detach()),
        "depths": info["depths"],
        "radii": radii.to(torch.int32),
        "conics": info["conics"],
        "gsplat_info": info,
        "pixel_convention": "gsplat",
    }
    return feats, depth, alphas, meta
