"""2D-track / reprojected-depth rendering trick (Shape-of-Motion style).

Render the *reference* camera (the video camera of the queries' frame q) with the Gaussians at
their pose at q, each carrying as a 3-channel feature its frame-t position expressed in camera
t's frame. The alpha-normalised feature at a query pixel p_k^q is the 3D point (camera t) that
the model says p_k^q moved to; projecting it with K_t gives the predicted track, its z the
reprojected depth (drops_core.motion.objective calls this once per query frame).
"""

from __future__ import annotations

from collections.abc import Callable

import torch
from torch import Tensor

from .losses import sample_map


def world_to_camera(points: Tensor, w2c: Tensor) -> Tensor:
    """points [N, 3] world -> [N, 3] camera (w2c [4, 4])."""
    return points @ w2c[:3, :3].T + w2c[:3, 3]


def render_track_features(
    render_fn: Callable,
    means_ref: Tensor,
    quats_ref: Tensor,
    scales: Tensor,
    opacities: Tensor,
    means_t: Tensor,
    K_ref: Tensor,
    w2c_ref: Tensor,
    w2c_t: Tensor,
    width: int,
    height: int,
    eps: float = 1e-6,
) -> tuple[Tensor, Tensor]:
    """-> (feature_map [H, W, 3] camera-t coordinates, alpha [H, W, 1]).

    means_ref/quats_ref [N, 3]/[N, 4]: Gaussians at the reference frame; scales [N, 3] or [N];
    opacities [N]; means_t [N, 3]: the same Gaussians at frame t (world).  ``render_fn`` has
    the ``drops_core.render.rasterize`` signature.  The feature map is divided by alpha
    (where alpha > eps) so it is a point, not an alpha-weighted point.
    """
    if scales.dim() == 1:
        scales = scales[:, None].expand(-1, 3)
    feat = world_to_camera(means_t, w2c_t)  # [N, 3]
    out = render_fn(means_ref, quats_ref, scales, opacities, feat, K_ref, w2c_ref, width, height)
    f, a = out.features[0], out.alpha[0]  # [H, W, 3], [H, W, 1]
    f = torch.where(a > eps, f / a.clamp(min=eps), torch.zeros_like(f))
    return f, a


def project(points_cam: Tensor, K: Tensor, eps: float = 1e-6) -> tuple[Tensor, Tensor]:
    """Camera points [K, 3] -> (pixels [K, 2] scene convention, z [K])."""
    z = points_cam[:, 2]
    uvw = points_cam @ K.T  # [K, 3]
    xy = uvw[:, :2] / z.clamp(min=eps)[:, None]
    return xy, z


def predicted_tracks(feature_map: Tensor, K_t: Tensor, query_xy: Tensor) -> tuple[Tensor, Tensor]:
    """Sample the camera-t point map [H, W, 3] at query pixels [K, 2] (the reference frame, bilinear)
    and project with K_t [3, 3] -> (xy [K, 2] predicted frame-t pixels, z [K] camera-t depth)."""
    pts = sample_map(feature_map, query_xy)  # [K, 3]
    return project(pts, K_t)
