"""Pure-PyTorch tiled compositor (fallback when the C++ kernel is unavailable; any device).

Tiles are grouped by list length; each group walks its depth-sorted lists in chunks of
``chunk`` Gaussians, carrying transmittance across chunks.  Every chunk is wrapped in
``torch.utils.checkpoint`` so autograd keeps only the per-chunk carry ([G, ts*ts]) and
recomputes the chunk in backward: memory is bounded by ``budget`` elements per chunk no
matter how long a tile list is.  Same semantics as the C++ kernel (gsplat "classic").
"""

from __future__ import annotations

import torch
from torch import Tensor
from torch.utils.checkpoint import checkpoint

from .binning import bin_torch, tile_grid

ALPHA_MIN = 1.0 / 255.0
ALPHA_MAX = 0.999
T_MIN = 1e-4


def _chunk(xy, conic, opac, feat, depth, ids, pad, pxy, T_in, Traw_in):
    """Composite K more splats of G tiles' lists → (colour [G,P,D], depth [G,P], T_out, Traw_out [G,P]).

    xy [M,2] conic [M,3] opac [M] feat [M,D] depth [M] (M = C*N, flattened per camera); ids [G,K] flat indices,
    pad [G,K] bool (True = real entry), pxy [G,P,2] pixel centres, T_in [G,P] transmittance (of the included
    splats) and Traw_in [G,P] the running transmittance that decides the stop rule."""
    g_xy = xy[ids]  # [G,K,2]
    g_cn = conic[ids]  # [G,K,3]
    dx = g_xy[:, None, :, 0] - pxy[:, :, None, 0]  # [G,P,K]
    dy = g_xy[:, None, :, 1] - pxy[:, :, None, 1]
    a, b, c = (g_cn[:, None, :, i] for i in range(3))
    sigma = 0.5 * (a * dx * dx + c * dy * dy) + b * dx * dy
    alpha = torch.clamp(opac[ids][:, None, :] * torch.exp(-sigma), max=ALPHA_MAX)
    keep = (sigma >= 0) & (alpha >= ALPHA_MIN) & pad[:, None, :]
    alpha = torch.where(keep, alpha, torch.zeros_like(alpha))
    with torch.no_grad():  # stop rule on the running (unmasked) transmittance
        traw = Traw_in[..., None] * torch.cumprod(1 - alpha, dim=-1)
        include = traw > T_MIN
    m = torch.where(include, alpha, torch.zeros_like(alpha))  # [G,P,K]
    one_m = 1 - m
    cp = torch.cumprod(one_m, dim=-1)
    excl = torch.cat([torch.ones_like(cp[..., :1]), cp[..., :-1]], dim=-1)
    w = m * excl * T_in[..., None]  # [G,P,K]
    acc = torch.einsum("gpk,gkd->gpd", w, feat[ids])
    accd = (w * depth[ids][:, None, :]).sum(-1)
    T_out = T_in * cp[..., -1]
    return acc, accd, T_out, traw[..., -1]


