"""EWA projection of 3D Gaussians to 2D splats (pure torch, differentiable).

Matches gsplat's ``fully_fused_projection`` (pinhole, "classic"): world -> camera with a
world-to-camera 4x4 ``w2c`` (OpenCV axes: x right, y down, z forward), Jacobian of the
perspective map evaluated at x/z, y/z clamped to the frustum plus a 0.3*tan(fov) margin
(1.3 tan-fov when the principal point is centred), +eps2d px^2 blur, radius = ceil(3.33
sigma) per axis, near/far culling.  Output 2D positions are in the *scene* pixel
convention (centre of the top-left pixel at (0, 0)); see conventions.py.
"""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor

from .conventions import GSPLAT_PIXEL_OFFSET

EXTENT_SIGMAS = 3.33
NEAR_PLANE = 0.01
FAR_PLANE = 1e10
EPS2D = 0.3


@dataclass
class Projected:
    means2d: Tensor  # [C, N, 2] scene pixel coordinates (in the autograd graph)
    conics: Tensor   # [C, N, 3] (a, b, c) of the inverse 2D covariance
    depths: Tensor   # [C, N] camera-space z
    radii: Tensor    # [C, N, 2] int32 half-extent in px; 0 = culled
    covars2d: Tensor  # [C, N, 2, 2] 2D covariance incl. eps2d


def quat_to_rotmat(quats: Tensor) -> Tensor:
    """(w, x, y, z) quaternions [N, 4], not necessarily normalised -> rotations [N, 3, 3]."""
    q = quats / quats.norm(dim=-1, keepdim=True)
    w, x, y, z = q.unbind(-1)
    R = torch.stack([
        1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
        2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
        2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
    ], dim=-1)
    return R.reshape(q.shape[:-1] + (3, 3))


def covariance_3d(quats: Tensor, scales: Tensor) -> Tensor:
    """World covariance R S S^T R^T [N, 3, 3] from quats [N, 4] and std-devs [N, 3]."""
    M = quat_to_rotmat(quats) * scales[:, None, :]  # [N, 3, 3]
    return M @ M.transpose(-1, -2)


def project_gaussians(
    means: Tensor,    # [N, 3] world
    quats: Tensor,    # [N, 4] (w, x, y, z)
    scales: Tensor,   # [N, 3]
    K: Tensor,        # [C, 3, 3] scene convention
    w2c: Tensor,      # [C, 4, 4]
    width: int,
    height: int,
    eps2d: float = EPS2D,
    near_plane: float = NEAR_PLANE,
    far_plane: float = FAR_PLANE,
) -> Projected:
    cov = covariance_3d(quats, scales)                      # [N, 3, 3]
    Rc = w2c[:, :3, :3]                                     # [C, 3, 3]
    tc = w2c[:, :3, 3]                                      # [C, 3]
    mc = torch.einsum("cij,nj->cni", Rc, means) + tc[:, None, :]  # [C, N, 3]
    covc = torch.einsum("cij,njk,clk->cnil", Rc, cov, Rc)   # [C, N, 3, 3]
    x, y, z = mc.unbind(-1)                                 # [C, N]
    valid_z = (z > near_plane) & (z < far_plane)
    zs = torch.where(valid_z, z, torch.ones_like(z))        # safe divisor for culled ones

    fx, fy = K[:, 0, 0, None], K[:, 1, 1, None]             # [C, 1]
    cx, cy = K[:, 0, 2, None], K[:, 1, 2, None]
    # gsplat's clamp limits are written for its own principal point (+0.5 px).
    cxg, cyg = cx + GSPLAT_PIXEL_OFFSET, cy + GSPLAT_PIXEL_OFFSET
    tan_fovx, tan_fovy = 0.5 * width / fx, 0.5 * height / fy
    lim_x_pos = (width - cxg) / fx + 0.3 * tan_fovx
    lim_x_neg = cxg / fx + 0.3 * tan_fovx
    lim_y_pos = (height - cyg) / fy + 0.3 * tan_fovy
    lim_y_neg = cyg / fy + 0.3 * tan_fovy
    tx = zs * torch.maximum(torch.minimum(x / zs, lim_x_pos), -lim_x_neg)
    ty = zs * torch.maximum(torch.minimum(y / zs, lim_y_pos), -lim_y_neg)

    zero = torch.zeros_like(zs)
    J = torch.stack([fx / zs, zero, -fx * tx / (zs * zs),
                     zero, fy / zs, -fy * ty / (zs * zs)], dim=-1).reshape(z.shape + (2, 3))
    cov2d = J @ covc @ J.transpose(-1, -2)                  # [C, N, 2, 2]
    eye = torch.eye(2, dtype=cov2d.dtype, device=cov2d.device)
    cov2d = cov2d + eps2d * eye
    a, b, d = cov2d[..., 0, 0], 0.5 * (cov2d[..., 0, 1] + cov2d[..., 1, 0]), cov2d[..., 1, 1]
    det_raw = a * d - b * b
    det = det_raw.clamp(min=1e-10)
    conics = torch.stack([d / det, -b / det, a / det], dim=-1)  # [C, N, 3]

    means2d = torch.stack([fx * x / zs + cx, fy * y / zs + cy], dim=-1)  # [C, N, 2]

    with torch.no_grad():
        half = 0.5 * (a + d)
        v1 = half + torch.sqrt((half * half - det).clamp(min=0.01))
        r1 = EXTENT_SIGMAS * torch.sqrt(v1)
        rx = torch.ceil(torch.minimum(EXTENT_SIGMAS * torch.sqrt(a), r1))
        ry = torch.ceil(torch.minimum(EXTENT_SIGMAS * torch.sqrt(d), r1))
        mxg = means2d[..., 0] + GSPLAT_PIXEL_OFFSET
        myg = means2d[..., 1] + GSPLAT_PIXEL_OFFSET
        inside = (mxg + rx > 0) & (mxg - rx < width) & (myg + ry > 0) & (myg - ry < height)
        keep = valid_z & (det_raw > 0) & inside & torch.isfinite(rx) & torch.isfinite(ry)
        radii = torch.stack([rx, ry], dim=-1)
        radii = torch.where(keep[..., None], radii.clamp(max=2**30), torch.zeros_like(radii))
        radii = radii.to(torch.int32)
    return Projected(means2d=means2d, conics=conics, depths=z, radii=radii, covars2d=cov2d)
