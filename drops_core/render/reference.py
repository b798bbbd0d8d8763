"""Brute-force dense reference rasteriser: every Gaussian x every pixel, float64, autograd.

Written independently of the fast paths (own projection code, no tiles, no radius boxes,
no culling except the near/far planes) to test them.  Same semantics as gsplat "classic":
EWA with the Jacobian clamp, +eps2d, alpha = min(0.999, o exp(-sigma)), skip sigma < 0 or
alpha < 1/255, stop a pixel before the Gaussian that would bring T to <= 1e-4.
Memory is O(pixel_chunk * N); use only for small scenes.
"""

from __future__ import annotations

import torch
from torch import Tensor


def _rotmat(q: Tensor) -> Tensor:
    q = q / torch.sqrt((q * q).sum(-1, keepdim=True))
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    R = torch.empty(q.shape[0], 3, 3, dtype=q.dtype)
    rows = [[1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)]]
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


def rasterize_reference(means, quats, scales, opacities, features, K, w2c, width, height,
                        background=None, eps2d=0.3, near_plane=0.01, far_plane=1e10,
                        pixel_chunk=4096):
    """Same signature/outputs as :func:`drops_core.render.rasterize` (features, depth, alpha),
    returned as a tuple of [C,H,W,D], [C,H,W,1], [C,H,W,1] float64 tensors."""
    f64 = torch.float64
    means, quats, scales, opacities, features = (t.to(f64) for t in (means, quats, scales, opacities, features))
    K, w2c = K.to(f64).reshape(-1, 3, 3), w2c.to(f64).reshape(-1, 4, 4)
    N, D = features.shape
    bg = torch.zeros(D, dtype=f64) if background is None else background.to(f64)
    R = _rotmat(quats)
    S = torch.diag_embed(scales)
    cov = R @ S @ S @ R.transpose(1, 2)                     # [N,3,3]
    outs_f, outs_d, outs_a = [], [], []
    ys, xs = torch.meshgrid(torch.arange(height, dtype=f64), torch.arange(width, dtype=f64), indexing="ij")
    pix = torch.stack([xs.reshape(-1), ys.reshape(-1)], -1)  # [P,2] scene convention
    for c in range(K.shape[0]):
        Rw, tw = w2c[c, :3, :3], w2c[c, :3, 3]
        p = means @ Rw.T + tw                                # [N,3]
        sel = (p[:, 2] > near_plane) & (p[:, 2] < far_plane)
        idx = torch.nonzero(sel).squeeze(1)
        p, cv = p[idx], Rw @ cov[idx] @ Rw.T
        z = p[:, 2]
        order = torch.sort(z.detach(), stable=True).indices
        idx, p, cv, z = idx[order], p[order], cv[order], z[order]
        fx, fy, cx, cy = K[c, 0, 0], K[c, 1, 1], K[c, 0, 2], K[c, 1, 2]
        # Jacobian clamp, written for gsplat's principal point (scene + 0.5)
        cxg, cyg = cx + 0.5, cy + 0.5
        lxp = (width - cxg) / fx + 0.3 * 0.5 * width / fx
        lxn = cxg / fx + 0.3 * 0.5 * width / fx
        lyp = (height - cyg) / fy + 0.3 * 0.5 * height / fy
        lyn = cyg / fy + 0.3 * 0.5 * height / fy
        u = torch.minimum(torch.maximum(p[:, 0] / z, -lxn), lxp)
        v = torch.minimum(torch.maximum(p[:, 1] / z, -lyn), lyp)
        J = torch.zeros(z.shape[0], 2, 3, dtype=f64)
        J = torch.stack([torch.stack([fx / z, 0 * z, -fx * u / z], -1),
                         torch.stack([0 * z, fy / z, -fy * v / z], -1)], -2)
        cov2 = J @ cv @ J.transpose(1, 2) + eps2d * torch.eye(2, dtype=f64)
        conic = torch.linalg.inv(cov2)                       # [M,2,2]
        mu = torch.stack([fx * p[:, 0] / z + cx, fy * p[:, 1] / z + cy], -1)  # [M,2]
        o = opacities[idx]
        f = features[idx]
        rf, rd, ra = [], [], []
        for p0 in range(0, pix.shape[0], pixel_chunk):
            d = mu[None, :, :] - pix[p0:p0 + pixel_chunk, None, :]  # [P,M,2]
            sig = 0.5 * torch.einsum("pmi,mij,pmj->pm", d, conic, d)
            al = torch.clamp(o[None] * torch.exp(-sig), max=0.999)
            al = torch.where((sig >= 0) & (al >= 1.0 / 255.0), al, torch.zeros_like(al))
            with torch.no_grad():
                include = torch.cumprod(1 - al, -1) > 1e-4
            al = torch.where(include, al, torch.zeros_like(al))
            cp = torch.cumprod(1 - al, -1)
            Tex = torch.cat([torch.ones_like(cp[:, :1]), cp[:, :-1]], -1)
            w = al * Tex                                     # [P,M]
            Tf = cp[:, -1:] if cp.shape[1] else torch.ones(d.shape[0], 1, dtype=f64)
            rf.append(w @ f + Tf * bg)
            a = 1 - Tf
            dsum = (w * z[None]).sum(-1, keepdim=True)
            rd.append(torch.where(a > 0, dsum / a.clamp(min=1e-300), torch.zeros_like(a)))
            ra.append(a)
        outs_f.append(torch.cat(rf).reshape(height, width, D))
        outs_d.append(torch.cat(rd).reshape(height, width, 1))
        outs_a.append(torch.cat(ra).reshape(height, width, 1))
    return torch.stack(outs_f), torch.stack(outs_d), torch.stack(outs_a)
