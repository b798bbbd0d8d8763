"""Rigid motion of 3D point tracks: weighted Procrustes, and per-Gaussian motion interpolated from nearby tracks.

Used twice, with the same code: the *motion oracle* (each canonical Gaussian follows the rigid motion of its nearest
ground-truth tracks: the best a per-Gaussian rigid motion model can do with this canonical model) and the *warm
start* of the motion fit (the same interpolation from 2D tracks lifted to 3D with the video depth).

Conventions: points in world metres; a rigid motion maps x -> R x + t; per-Gaussian motions are returned in the
motion models' parametrisation about a centre c (``deform``): mu_t = R (mu - c) + c + dt, so dt = R c + t - c.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import torch
from scipy.spatial import cKDTree
from torch import Tensor

from drops_core.quaternion import quat_from_matrix


def weighted_procrustes(src: Tensor, dst: Tensor, weight: Tensor, prior: float = 1e-3) -> tuple[Tensor, Tensor]:
    """Rigid (R [B, 3, 3], t [B, 3]) minimising sum_k w_k ||R src_k + t - dst_k||^2, batched.

    src, dst [B, k, 3]; weight [B, k] >= 0. Kabsch with the reflection fix. ``prior`` adds prior * (weighted spread
    of src) * I to the cross-covariance, which pulls an ill-posed rotation (fewer than three non-collinear
    weighted points) towards the identity and leaves a well-posed one practically unchanged. A batch row with no
    weight gets the identity.
    """
    w = weight.clamp(min=0)[..., None]  # [B, k, 1]
    wsum = w.sum(1).clamp(min=1e-12)  # [B, 1]
    src_mean = (w * src).sum(1) / wsum  # [B, 3]
    dst_mean = (w * dst).sum(1) / wsum
    a, b = src - src_mean[:, None], dst - dst_mean[:, None]
    cov = torch.einsum("bki,bkj->bij", w * b, a)  # [B, 3, 3]: sum w b a^T
    spread = (w * a * a).sum((1, 2)) / wsum[:, 0]  # [B]
    eye = torch.eye(3, dtype=src.dtype, device=src.device)
    cov = cov + (prior * spread + 1e-12)[:, None, None] * eye
    u, _, vh = torch.linalg.svd(cov)
    d = torch.sign(torch.linalg.det(u @ vh))
    fix = torch.diag_embed(torch.stack([torch.ones_like(d), torch.ones_like(d), d], -1))
    rot = u @ fix @ vh
    empty = weight.clamp(min=0).sum(1) <= 0
    rot = torch.where(empty[:, None, None], eye.expand_as(rot), rot)
    trans = dst_mean - torch.einsum("bij,bj->bi", rot, src_mean)
    trans = torch.where(empty[:, None], torch.zeros_like(trans), trans)
    return rot, trans


@dataclass
class TrackMotion:
    """Per-Gaussian rigid motion over T frames: rot [T, N, 3, 3], trans [T, N, 3] (x -> R x + t, world metres),
    support [T, N] = the summed kernel weight of the tracks behind each estimate (0 = none)."""

    rot: Tensor
    trans: Tensor
    support: Tensor

    def apply(self, points: Tensor) -> Tensor:
        """Points [N, 3] (frame 0) -> [T, N, 3] moved by each frame's motion."""
        return torch.einsum("tnij,nj->tni", self.rot, points.to(self.rot)) + self.trans

    def as_deform(self, center: Tensor) -> tuple[Tensor, Tensor]:
        """(dq [T, N, 4] unit (w, x, y, z), translation dt [T, N, 3]) about ``center`` (see the module docstring)."""
        c = center.to(self.rot)
        translation = torch.einsum("tnij,j->tni", self.rot, c) + self.trans - c
        return quat_from_matrix(self.rot), translation


