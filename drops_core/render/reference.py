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
    """(w, x, y, z) [N, 4] -> [N, 3, 3], its own formula (kept apart from drops_core.quaternion on purpose)."""
    q = q / torch.sqrt((q * q).sum(-1, keepdim=True))
    w, x, y, z = q[:, 0], q[:, 1], q[:, 2], q[:, 3]
    rows = [
        [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
        [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
        [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
    ]
    return torch.stack([torch.stack(r, -1) for r in rows], -2)


def rasterize_reference(
    means,
    quats,
    scales,
    opacities,
    features,
    K,
    w2c,
    width,
    height,
    background=None,
    eps2d=0.3,
    near_plane=0.01,
    far_plane=1e10,
    pixel_chunk=4096,
):
    """Same signature/outputs as :func:`drops_core.render.rasterize` (features, depth, alpha),
    returned as a tuple of [C,H,W,D], [C,H,W,1], [C,H,W,1] float64 tensors."""
    f64 = torch.float64
    means, quats, scales, opacities, features = (t.to(f64) for t in (means, quats, scales, opacities, features))
    K, w2c = K.to(f64).reshape(-1, 3, 3), w2c.to(f64).reshape(-1, 4, 4)
    N, D = features.shape
    bg = torch.zeros(D, dtype=f64) if background is None else background.to(f64)
    R = _rotmat(quats)
    S = torch.diag_embed(scales)
    cov = R @ S @ S @ R.transpose(1, 2)  # [N,3,3]
    outs_f, outs_d, outs_a = [], [], []
    ys, xs = torch.meshgrid(torch.arange(height, dtype=f64), torch.arange(width, dtype=f64), indexing="ij")
    pix = torch.stack([xs.reshape(-1), ys.reshape(-1)], -1)  # [P,2] scene convention
    for c in range(K.shape[0]):
        idx, z, conic, mu = _project(means, cov, K[c], w2c[c], width, height, eps2d, near_plane, far_plane)
        o = opacities[idx]
        f = features[idx]
        rf, rd, ra = [], [], []
        for p0 in range(0, pix.shape[0], pixel_chunk):
            colour, depth, alpha = _composite(pix[p0 : p0 + pixel_chunk], mu, conic, o, f, z, bg)
            rf.append(colour)
            rd.append(depth)
            ra.append(alpha)
        outs_f.append(torch.cat(rf).reshape(height, width, D))
        outs_d.append(torch.cat(rd).reshape(height, width, 1))
        outs_a.append(torch.cat(ra).reshape(height, width, 1))
    return torch.stack(outs_f), torch.stack(outs_d), torch.stack(outs_a)


def _project(means, cov, K, w2c, width, height, eps2d, near_plane, far_plane):
    """One camera: the indices of the Gaussians between the planes sorted by depth, their z [M], conics
    (inverse 2D covariances) [M,2,2] and 2D means [M,2] in the scene pixel convention."""
    f64 = torch.float64
    Rw, tw = w2c[:3, :3], w2c[:3, 3]
    p = means @ Rw.T + tw  # [N,3]
    sel = (p[:, 2] > near_plane) & (p[:, 2] < far_plane)
    idx = torch.nonzero(sel).squeeze(1)
    p, cv = p[idx], Rw @ cov[idx] @ Rw.T
    z = p[:, 2]
    order = torch.sort(z.detach(), stable=True).indices
    idx, p, cv, z = idx[order], p[order], cv[order], z[order]
    fx, fy, cx, cy = K[0, 0], K[1, 1], K[0, 2], K[1, 2]
    # Jacobian clamp, written for gsplat's principal point (scene + 0.5)
    cxg, cyg = cx + 0.5, cy + 0.5
    lxp = (width - cxg) / fx + 0.3 * 0.5 * width / fx
    lxn = cxg / fx + 0.3 * 0.5 * width / fx
    lyp = (height - cyg) / fy + 0.3 * 0.5 * height / fy
    lyn = cyg / fy + 0.3 * 0.5 * height / fy
    u = torch.minimum(torch.maximum(p[:, 0] / z, -lxn), lxp)
    v = torch.minimum(torch.maximum(p[:, 1] / z, -lyn), lyp)
    J = torch.stack([torch.stack([fx / z, 0 * z, -fx * u / z], -1), torch.stack([0 * z, fy / z, -fy * v / z], -1)], -2)
    cov2 = J @ cv @ J.transpose(1, 2) + eps2d * torch.eye(2, dtype=f64)
    conic = torch.linalg.inv(cov2)  # [M,2,2]
    mu = torch.stack([fx * p[:, 0] / z + cx, fy * p[:, 1] / z + cy], -1)  # [M,2]
    return idx, z, conic, mu


def _composite(pix, mu, conic, o, f, z, bg):
    """Front-to-back alpha compositing of the depth-sorted splats at the pixel centres ``pix`` [P,2]:
    (colour [P,D] including the background, depth [P,1] normalised by alpha, alpha [P,1])."""
    d = mu[None, :, :] - pix[:, None, :]  # [P,M,2]
    sig = 0.5 * torch.einsum("pmi,mij,pmj->pm", d, conic, d)
    al = torch.clamp(o[None] * torch.exp(-sig), max=0.999)
    al = torch.where((sig >= 0) & (al >= 1.0 / 255.0), al, torch.zeros_like(al))
    with torch.no_grad():
        include = torch.cumprod(1 - al, -1) > 1e-4
    al = torch.where(include, al, torch.zeros_like(al))
    cp = torch.cumprod(1 - al, -1)
    Tex = torch.cat([torch.ones_like(cp[:, :1]), cp[:, :-1]], -1)
    w = al * Tex  # [P,M]
    Tf = cp[:, -1:] if cp.shape[1] else torch.ones(d.shape[0], 1, dtype=torch.float64)
    a = 1 - Tf
    dsum = (w * z[None]).sum(-1, keepdim=True)
    return w @ f + Tf * bg, torch.where(a > 0, dsum / a.clamp(min=1e-300), torch.zeros_like(a)), a
