"""Tile binning: which Gaussians can reach which ts x ts pixel tile, front to back.

Output format (shared by the torch and C++ paths):
  offsets [C * n_tiles + 1] int64 -- job j = (camera c, tile t), j = c * n_tiles + t,
                                     owns isect[offsets[j]:offsets[j + 1]]
  isect   [total] int32            -- Gaussian index n, sorted by camera z (ties: index)
A Gaussian is listed in every tile containing a pixel centre inside its (closed)
radius box [m - r, m + r]; outside that box alpha < 1/255, so nothing is dropped.
There is no per-tile cap: tile lists are as long as they need to be.
"""

from __future__ import annotations

import torch
from torch import Tensor

from . import _cpu_ext


def tile_grid(width: int, height: int, tile_size: int) -> tuple[int, int]:
    return (width + tile_size - 1) // tile_size, (height + tile_size - 1) // tile_size


def depth_order(depths: Tensor) -> Tensor:
    """[C, N] -> [C, N] int64 indices, front to back (stable)."""
    return torch.sort(depths.detach(), dim=-1, stable=True).indices


def _tile_ranges(m: Tensor, r: Tensor, size: int, ts: int, nt: int):
    m = m.double()
    r = r.double()
    lo = torch.ceil(m - r).clamp(min=0.0, max=float(size))
    hi = torch.floor(m + r).clamp(min=-1.0, max=float(size - 1))
    ok = (r > 0) & (lo <= hi) & torch.isfinite(m)
    t0 = torch.where(ok, lo, torch.zeros_like(lo)).long() // ts
    t1 = torch.where(ok, hi, torch.zeros_like(hi)).long() // ts
    return t0, t1.clamp(max=nt - 1), ok


@torch.no_grad()
def bin_torch(
    means2d: Tensor, radii: Tensor, depths: Tensor, width: int, height: int, tile_size: int
) -> tuple[Tensor, Tensor]:
    C, N = depths.shape
    ntx, nty = tile_grid(width, height, tile_size)
    ntiles = ntx * nty
    dev = means2d.device
    x0, x1, okx = _tile_ranges(means2d[..., 0], radii[..., 0], width, tile_size, ntx)
    y0, y1, oky = _tile_ranges(means2d[..., 1], radii[..., 1], height, tile_size, nty)
    ok = okx & oky
    wx = x1 - x0 + 1
    cnt = torch.where(ok, wx * (y1 - y0 + 1), torch.zeros_like(wx))  # [C, N]
    order = depth_order(depths)  # [C, N]
    flat = (order + torch.arange(C, device=dev)[:, None] * N).reshape(-1)  # c*N+n, by depth
    cnt_o = cnt.reshape(-1)[flat]
    total = int(cnt_o.sum())
    rep = torch.repeat_interleave(flat, cnt_o)  # [total] c*N+n
    start = torch.cumsum(cnt_o, 0) - cnt_o
    local = torch.arange(total, device=dev) - torch.repeat_interleave(start, cnt_o)
    wxr = wx.reshape(-1)[rep]
    tx = x0.reshape(-1)[rep] + local % wxr
    ty = y0.reshape(-1)[rep] + local // wxr
    key = (rep // N) * ntiles + ty * ntx + tx
    key, perm = torch.sort(key, stable=True)
    isect = (rep[perm] % N).to(torch.int32)
    counts = torch.bincount(key, minlength=C * ntiles)
    offsets = torch.zeros(C * ntiles + 1, dtype=torch.int64, device=dev)
    offsets[1:] = torch.cumsum(counts, 0)
    return offsets, isect


def _suffix(dtype: torch.dtype) -> str:
    if dtype == torch.float32:
        return "f32"
    if dtype == torch.float64:
        return "f64"
    raise TypeError(f"CPU rasteriser supports float32/float64, got {dtype}")


@torch.no_grad()
def bin_cpp(
    means2d: Tensor, radii: Tensor, depths: Tensor, width: int, height: int, tile_size: int
) -> tuple[Tensor, Tensor]:
    lib = _cpu_ext.load()
    if lib is None:
        raise RuntimeError(f"C++ rasteriser kernel unavailable: {_cpu_ext.error()}")
    C, N = depths.shape
    ntx, nty = tile_grid(width, height, tile_size)
    ntiles = ntx * nty
    suf = _suffix(means2d.dtype)
    xy = means2d.detach().contiguous()
    rad = radii.to(torch.int32).contiguous()
    order = depth_order(depths).contiguous()
    counts = torch.zeros(C * ntiles, dtype=torch.int64)
    getattr(lib, f"drops_bin_count_{suf}")(
        C, N, xy.data_ptr(), rad.data_ptr(), width, height, tile_size, counts.data_ptr()
    )
    offsets = torch.zeros(C * ntiles + 1, dtype=torch.int64)
    offsets[1:] = torch.cumsum(counts, 0)
    isect = torch.empty(int(offsets[-1]), dtype=torch.int32)
    getattr(lib, f"drops_bin_fill_{suf}")(
        C,
        N,
        xy.data_ptr(),
        rad.data_ptr(),
        order.data_ptr(),
        width,
        height,
        tile_size,
        offsets.data_ptr(),
        isect.data_ptr(),
    )
    return offsets, isect
