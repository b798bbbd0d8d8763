"""Warm start of the motion fit: 2D tracks + video depth -> 3D tracks -> per-Gaussian rigid motion -> the model.

1. :func:`lift_tracks` back-projects every tracked pixel with the video depth of its frame (frame 0: the query
   pixel), weighted by the tracker's visibility and confidence; a pixel without valid depth or off the mask gets
   weight 0.
2. :func:`drops_core.motion.rigid.motion_from_tracks` gives every canonical Gaussian the rigid motion of its
   nearest lifted tracks (robust weighted Procrustes), frame by frame.
3. :func:`distill` regresses the motion model onto that motion (no rendering), before the photometric fit.

It assumes what the rest of the fit assumes: at frame 0 the object is in the pose of the pre-scan it was built from
(the tracks start at frame 0, so their frame-0 positions are compared with the canonical Gaussians).
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass

import torch
from torch import Tensor

from drops_core.params.dmp_fit import Params

from .base import MotionModel
from .deform import deform
from .losses import sample_depth, sample_map
from .rigid import TrackMotion, motion_from_tracks

log = logging.getLogger("drops")


@dataclass
class Tracks3D:
    """xyz [T, K, 3] world metres (0 where unobserved), weight [T, K] in [0, 1] (0 = unobserved)."""

    xyz: Tensor
    weight: Tensor


def _unproject(xy: Tensor, z: Tensor, K: Tensor, w2c: Tensor) -> Tensor:
    """Pixels xy [K, 2] (scene convention) at camera depth z [K] -> world points [K, 3]."""
    x = (xy[:, 0] - K[0, 2]) / K[0, 0] * z
    y = (xy[:, 1] - K[1, 2]) / K[1, 1] * z
    cam = torch.stack([x, y, z], -1)
    rot, t = w2c[:3, :3], w2c[:3, 3]
    return (cam - t) @ rot  # R^T (cam - t)


def _lift_frame(frame, xy: Tensor, trust: Tensor) -> tuple[Tensor, Tensor]:
    z, valid = sample_depth(frame.depth, xy)
    w = trust * valid.to(trust.dtype)
    if frame.mask is not None:
        w = w * (sample_map(frame.mask.to(xy.dtype), xy) > 0.5).to(w.dtype)
    return _unproject(xy, z, frame.K, frame.w2c), w


def lift_tracks(frames) -> Tracks3D | None:
    """3D tracks from the frames' 2D tracks and depth (FrameData list, frame t at index t); None without them."""
    f0 = frames[0]
    if f0.query_xy is None or f0.track_xy is None or any(f.depth is None for f in frames):
        return None
    K = f0.query_xy.shape[0]
    ones = torch.ones(K, dtype=f0.query_xy.dtype, device=f0.query_xy.device)
    xyz0, w0 = _lift_frame(f0, f0.query_xy, ones)
    xyz, weight = [xyz0], [w0]
    for f in frames[1:]:
        trust = ones if f.visible is None else f.visible.to(ones.dtype)
        if f.confidence is not None:
            trust = trust * f.confidence.to(ones.dtype).clamp(0, 1)
        p, w = _lift_frame(f, f.track_xy, trust)
        xyz.append(p)
        weight.append(w * w0)
    return Tracks3D(torch.stack(xyz), torch.stack(weight))


def warm_start_motion(model: MotionModel, frames, length_scale: float, config: Params) -> TrackMotion | None:
    """Per-Gaussian rigid motion of ``model``'s canonical Gaussians from the lifted tracks (None without tracks or
    depth), with the stage's warm-start params: ``warm_k`` tracks per Gaussian, ``warm_robust`` the residual scale
    of the robust re-weighting in units of ``length_scale``, ``warm_rotation_prior`` the rotation prior (see
    :func:`drops_core.motion.rigid.motion_from_tracks`)."""
    tracks = lift_tracks(frames)
    if tracks is None:
        return None
    return motion_from_tracks(
        model.canon_means,
        tracks.xyz,
        tracks.weight,
        k=config.warm_k,
        robust_scale=config.warm_robust * length_scale,
        prior=config.warm_rotation_prior,
    )


