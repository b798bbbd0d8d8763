"""The DRoPS motion losses (paper Sec. 3.3), one small function each; their weights are the stage's
``weights`` params (drops_core.params.dmp_fit.LossWeights).

Units: images in [0, 1]; pixel coordinates in the scene convention (centre of the
top-left pixel is (0, 0)); depths in metres; isometry distances in units of the
neighbour structure's ``length_scale`` (default in the trainer: the canonical bbox
diagonal, so beta and the lambdas do not depend on the scene's metric scale).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F
from torch import Tensor

from drops_core.metrics.image import ssim

from . import isometry_kernel
from .isometry_kernel import isometry_sum
from .neighbours import Neighbours


def _masked_mean(x: Tensor, w: Tensor) -> Tensor:
    return (x * w).sum() / w.sum().clamp(min=1e-12)


def photometric_loss(pred: Tensor, gt: Tensor, mask: Tensor | None = None, *, ssim_weight: float) -> Tensor:
    """L1 + ssim_weight * (1 - SSIM) of images [H, W, 3]; ``mask`` [H, W] restricts both means."""
    l1 = (pred - gt).abs()
    if mask is None:
        loss = l1.mean()
    else:
        m = mask.to(l1.dtype)[..., None].expand_as(l1)
        loss = _masked_mean(l1, m)
    if ssim_weight:
        loss = loss + ssim_weight * (1.0 - ssim(pred, gt, mask=mask))
    return loss


def track_loss(
    pred_xy: Tensor, gt_xy: Tensor, visible: Tensor | None = None, confidence: Tensor | None = None, scale: float = 1.0
) -> Tensor:
    """Weighted mean over K tracks of ||pred - gt||_1 / scale (pixels by default).

    pred_xy, gt_xy [K, 2]; visible [K] bool; confidence [K] in [0, 1].  Weight
    w_k = visible_k * confidence_k; zero if no track has weight.
    """
    w = torch.ones(pred_xy.shape[0], device=pred_xy.device, dtype=pred_xy.dtype)
    if visible is not None:
        w = w * visible.to(w.dtype)
    if confidence is not None:
        w = w * confidence.to(w.dtype)
    err = (pred_xy - gt_xy).abs().sum(-1) / scale  # [K]
    return _masked_mean(err, w)


def depth_loss(
    pred_depth: Tensor, gt_depth: Tensor, pred_alpha: Tensor, gt_mask: Tensor, alpha_thresh: float = 0.5
) -> Tensor:
    """Mean |pred - gt| over M_FG = gt_mask & (pred_alpha > alpha_thresh) & (gt_depth > 0).

    All maps [H, W] or [H, W, 1]; pred_depth is the rasteriser's alpha-normalised depth.
    """
    pd, gd, pa = (
        pred_depth.reshape(gt_mask.shape[:2]),
        gt_depth.reshape(gt_mask.shape[:2]),
        pred_alpha.reshape(gt_mask.shape[:2]),
    )
    m = (gt_mask.reshape(pd.shape).bool() & (pa > alpha_thresh) & (gd > 0)).to(pd.dtype)
    return _masked_mean((pd - gd).abs(), m)


def sample_map(img: Tensor, xy: Tensor) -> Tensor:
    """Bilinear sample of img [H, W, C] (or [H, W]) at scene-convention pixels xy [K, 2]
    -> [K, C] (or [K]); zero outside the image."""
    squeeze = img.dim() == 2
    im = img[..., None] if squeeze else img
    H, W = im.shape[:2]
    gx = xy[:, 0] / max(W - 1, 1) * 2 - 1
    gy = xy[:, 1] / max(H - 1, 1) * 2 - 1
    grid = torch.stack([gx, gy], dim=-1).to(im.dtype)[None, :, None]  # [1, K, 1, 2]
    out = F.grid_sample(
        im.permute(2, 0, 1)[None], grid, mode="bilinear", padding_mode="zeros", align_corners=True
    )  # [1, C, K, 1]
    out = out[0, :, :, 0].T  # [K, C]
    return out[:, 0] if squeeze else out


def sample_depth(depth: Tensor, xy: Tensor, min_valid_weight: float = 0.5) -> tuple[Tensor, Tensor]:
    """Depth [H, W] (0 = invalid) at pixels xy [K, 2] -> (depth [K], valid [K] bool).

    Normalised bilinear interpolation over the valid neighbours only; a sample is valid
    when the bilinear weight of valid neighbours is >= ``min_valid_weight`` (so invalid
    zeros never pull the value down, and samples outside the image are invalid).
    """
    d = depth.reshape(depth.shape[0], depth.shape[1])
    v = (d > 0).to(d.dtype)
    num = sample_map(d * v, xy)
    den = sample_map(v, xy)
    valid = den >= min_valid_weight
    return torch.where(valid, num / den.clamp(min=1e-12), torch.zeros_like(num)), valid


def reprojected_depth_loss(
    pred_z: Tensor,
    gt_depth_map: Tensor,
    tracked_xy: Tensor,
    visible: Tensor | None = None,
    confidence: Tensor | None = None,
    min_valid_weight: float = 0.5,
) -> Tensor:
    """Mean over tracks of |D_t[p_k^t] - z_k|.

    pred_z [K]: camera-t z of the point rendered at the query pixel in frame 0;
    gt_depth_map [H, W] (or [H, W, 1]) frame-t depth, 0 = invalid; tracked_xy [K, 2] p_k^t.
    Tracks that are not visible or land on invalid depth are skipped.
    """
    gt, valid = sample_depth(gt_depth_map, tracked_xy, min_valid_weight)
    w = valid.to(pred_z.dtype)
    if visible is not None:
        w = w * visible.to(w.dtype)
    if confidence is not None:
        w = w * confidence.to(w.dtype)
    return _masked_mean((gt.detach() - pred_z).abs(), w)


def neighbour_distances(means: Tensor, nb: Neighbours) -> Tensor:
    """||mu_i - mu_j|| for every (anchor i, neighbour j) of ``nb``: means [N, 3] -> [P, k] (metres).

    The canonical distances are constant during a fit: compute them once and pass them as ``d0``."""
    return (means[nb.anchors[:, None]] - means[nb.index]).norm(dim=-1)


def _isometry(means_canon: Tensor, means_t: Tensor, nb: Neighbours, d0: Tensor | None = None) -> Tensor:
    """The isometry sum over the pairs of ``nb`` divided by |P| and the length scale: by the C++ kernel
    (drops_core.motion.isometry_kernel) where it is usable, else by :func:`isometry_sum_torch` (the reference)."""
    if nb.k == 0 or nb.anchors.numel() == 0:
        return means_t.sum() * 0.0
    if d0 is None:
        d0 = neighbour_distances(means_canon, nb)  # [P, k]
    total = isometry_sum(means_t, nb, d0) if isometry_kernel.usable(means_t) else isometry_sum_torch(means_t, nb, d0)
    return total / (nb.anchors.numel() * nb.length_scale)


def isometry_sum_torch(means_t: Tensor, nb: Neighbours, d0: Tensor) -> Tensor:
    """Σ_(a, j) w_aj |d0_aj − ||μ_i − μ_j|| | over the pairs of ``nb`` (i its anchor) in torch: means_t [N, 3],
    d0 [P, k] -> 0-dim (units of d0)."""
    posed_distances = neighbour_distances(means_t, nb)  # [P, k]
    return (nb.weight * (d0 - posed_distances).abs()).sum()


def coarse_isometry_loss(means_canon: Tensor, means_t: Tensor, nb: Neighbours, d0: Tensor | None = None) -> Tensor:
    """sum_{i in P, j in NN(i)} w_ij / |P| * | ||mu_i - mu_j|| - ||mu_i^t - mu_j^t|| |.

    means [N, 3]; ``nb`` from ``build_coarse_neighbours`` (DINO cosine weights, 1 without
    features).  Distances in units of ``nb.length_scale``; the sum over neighbours is
    divided by the number of anchors only, as in the paper.  ``d0``: the precomputed
    canonical distances (``neighbour_distances(means_canon, nb)``), else computed here.
    """
    return _isometry(means_canon, means_t, nb, d0)


def dense_isometry_loss(means_canon: Tensor, means_t: Tensor, nb: Neighbours, d0: Tensor | None = None) -> Tensor:
    """Same sum over every Gaussian and its k nearest neighbours (the paper: 200), weights exp(-beta d^2).

    The paper's beta (2000) is in its (unnormalised) scene units; here d is measured in units of
    ``nb.length_scale`` (the trainer passes the canonical bbox diagonal), i.e. with beta = 2000 weight 1/e at
    d = 0.022 diagonals.  Pass ``length_scale=1`` to ``build_dense_neighbours`` for metres.
    ``d0`` as for :func:`coarse_isometry_loss`.
    """
    return _isometry(means_canon, means_t, nb, d0)


def rigidity_loss(quats_t: Tensor, nb: Neighbours) -> Tensor:
    """sum_{i in P, j in NN(i)} w_ij / |P| * ||q_i^t - q_j^t||_1 (sign-invariant: q ~ -q).

    quats_t [N, 4] unit quaternions (the DMP's rotations).
    """
    if nb.k == 0 or nb.anchors.numel() == 0:
        return quats_t.sum() * 0.0
    qi = quats_t[nb.anchors][:, None]  # [P, 1, 4]
    qj = quats_t[nb.index]  # [P, k, 4]
    d = torch.minimum((qi - qj).abs().sum(-1), (qi + qj).abs().sum(-1))
    return (nb.weight * d).sum() / nb.anchors.numel()


def anchor_loss(means_0: Tensor, means_canon: Tensor, length_scale: float) -> Tensor:
    """Mean over Gaussians of ||mu_i^0 - mu_i||_1 / length_scale: the frame-0 pose against the canonical model it was
    built from (the pre-scan shows the object in the pose of the video's first frame). means [N, 3]."""
    return (means_0 - means_canon).abs().sum(-1).mean() / length_scale


def silhouette_loss(pred_alpha: Tensor, gt_mask: Tensor) -> Tensor:
    """Mean over the image of |alpha - mask|: the rendered coverage [H, W] or [H, W, 1] against the GT foreground
    mask [H, W] (both in [0, 1]; unitless)."""
    return (pred_alpha.reshape(gt_mask.shape) - gt_mask.to(pred_alpha.dtype)).abs().mean()


def temporal_loss(
    means_t: Tensor, means_before: Tensor | None, means_after: Tensor | None, length_scale: float
) -> Tensor:
    """Mean over Gaussians of ||mu_t - (mu_{t-1} + mu_{t+1}) / 2||_1 / length_scale (the discrete acceleration;
    at the clip's ends, ||mu_t - mu_{t±1}||_1 of the one neighbour). means [N, 3]; the neighbours are given without
    gradient (a smoothness pull on frame t only)."""
    neighbours = [m for m in (means_before, means_after) if m is not None]
    if not neighbours:
        return means_t.sum() * 0.0
    target = sum(neighbours) / len(neighbours)
    return (means_t - target).abs().sum(-1).mean() / length_scale