def local_rigid(
    points: Tensor,
    src: Tensor,
    dst: Tensor,
    weight: Tensor,
    k: int = 16,
    sigma_rank: int = 4,
    robust_scale: float | None = None,
    robust_iterations: int = 2,
    prior: float = 1e-3,
) -> tuple[Tensor, Tensor, Tensor]:
    """The rigid motion near each of N ``points`` from M correspondences src -> dst ([M, 3] each, weight [M] > 0).

    Each point takes the weighted Procrustes motion of its ``k`` nearest ``src`` points, weighted by
    exp(-d^2 / (2 s^2)) where d is the distance to the point and s the distance to its ``sigma_rank``-th nearest
    (adaptive to the density). With ``robust_scale`` (metres) the fit is re-weighted ``robust_iterations`` times by
    1 / (1 + (r / robust_scale)^2) of each correspondence's residual r, so a neighbourhood spanning two rigid parts
    follows the part that explains most of it. ``prior``: the rotation prior of :func:`weighted_procrustes`.
    float64 in -> (rot [N, 3, 3], trans [N, 3], support [N]).
    """
    N, kk = points.shape[0], min(k, src.shape[0])
    dist, nn = cKDTree(src.numpy()).query(points.numpy(), k=kk)
    dist, nn = torch.from_numpy(np.asarray(dist).reshape(N, kk)), torch.from_numpy(np.asarray(nn).reshape(N, kk))
    s = dist[:, min(sigma_rank, kk) - 1].clamp(min=1e-9)[:, None]
    w = weight[nn] * torch.exp(-0.5 * (dist / s) ** 2)  # [N, kk]
    a, b = src[nn], dst[nn]
    rot, trans = weighted_procrustes(a, b, w, prior)
    for _ in range(robust_iterations if robust_scale else 0):
        res = (torch.einsum("nij,nkj->nki", rot, a) + trans[:, None] - b).norm(dim=-1)
        rot, trans = weighted_procrustes(a, b, w / (1.0 + (res / robust_scale) ** 2), prior)
    return rot, trans, w.sum(1)


def motion_from_tracks(
    points: Tensor,
    tracks_xyz: Tensor,
    weight: Tensor,
    k: int = 16,
    sigma_rank: int = 4,
    robust_scale: float | None = None,
    robust_iterations: int = 2,
    prior: float = 1e-3,
) -> TrackMotion:
    """Rigid motion of each of N ``points`` (their frame-0 positions) from K 3D tracks, frame by frame.

    tracks_xyz [T, K, 3]: track positions (frame 0 = where the tracks start, compared with ``points``); weight
    [T, K] >= 0: trust in track k at frame t (0 = unobserved; a track with weight 0 at frame 0 is not used).
    At each frame the points take :func:`local_rigid` of the tracks observed at both frames (frame 0 -> t,
    weight w_0 w_t). ``prior`` >> 1e-3 shrinks noisy local rotations towards the identity (for estimated tracks,
    whose few, noisy neighbours give rotations that a long lever arm turns into large position errors).
    Computation in float64; returned in float32.
    """
    pts = points.detach().to(torch.float64).cpu()
    xyz = tracks_xyz.detach().to(torch.float64).cpu()
    wt = weight.detach().to(torch.float64).cpu().clamp(min=0)
    T, N = xyz.shape[0], pts.shape[0]
    rot = torch.eye(3, dtype=torch.float64).repeat(T, N, 1, 1)
    trans = torch.zeros(T, N, 3, dtype=torch.float64)
    support = torch.zeros(T, N, dtype=torch.float64)
    for t in range(T):
        both = (wt[0] > 0) & (wt[t] > 0) & torch.isfinite(xyz[0]).all(-1) & torch.isfinite(xyz[t]).all(-1)
        ids = torch.nonzero(both).reshape(-1)
        if len(ids) == 0:
            continue
        rot[t], trans[t], support[t] = local_rigid(
            pts,
            xyz[0, ids],
            xyz[t, ids],
            wt[t, ids] * wt[0, ids],
            k,
            sigma_rank,
            robust_scale,
            robust_iterations,
            prior,
        )
    return TrackMotion(rot.float(), trans.float(), support.float())