def distillation_loss(
    model: MotionModel, t: int, target_means: Tensor, target_quats: Tensor, length_scale: float
) -> Tensor:
    """At frame t: mean over Gaussians of ||mu_t - target_mu_t||_1 / length_scale + (1 - |<dq_t, target_dq_t>|).

    target_means [N, 3] world metres, target_quats [N, 4] unit (the sign of a quaternion does not matter)."""
    dq, dt = model.forward_frame(t)
    means_t, _ = deform(model.canon_means, model.canon_quats, dq, dt, center=model.center)
    position = (means_t - target_means).abs().sum(-1).mean() / length_scale
    rotation = (1.0 - (dq * target_quats).sum(-1).abs()).mean()
    return position + rotation


def distill(
    model: MotionModel,
    motion: TrackMotion,
    iterations: int,
    lr: float,
    length_scale: float,
    *,
    seed: int,
    progress=None,
) -> list[float]:
    """Fit ``model`` to ``motion`` by regression (:func:`distillation_loss`), one frame per Adam step, frames in
    a seeded random order without repetition within each pass; the step size decays from ``lr`` to lr / 10
    (cosine), so the last steps settle instead of oscillating between frames. A model that can hold any motion exactly
    (``model.load_motion``, the ``direct`` ablation) takes it as it is. Returns the loss per step."""
    dq, dt = motion.as_deform(model.center)
    dq, dt = dq.to(model.canon_means.device), dt.to(model.canon_means.device)
    if model.load_motion(dq, dt):
        return []
    targets = motion.apply(model.canon_means).to(model.canon_means.device)  # [T, N, 3]
    optimizer = torch.optim.Adam(model.parameters(), lr=lr)
    schedule = torch.optim.lr_scheduler.LambdaLR(
        optimizer, lambda i: 0.1 + 0.45 * (1 + math.cos(math.pi * min(i / max(iterations, 1), 1.0)))
    )
    generator = torch.Generator().manual_seed(int(seed))
    order: list[int] = []
    history = []
    bar = progress(total=iterations, desc="warm start") if progress else None
    model.train()
    for _ in range(int(iterations)):
        if not order:
            order = torch.randperm(model.num_frames, generator=generator).tolist()
        t = order.pop()
        optimizer.zero_grad(set_to_none=True)
        loss = distillation_loss(model, t, targets[t], dq[t], length_scale)
        loss.backward()
        optimizer.step()
        schedule.step()
        history.append(float(loss.detach()))
        if bar is not None:
            bar.update(1)
            bar.set_postfix({"loss": f"{history[-1]:.3g}"})
    if bar is not None:
        bar.close()
    return history


def warm_start_fit(model: MotionModel, frames, length_scale: float, config: Params, progress=None) -> dict:
    """Fit ``model`` to the rigid motion of the lifted 2D tracks (:func:`warm_start_motion`, then :func:`distill`
    with ``warm_iterations`` steps at ``warm_lr``) before the photometric fit; returns what fit.json records about
    it (``warm_start_skipped`` without tracks or depth)."""
    t0 = time.time()
    motion = warm_start_motion(model, frames, length_scale, config)
    if motion is None:
        log.warning("dmp_fit: warm start skipped: it needs 2D tracks and video depth for every frame")
        return {"warm_start": False, "warm_start_skipped": "no tracks or no depth"}
    history = distill(
        model, motion, config.warm_iterations, config.warm_lr, length_scale, seed=config.seed, progress=progress
    )
    seconds = time.time() - t0
    log.info(
        "dmp_fit: warm start from lifted tracks in %.1f s (%d regression steps%s)",
        seconds,
        len(history),
        f", loss {history[0]:.4f} -> {history[-1]:.4f}" if history else ", set exactly",
    )
    return {
        "warm_start": config.warm_start,
        "warm_start_seconds": seconds,
        "warm_start_steps": len(history),
        "warm_start_loss": [history[0], history[-1]] if history else None,
    }
