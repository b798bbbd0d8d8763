"""Fast CPU compositing: C++ kernel (forward + hand-written backward) behind an autograd.Function.

The per-pixel loop is front to back over the tile's depth-sorted list; the backward walks
the same list back to front (as in 3DGS), recovering transmittance by division, and writes
per-intersection gradient slots that are then reduced per Gaussian (no atomics, memory
O(#intersections * (7 + D))).
"""

from __future__ import annotations

import torch
from torch import Tensor

from . import _cpu_ext
from .binning import _suffix, bin_cpp


def _ptr(t: Tensor) -> int:
    return t.data_ptr()


class _CompositeCpp(torch.autograd.Function):
    @staticmethod
    def forward(ctx, xy, conic, opac, feat, depth, offsets, isect, width, height, tile_size):
        # xy [C,N,2], conic [C,N,3], opac [C,N], feat [C,N,D], depth [C,N]
        lib = _cpu_ext.load()
        suf = _suffix(xy.dtype)
        C, N, D = feat.shape
        xy, conic, opac, feat, depth = (t.contiguous() for t in (xy, conic, opac, feat, depth))
        out_feat = torch.empty(C, height, width, D, dtype=xy.dtype)
        out_depth = torch.empty(C, height, width, dtype=xy.dtype)
        out_T = torch.empty(C, height, width, dtype=xy.dtype)
        out_last = torch.empty(C, height, width, dtype=torch.int32)
        getattr(lib, f"drops_forward_{suf}")(
            C,
            N,
            D,
            width,
            height,
            tile_size,
            _ptr(xy),
            _ptr(conic),
            _ptr(opac),
            _ptr(feat),
            _ptr(depth),
            _ptr(offsets),
            _ptr(isect),
            _ptr(out_feat),
            _ptr(out_depth),
            _ptr(out_T),
            _ptr(out_last),
            torch.get_num_threads(),
        )
        ctx.save_for_backward(xy, conic, opac, feat, depth, offsets, isect, out_T, out_last)
        ctx.geom = (width, height, tile_size)
        ctx.mark_non_differentiable(out_last)
        return out_feat, out_depth, out_T, out_last

    @staticmethod
    def backward(ctx, g_feat, g_depth, g_T, _g_last):
        xy, conic, opac, feat, depth, offsets, isect, out_T, out_last = ctx.saved_tensors
        width, height, tile_size = ctx.geom
        lib = _cpu_ext.load()
        suf = _suffix(xy.dtype)
        C, N, D = feat.shape
        g_feat, g_depth, g_T = (g.contiguous() for g in (g_feat, g_depth, g_T))
        slots = torch.zeros(isect.numel(), 7 + D, dtype=xy.dtype)
        v_xy = torch.zeros_like(xy)
        v_conic = torch.zeros_like(conic)
        v_opac = torch.zeros_like(opac)
        v_depth = torch.zeros_like(depth)
        v_feat = torch.zeros_like(feat)
        getattr(lib, f"drops_backward_{suf}")(
            C,
            N,
            D,
            width,
            height,
            tile_size,
            _ptr(xy),
            _ptr(conic),
            _ptr(opac),
            _ptr(feat),
            _ptr(depth),
            _ptr(offsets),
            _ptr(isect),
            _ptr(out_T),
            _ptr(out_last),
            _ptr(g_feat),
            _ptr(g_depth),
            _ptr(g_T),
            _ptr(slots),
            _ptr(v_xy),
            _ptr(v_conic),
            _ptr(v_opac),
            _ptr(v_depth),
            _ptr(v_feat),
            torch.get_num_threads(),
        )
        return v_xy, v_conic, v_opac, v_feat, v_depth, None, None, None, None, None


def composite_cpp(
    means2d: Tensor,
    conics: Tensor,
    opac: Tensor,
    feat: Tensor,
    depths: Tensor,
    radii: Tensor,
    width: int,
    height: int,
    tile_size: int = 16,
):
    """Returns (accum [C,H,W,D], depth_acc [C,H,W], T_final [C,H,W], n_isects)."""
    if means2d.device.type != "cpu":
        raise ValueError("the C++ rasteriser runs on CPU tensors only")
    offsets, isect = bin_cpp(means2d, radii, depths, width, height, tile_size)
    out_feat, out_depth, out_T, _ = _CompositeCpp.apply(
        means2d, conics, opac, feat, depths, offsets, isect, width, height, tile_size
    )
    return out_feat, out_depth, out_T, int(isect.numel())