def composite_torch(
    means2d: Tensor,
    conics: Tensor,
    opac: Tensor,
    feat: Tensor,
    depths: Tensor,
    radii: Tensor,
    width: int,
    height: int,
    tile_size: int = 16,
    chunk: int = 64,
    budget: int = 1 << 20,
):
    """Returns (accum [C,H,W,D], depth_acc [C,H,W], T_final [C,H,W], n_isects).

    Tiles are processed longest list first, ``budget // (tile_size² · chunk)`` tiles at a time."""
    C, N, D = feat.shape
    dev, dtype = feat.device, feat.dtype
    ts = tile_size
    ntx, nty = tile_grid(width, height, ts)
    ntiles = ntx * nty
    P = ts * ts
    offsets, isect = bin_torch(means2d, radii, depths, width, height, ts)
    lens = offsets[1:] - offsets[:-1]  # [C*ntiles]
    jobs = torch.argsort(lens, descending=True)
    jobs = jobs[lens[jobs] > 0]
    flat = _flatten_cameras(means2d, conics, opac, feat, depths)
    pix_x, pix_y, pix_ok = _tile_pixels(width, height, ts, ntx, ntiles, dev)
    out_acc = torch.zeros(C * height * width, D, dtype=dtype, device=dev)
    out_d = torch.zeros(C * height * width, dtype=dtype, device=dev)
    out_T = torch.ones(C * height * width, dtype=dtype, device=dev)
    G = max(1, budget // (P * chunk))
    need_grad = torch.is_grad_enabled() and any(t.requires_grad for t in (means2d, conics, opac, feat, depths))
    accs, accds, Ts, dests = [], [], [], []
    for g0 in range(0, int(jobs.numel()), G):
        jb = jobs[g0 : g0 + G]  # [G]
        cam = torch.div(jb, ntiles, rounding_mode="floor")
        tile = jb % ntiles
        pxy = torch.stack([pix_x[tile], pix_y[tile]], dim=-1).to(dtype)  # [G,P,2]
        acc, accd, T = _composite_tiles(flat, jb, cam, N, lens, offsets, isect, pxy, chunk, need_grad)
        ok = pix_ok[tile]  # [G,P]
        dest = (cam[:, None] * height + pix_y[tile]) * width + pix_x[tile]
        accs.append(acc[ok])
        accds.append(accd[ok])
        Ts.append(T[ok])
        dests.append(dest[ok])
    if dests:
        dest = torch.cat(dests)
        out_acc = out_acc.index_copy(0, dest, torch.cat(accs))
        out_d = out_d.index_copy(0, dest, torch.cat(accds))
        out_T = out_T.index_copy(0, dest, torch.cat(Ts))
    return (
        out_acc.reshape(C, height, width, D),
        out_d.reshape(C, height, width),
        out_T.reshape(C, height, width),
        int(isect.numel()),
    )


def _flatten_cameras(means2d: Tensor, conics: Tensor, opac: Tensor, feat: Tensor, depths: Tensor) -> tuple:
    """The splats of all C cameras as one flat list of C*N: (xy, conic, opacity, feature, depth) per (camera, i)."""
    C, N, D = feat.shape
    return (
        means2d.reshape(C * N, 2),
        conics.reshape(C * N, 3),
        opac.reshape(C * N),
        feat.reshape(C * N, D),
        depths.reshape(C * N),
    )


def _tile_pixels(width: int, height: int, ts: int, ntx: int, ntiles: int, dev):
    """Pixel centres of every tile (scene convention): x, y [ntiles, ts*ts] and whether each is in the image."""
    P = ts * ts
    iy, ix = torch.meshgrid(torch.arange(ts, device=dev), torch.arange(ts, device=dev), indexing="ij")
    ty = torch.div(torch.arange(ntiles, device=dev), ntx, rounding_mode="floor")
    tx = torch.arange(ntiles, device=dev) % ntx
    pix_x = tx[:, None] * ts + ix.reshape(1, P)  # [ntiles, P]
    pix_y = ty[:, None] * ts + iy.reshape(1, P)
    pix_ok = (pix_x < width) & (pix_y < height)
    return pix_x, pix_y, pix_ok


def _composite_tiles(flat, jb, cam, N: int, lens, offsets, isect, pxy, chunk: int, need_grad: bool):
    """Composite a group of G tiles (flat tile indices ``jb``, sorted by list length, longest first) chunk by
    chunk until every pixel's transmittance is <= T_MIN; returns (acc [G,P,D], accd [G,P], T [G,P])."""
    dev, dtype = pxy.device, pxy.dtype
    P, D = pxy.shape[1], flat[3].shape[1]
    Lmax = int(lens[jb[0]])
    T = torch.ones(jb.numel(), P, dtype=dtype, device=dev)
    Traw = T.clone()
    acc = torch.zeros(jb.numel(), P, D, dtype=dtype, device=dev)
    accd = torch.zeros(jb.numel(), P, dtype=dtype, device=dev)
    for k0 in range(0, Lmax, chunk):
        if bool((Traw <= T_MIN).all()):
            break
        kk = k0 + torch.arange(chunk, device=dev)
        pad = kk[None, :] < lens[jb][:, None]  # [G,K]
        pos = (offsets[jb][:, None] + kk[None, :]).clamp(max=max(isect.numel() - 1, 0))
        ids = torch.where(pad, isect[pos].long() + cam[:, None] * N, torch.zeros_like(pos))
        args = (*flat, ids, pad, pxy, T, Traw)
        if need_grad:
            a, ad, T, Traw = checkpoint(_chunk, *args, use_reentrant=False)
        else:
            a, ad, T, Traw = _chunk(*args)
        acc = acc + a
        accd = accd + ad
    return acc, accd, T
