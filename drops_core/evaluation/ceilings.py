"""Reference models that bound what a motion fit can reach with a given canonical model.

* ``static``: no motion; every frame shows the canonical Gaussians where they are.
* ``motion_oracle``: the same canonical Gaussians moved by the ground-truth motion: each follows the rigid motion of
  its nearest GT tracks (:func:`drops_core.motion.rigid.motion_from_tracks`, robust weighted Procrustes over all
  defined GT cells, occluded ones included). Its test PSNR and EPE are the best a per-Gaussian rigid motion model
  can reach with this canonical model (up to how densely the GT tracks sample the surface).
"""

from __future__ import annotations

import numpy as np
import torch

from drops_core.dynamic import DynamicModel
from drops_core.motion.rigid import motion_from_tracks
from drops_core.quaternion import quat_from_matrix, quat_multiply, quat_normalize

ORACLE_K = 8  # GT tracks per Gaussian
ORACLE_ROBUST_FRACTION = 0.01  # robust residual scale, in units of the canonical bbox diagonal


def static_model(model: DynamicModel) -> DynamicModel:
    """``model``'s canonical Gaussians, unmoved at every frame."""
    c = model.canonical
    T = model.num_frames
    return DynamicModel(c, c.means[None].expand(T, -1, -1).clone(), c.quats[None].expand(T, -1, -1).clone())


def motion_oracle_model(model: DynamicModel, gt_xyz: np.ndarray) -> DynamicModel:
    """``model``'s canonical Gaussians moved by the rigid motion of their nearest GT tracks (gt_xyz [T, K, 3]
    metres, NaN = missing; frame 0 is where the canonical Gaussians are compared with the tracks)."""
    c = model.canonical
    T = min(model.num_frames, gt_xyz.shape[0])
    xyz = torch.as_tensor(np.asarray(gt_xyz[:T], np.float64))
    defined = torch.isfinite(xyz).all(-1)
    weight = defined.to(torch.float64)
    means = c.means.detach().cpu()
    diag = float((means.max(0).values - means.min(0).values).norm()) if len(means) else 1.0
    motion = motion_from_tracks(
        means, torch.nan_to_num(xyz), weight, k=ORACLE_K, robust_scale=ORACLE_ROBUST_FRACTION * diag
    )
    moved = motion.apply(means)  # [T, N, 3]
    quats = quat_normalize(quat_multiply(quat_from_matrix(motion.rot), c.quats.detach().cpu()[None]))
    if T < model.num_frames:  # frames the GT does not cover keep the fit's own poses
        moved = torch.cat([moved, model.means[T:].cpu()])
        quats = torch.cat([quats, model.quats[T:].cpu()])
    dev = model.means.device
    return DynamicModel(c, moved.to(dev), quats.to(dev))
