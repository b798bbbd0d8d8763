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

from drops_core.quaternion import quat_to_matrix

from .conventions import GSPLAT_PIXEL_OFFSET

EXTENT_SIGMAS = 3.33
NEAR_PLANE = 0.01
FAR_PLANE = 1e10
EPS2D = 0.3


@dataclass
class Projected:
    means2d: Tensor  # [C, N, 2] scene pixel coordinates (in the autograd graph)
    conics: Tensor  # [C, N, 3] (a, b, c) of the inverse 2D covariance
    depths: Tensor  # [C, N] camera-space z
    radii: Tensor  # [C, N, 2] int32 half-extent in px; 0 = culled
    covars2d: Tensor  # [C, N, 2, 2] 2D covariance incl. eps2d


def covariance_3d(quats: Tensor, scales: Tensor) -> Tensor:
    """World covariance R S S^T R^T [N, 3, 3] from quats [N, 4] and std-devs [N, 3]."""
    M = quat_to_matrix(quats, eps=None) * scales[:, None, :]  # [N, 3, 3]
    return M @ M.transpose(-1, -2)


def project_gaussians(
    means: Tensor,  # [N, 3] world
    quats: Tensor,  # [N, 4] (w, x, y, z)
    scales: Tensor,  # [N, 3]
    K: Tensor,  # [C, 3, 3] scene convention
    w2c: Tensor,  # [C, 4, 4]
    width: int,
    height: int,
    eps2d: float = EPS2D,
    near_plane: float = NEAR_PLANE,
    far_plane: float = FAR_PLANE,
) -> Projected:
    """Project N Gaussians into C cameras: 2D means, conics, depths and integer radii (0 = culled).

    Written component-wise (no batched 3x3 matmuls): much faster on CPU for large N."""
    R = quat_to_matrix(quats, eps=None)  # [N, 3, 3]
    M = [[R[:, i, k] * scales[:, k] for k in range(3)] for i in range(3)]  # M = R S, [N] each
    Rc = w2c[:, :3, :3]  # [C, 3, 3]
    tc = w2c[:, :3, 3]  # [C, 3]
    mc = torch.einsum("cij,nj->cni", Rc, means) + tc[:, None, :]  # [C, N, 3]
    x, y, z = mc.unbind(-1)  # [C, N]
    valid_z = (z > near_plane) & (z < far_plane)
    zs = torch.where(valid_z, z, torch.ones_like(z))  # safe divisor for culled ones

    fx, fy = K[:, 0, 0, None], K[:, 1, 1, None]  # [C, 1]
    cx, cy = K[:, 0, 2, None], K[:, 1, 2, None]
    rz = 1.0 / zs
    ux, uy = _clamped_tangents(x, y, rz, fx, fy, cx, cy, width, height)
    a, b, d = _ewa_covariance_2d(Rc, M, fx, fy, rz, ux, uy, eps2d)
    det_raw = a * d - b * b
    det = det_raw.clamp(min=1e-10)
    conics = torch.stack([d / det, -b / det, a / det], dim=-1)  # [C, N, 3]
    cov2d = torch.stack([a, b, b, d], dim=-1).reshape(a.shape + (2, 2))

    means2d = torch.stack([fx * x * rz + cx, fy * y * rz + cy], dim=-1)  # [C, N, 2]
    radii = _radii(a, d, det, det_raw, means2d, valid_z, width, height)
    return Projected(means2d=means2d, conics=conics, depths=z, radii=radii, covars2d=cov2d)


def _clamped_tangents(x, y, rz, fx, fy, cx, cy, width: int, height: int) -> tuple[Tensor, Tensor]:
    """x/z and y/z [C, N] clamped to the frustum plus a 0.3 tan(fov) margin (where the Jacobian is evaluated)."""
    # gsplat's clamp limits are written for its own principal point (+0.5 px).
    cxg, cyg = cx + GSPLAT_PIXEL_OFFSET, cy + GSPLAT_PIXEL_OFFSET
    tan_fovx, tan_fovy = 0.5 * width / fx, 0.5 * height / fy
    lim_x_pos = (width - cxg) / fx + 0.3 * tan_fovx
    lim_x_neg = cxg / fx + 0.3 * tan_fovx
    lim_y_pos = (height - cyg) / fy + 0.3 * tan_fovy
    lim_y_neg = cyg / fy + 0.3 * tan_fovy
    ux = torch.maximum(torch.minimum(x * rz, lim_x_pos), -lim_x_neg)  # clamped x/z
    uy = torch.maximum(torch.minimum(y * rz, lim_y_pos), -lim_y_neg)
    return ux, uy


def _ewa_covariance_2d(Rc, M, fx, fy, rz, ux, uy, eps2d: float) -> tuple[Tensor, Tensor, Tensor]:
    """The 2D covariance entries (a, b, d) [C, N] of [[a, b], [b, d]], each diagonal blurred by ``eps2d`` px^2.

    cov2d = J Rc Sigma Rc^T J^T = A A^T with A = J Rc M (2 x 3 per Gaussian and camera), M = R S given as
    nested lists of [N] columns, J = [[fx/z, 0, -fx ux/z], [0, fy/z, -fy uy/z]]."""
    Rcc = [[Rc[:, i, l, None] for l in range(3)] for i in range(3)]  # [C, 1] each
    T0 = [fx * rz * (Rcc[0][l] - ux * Rcc[2][l]) for l in range(3)]  # [C, N] each
    T1 = [fy * rz * (Rcc[1][l] - uy * Rcc[2][l]) for l in range(3)]
    A0 = [T0[0] * M[0][k] + T0[1] * M[1][k] + T0[2] * M[2][k] for k in range(3)]
    A1 = [T1[0] * M[0][k] + T1[1] * M[1][k] + T1[2] * M[2][k] for k in range(3)]
    a = A0[0] * A0[0] + A0[1] * A0[1] + A0[2] * A0[2] + eps2d
    b = A0[0] * A1[0] + A0[1] * A1[1] + A0[2] * A1[2]
    d = A1[0] * A1[0] + A1[1] * A1[1] + A1[2] * A1[2] + eps2d
    return a, b, d


@torch.no_grad()
def _radii(a, d, det, det_raw, means2d, valid_z, width: int, height: int) -> Tensor:
    """int32 half-extents [C, N, 2] in px (ceil of 3.33 sigma per axis); 0 for splats that are behind the camera,
    degenerate, non-finite or entirely off the image."""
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
    return radii.to(torch.int32)
